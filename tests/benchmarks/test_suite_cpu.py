"""benchmarks/suite_cpu.py: a py-spy recording split by what the code was doing."""

import importlib.util
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "suite_cpu.py"


def load():
    spec = importlib.util.spec_from_file_location("suite_cpu", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_each_sample_goes_to_its_first_category_and_its_innermost_test_file(tmp_path):
    recording = tmp_path / "suite.spy"
    recording.write_text("\n".join([
        # An import inside a fit counts as an import, not as training.
        'process 1:"python";main (_pytest/main.py:1);test_a (tests/stages/test_apr.py:10);'
        '_fit_impl (lightning/pytorch/trainer/trainer.py:1);_find_and_load (<frozen importlib._bootstrap>:1176) 50',
        # A fit inside a LightningCLI command counts as training; the fixture's file is its module.
        'process 1:"python";pipeline_run (conftest.py:80);run_lightning_cli (vipr/orchestration/lightning_cli.py:279);'
        'LightningCLI.__init__ (lightning/pytorch/cli.py:322);_fit_impl (lightning/pytorch/trainer/trainer.py:1) 25',
        # What is left of the command is its configuration; pytest_fixture_setup is not a test.
        'process 2:"python";pytest_fixture_setup (_pytest/fixtures.py:1384);LightningCLI.__init__ (lightning/pytorch/cli.py:322);'
        'parse_args (jsonargparse/_core.py:447) 25',
        "not a sample line",
    ]) + "\n")
    total, categories, modules = load().summarise(recording, rate=25.0)
    assert total == pytest.approx(4.0)
    assert categories == pytest.approx({"imports": 2.0, "training (Lightning fit loop)": 1.0,
                                        "configuration (LightningCLI parse, check, instantiate)": 1.0})
    assert modules == pytest.approx({"tests/stages/test_apr.py": 2.0, "conftest.py": 1.0,
                                     "(no test file in the stack: servers, forked commands)": 1.0})
