"""vipr export: the torch.export programs give the eager stages' outputs."""

from __future__ import annotations

import json

import pytest
import torch

from test_inference import CROP, datamodule, stages, write_stage_checkpoints  # noqa: F401 (fixtures)
from vipr.orchestration.cli import main
from vipr.inference import StreamingViPR
from vipr.inference.export import MANIFEST, NAMES, example_inputs, load_programs, stage_modules

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_exported_programs_match_the_eager_stages(datamodule, stages, tmp_path):
    paths = write_stage_checkpoints(tmp_path / "checkpoints", datamodule, stages)
    out = tmp_path / "exported"
    assert main(["export", "--pe_checkpoint", str(paths["pe"]), "--out", str(out)]) == 0
    manifest = json.loads((out / MANIFEST).read_text())
    assert sorted(path.name for path in out.iterdir()) == sorted([*manifest["programs"].values(), MANIFEST])
    assert manifest["preprocessing"]["crop"] == CROP and manifest["preprocessing"]["flow"]["backend"] == "dis"
    assert manifest["latency_frames"] == 2 and set(manifest["programs"]) == set(NAMES)
    assert manifest["checkpoints"] == {"pe": str(paths["pe"]), "apr": str(paths["apr"]), "rpr": str(paths["rpr"])}

    # Each program holds its own stage's weights only (the heads' file has no encoder in it).
    assert (out / "apr_heads.pt2").stat().st_size < (out / "apr_encoder.pt2").stat().st_size
    vipr = StreamingViPR.from_checkpoints(paths["pe"])
    programs, eager = load_programs(out), stage_modules(vipr)
    torch.manual_seed(2)
    for batch in (1, 3):  # the batch dimension is dynamic
        inputs = example_inputs(vipr, batch)
        for name in NAMES:
            with torch.inference_mode():
                expected, got = eager[name](*inputs[name]), programs[name](*inputs[name])
            expected = expected if isinstance(expected, tuple) else (expected,)
            got = got if isinstance(got, tuple) else (got,)
            assert len(got) == len(expected)
            for value, reference in zip(got, expected):
                torch.testing.assert_close(value, reference, rtol=1e-5, atol=1e-5, msg=f"{name}, batch {batch}")


@pytest.mark.slow
def test_onnx_graphs_in_onnx_runtime_match_the_eager_stages(datamodule, stages, tmp_path):
    """vipr export --format onnx (the optional onnx extra): each graph in ONNX Runtime gives the
    eager stage's outputs at batch sizes other than the traced one."""
    import importlib.util

    import pytest

    if any(importlib.util.find_spec(name) is None for name in ("onnx", "onnxscript", "onnxruntime")):
        pytest.skip('the onnx extra is not installed (pip install "vipr[onnx]")')
    import onnxruntime

    paths = write_stage_checkpoints(tmp_path / "checkpoints", datamodule, stages)
    out = tmp_path / "onnx"
    assert main(["export", "--pe_checkpoint", str(paths["pe"]), "--out", str(out), "--format", "onnx"]) == 0
    manifest = json.loads((out / MANIFEST).read_text())
    assert manifest["programs"] == {name: f"{name}.onnx" for name in NAMES}
    # What the manifest lists is the whole export: each graph holds its weights (no .data file
    # beside it, named after a temp file), and a copy of those files alone runs.
    assert sorted(path.name for path in out.iterdir()) == sorted([*manifest["programs"].values(), MANIFEST])
    copy = tmp_path / "copied"
    copy.mkdir()
    for name in [*manifest["programs"].values(), MANIFEST]:
        (copy / name).write_bytes((out / name).read_bytes())
    out = copy
    vipr = StreamingViPR.from_checkpoints(paths["pe"])
    eager = stage_modules(vipr)
    torch.manual_seed(3)
    for batch in (1, 3):
        inputs = example_inputs(vipr, batch)
        for name in NAMES:
            session = onnxruntime.InferenceSession(str(out / f"{name}.onnx"), providers=["CPUExecutionProvider"])
            got = session.run(None, {node.name: value.numpy() for node, value in zip(session.get_inputs(), inputs[name])})
            with torch.inference_mode():
                expected = eager[name](*inputs[name])
            expected = expected if isinstance(expected, tuple) else (expected,)
            assert len(got) == len(expected)
            for value, reference in zip(got, expected):
                torch.testing.assert_close(torch.from_numpy(value), reference, rtol=1e-4, atol=1e-4,
                                           msg=f"{name}, batch {batch}")


def test_onnx_without_the_extra_is_one_clear_error(datamodule, stages, tmp_path, monkeypatch, capsys):
    import importlib.util

    paths = write_stage_checkpoints(tmp_path / "checkpoints", datamodule, stages)
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *args: None if name == "onnxscript" else real(name, *args))
    assert main(["export", "--pe_checkpoint", str(paths["pe"]), "--out", str(tmp_path / "o"), "--format", "onnx"]) == 2
    assert 'pip install "vipr[onnx]"' in capsys.readouterr().err
