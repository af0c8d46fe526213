"""`vipr pipeline` with ``jobs: 2``: the one-thread stages train side by side in child processes and
give, to the byte, the predictions they give one at a time (the tiny pipeline of tests/conftest.py)."""

import shutil

import torch
import yaml
from pipelines import write_pipeline

from vipr.orchestration.cli import main


def test_stages_side_by_side_give_the_predictions_of_one_at_a_time(pipeline_run, synthetic_root, tmp_path, capsys):
    _, alone = pipeline_run
    out = tmp_path / "runs"
    # The APR as trained one at a time (its threads are the machine's); the RPR here, then the
    # PE and the online PE (one thread each) side by side.
    shutil.copytree(alone / "apr", out / "apr")
    config = write_pipeline(tmp_path, synthetic_root, out, stages=("apr", "rpr", "pe", "pe_online"), fusion=())
    config.write_text(yaml.safe_dump({**yaml.safe_load(config.read_text()), "jobs": 2}))
    threads = torch.get_num_threads()
    torch.set_num_threads(2)  # a two-core machine, whatever the test worker has
    try:
        assert main(["pipeline", "--config", str(config)]) == 0
    finally:
        torch.set_num_threads(threads)
    said = capsys.readouterr().out
    # Nothing could run beside the RPR (its stages wait for it): here, its output on the console.
    assert f"[2/4] rpr: fit and test in {out / 'rpr'}\n" in said
    for stage in ("pe", "pe_online"):
        log = out / "logs" / f"{stage}.log"
        assert f"{stage}: fit and test in {out / stage}, beside other stages (1 thread; its output: {log})" in said
        assert f"{stage}: trained and tested" in said and (out / stage / "done.json").is_file()
        assert "Testing" in log.read_text() or "test/" in log.read_text()
    for stage in ("rpr", "pe", "pe_online"):
        assert ((out / stage / "predictions" / "test.csv").read_bytes()
                == (alone / stage / "predictions" / "test.csv").read_bytes()), stage
