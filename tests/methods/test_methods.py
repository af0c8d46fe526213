"""The method registry: a method of one's own, from a package outside vipr, runs through a pipeline
into the report with the label its spec gives, and the shipped plan's errors name the file and key."""

from __future__ import annotations

import json
import os
import shutil
import sys
import textwrap

import pytest
import yaml

from vipr.core.errors import ConfigError
from vipr.methods import Method, Row, get, label, lookahead, ordered, register, registered, unregister
from vipr.orchestration.cli import main
from vipr.orchestration.plan import built_on, read_plan

TOY = '''
"""A toy method: the APR's test predictions under a method name of their own."""
import json
import shutil

from vipr.methods import Method, Row, register


def copy_apr(inputs, folder, dataset):
    (folder / "predictions").mkdir(parents=True, exist_ok=True)
    shutil.copy(inputs["apr"] / "predictions" / "test.csv", folder / "predictions" / "test.csv")
    metrics = json.loads((inputs["apr"] / "metrics.json").read_text())
    (folder / "metrics.json").write_text(json.dumps({**metrics, "method": "toy_copy"}))


register(Method("toy", {"toy_copy": Row("Toy copy of the APR", "the APR's poses", 0, False, rank=25)},
                make="compute", built_on=("apr",), compute=copy_apr))
'''


@pytest.fixture
def toy_package(tmp_path, monkeypatch):
    """A package on sys.path whose module registers the toy method; unregistered afterwards."""
    package = tmp_path / "plugins" / "toy_vipr_methods"
    package.mkdir(parents=True)
    (package / "__init__.py").write_text(textwrap.dedent(TOY))
    monkeypatch.syspath_prepend(str(tmp_path / "plugins"))
    yield "toy_vipr_methods"
    unregister("toy")
    sys.modules.pop("toy_vipr_methods", None)


def test_a_method_of_ones_own_runs_through_the_pipeline_into_the_report(pipeline_run, toy_package, tmp_path, capsys):
    config, out = pipeline_run
    # A copy of the shared run: its finished stages are skipped, only the toy method runs. The
    # checkpoints, large files that nothing here writes (and a fit would replace, never change in
    # place), are hard links.
    copy = tmp_path / "runs"
    shutil.copytree(out, copy, copy_function=lambda source, target: os.link(source, target)
                    if source.endswith(".ckpt") else shutil.copy2(source, target))
    pipeline = yaml.safe_load(config.read_text())
    plan = {**yaml.safe_load((config.parent / pipeline["stages"]).read_text()), "toy": True}
    (tmp_path / "stages.yaml").write_text(yaml.safe_dump(plan))
    (tmp_path / "toy.yaml").write_text(yaml.safe_dump({**pipeline, "out": str(copy), "stages": "stages.yaml",
                                                       "methods": [toy_package]}))
    assert main(["pipeline", "--config", str(tmp_path / "toy.yaml")]) == 0
    printed = capsys.readouterr().out
    assert "toy: computed" in printed and "apr: finished earlier, skipped" in printed
    report = json.loads((copy / "report.json").read_text())
    apr = json.loads((out / "report.json").read_text())["methods"]["apr"]
    assert report["methods"]["toy_copy"]["overall"] == apr["overall"]
    assert report["methods"]["toy_copy"]["lookahead_frames"] == 0 and report["methods"]["toy_copy"]["learned"] is False
    markdown = (copy / "report.md").read_text()
    assert "Toy copy of the APR" in markdown
    # Its rank puts it between APR-only and APR+LSTM, wherever the report lists methods.
    assert ordered(["apr_lstm", "toy_copy", "apr"]) == ["apr", "toy_copy", "apr_lstm"]
    assert (copy / "trajectories" / "warehouse_seq-03_toy_copy.tum").is_file()


def test_a_plan_naming_an_unknown_method_names_it_and_the_registered_ones(tmp_path):
    (tmp_path / "stages.yaml").write_text("apr: true\nmagic: true\n")
    with pytest.raises(ConfigError, match=r"stages.yaml: magic not a registered method \(registered: apr, rpr"):
        read_plan(tmp_path / "stages.yaml")


@pytest.mark.parametrize("entry, expected", [
    ({"fusion_ekf": {"configs": ["x.yaml"]}}, "a computed method takes no configs"),
    ({"apr": {"configz": []}}, "expected true, false or"),
    ({"apr": {"configs": ["missing.yaml"]}}, "missing.yaml does not exist"),
    ({"apr": {"configs": []}}, "a trained method needs its vipr fit configs"),
    ({"apr": {"configs": ["x.yaml"], "threads": 0}}, r"apr: threads must be a whole number of 1 or more or `share`, got 0"),
    ({"apr": {"configs": ["x.yaml"], "threads": "half"}}, "got 'half'"),
    ({"fusion_ekf": {"threads": 1}}, "a computed method takes no threads"),
])
def test_a_bad_plan_entry_is_a_clear_error(tmp_path, entry, expected):
    (tmp_path / "x.yaml").write_text("{}\n")
    (tmp_path / "stages.yaml").write_text(yaml.safe_dump(entry))
    with pytest.raises(ConfigError, match=expected):
        read_plan(tmp_path / "stages.yaml")


def test_a_pipeline_with_an_unimportable_method_module_exits_with_a_clear_error(tmp_path, capsys):
    (tmp_path / "p.yaml").write_text(yaml.safe_dump({"stages": {"apr": True}, "methods": ["no_such_vipr_plugin"],
                                                     "dataset": {"root": str(tmp_path)}}))
    assert main(["pipeline", "--config", str(tmp_path / "p.yaml")]) == 2
    assert "methods: cannot import 'no_such_vipr_plugin'" in capsys.readouterr().err


def test_the_shipped_methods_run_after_what_they_are_built_on():
    methods = list(registered())
    for position, name in enumerate(methods):
        assert all(methods.index(other) < position for other in get(name).built_on)
    plans = read_plan({"apr": True, "rpr": True, "fusion_ekf": True, "pe_online": True})
    assert list(plans) == ["apr", "rpr", "pe_online", "fusion_ekf"]
    assert built_on(plans, ["rpr"]) == ["pe_online", "fusion_ekf"]
    # The EKF methods' function, as the registry names it, and their report keys by lag.
    from vipr.baselines.fusion import COMPUTE, method_name

    assert get("fusion_ekf").compute == COMPUTE and get("fusion_ekf").compute_function() is not None
    assert [method_name(lag) for lag in (1, 0, None, 5)] == ["fusion_ekf", "fusion_ekf_causal", "fusion_ekf_rts",
                                                             "fusion_ekf_lag5"]


def test_registering_checks_the_spec():
    with pytest.raises(ConfigError, match="built on \\['nothing'\\]"):
        register(Method("lonely", {"lonely": Row("Lonely", "", 0, True)}, built_on=("nothing",)))
    with pytest.raises(ConfigError, match="report row 'apr' of method 'thief' is another method's"):
        register(Method("thief", {"apr": Row("Not the APR", "", 0, True)}))
    with pytest.raises(ConfigError, match="registered twice"):
        register(Method("apr", {"apr": Row("APR again", "", 0, True)}))
    assert "lonely" not in registered() and "thief" not in registered()
    assert label("apr") == "APR-only" and lookahead("fusion_ekf_rts") is None
