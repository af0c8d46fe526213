"""vipr sweep: sweep files, the SLURM job array script, the local launcher and the report."""

import os
import subprocess
from pathlib import Path

import launcher
import pytest
import yaml

from vipr.orchestration.cli import main
from vipr.orchestration.sweep import DONE, load_sweep, run_local

CONFIGS = Path(__file__).parents[2] / "configs"


def write_sweep(path: Path, **content) -> Path:
    content.setdefault("configs", [str(CONFIGS / "rpr_quickstart.yaml")])
    content.setdefault("grid", {"model.init_args.beta": [1, 10, 100]})
    content.setdefault("metric", "val/displacement_median_m")
    path.write_text(yaml.safe_dump(content))
    return path


def fake_command(folder: Path, name: str, body: str) -> Path:
    path = folder / name
    path.write_text("#!/bin/sh\n" + body + "\n")
    path.chmod(0o755)
    return path


def test_shipped_sweep_files_are_valid():
    quickstart = load_sweep(CONFIGS / "sweeps" / "quickstart.yaml")
    assert [point.name for point in quickstart.points()] == ["beta=1", "beta=10", "beta=100"]
    assert quickstart.configs == [(CONFIGS / "rpr_quickstart.yaml").resolve()]
    assert load_sweep(CONFIGS / "sweeps" / "beta2.yaml").metric == "val/displacement_median_m"
    alpha = load_sweep(CONFIGS / "sweeps" / "alpha3.yaml")
    assert list(alpha.grid) == ["model.init_args.alpha"] and alpha.configs[0].name == "pe_quickstart.yaml"
    assert alpha.metric == "val/position_median_m"


def test_grid_over_two_keys_is_the_cartesian_product(tmp_path):
    sweep = load_sweep(write_sweep(tmp_path / "sweep_both.yaml",
                                   grid={"model.init_args.alpha": [1, 3], "model.init_args.beta": [10, 0.5]}))
    points = sweep.points()
    assert sweep.name == "both"
    assert [point.name for point in points] == ["alpha=1,beta=10", "alpha=1,beta=0.5", "alpha=3,beta=10",
                                                "alpha=3,beta=0.5"]
    assert points[1].arguments == ["--model.init_args.alpha=1", "--model.init_args.beta=0.5"]


@pytest.mark.parametrize("content, key", [
    ({"grid": {"model.init_args.beta": 10}}, "grid"),
    ({"grid": {"model.init_args.beta": []}}, "grid.model.init_args.beta"),
    ({"configs": ["no_such.yaml"]}, "configs"),
    ({"mode": "lowest"}, "mode"),
    ({"grids": {"model.init_args.beta": [1]}}, "grids"),
])
def test_bad_sweep_file_is_one_line_naming_file_and_key(tmp_path, capsys, content, key):
    path = write_sweep(tmp_path / "sweep_bad.yaml", **content)
    assert main(["sweep", "--config", str(path), "--dry_run"]) == 2
    error = capsys.readouterr().err
    assert error.startswith("vipr: error:") and len(error.strip().splitlines()) == 1
    assert key in error


def test_dotted_options_the_sweep_does_not_know_go_to_every_point(tmp_path, capsys):
    path = write_sweep(tmp_path / "sweep_beta.yaml", args=["--trainer.max_epochs=3"])
    assert main(["sweep", "--config", str(path), "--dry_run", "--dataset.root", "/elsewhere",
                 "--data.init_args.batch_size=8"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 3
    for line in lines:
        assert "--trainer.max_epochs=3 --dataset.root /elsewhere --data.init_args.batch_size=8" in line


def test_slurm_array_script_maps_each_task_to_its_point(tmp_path, capsys):
    path = write_sweep(tmp_path / "sweep_beta.yaml", test=True, args=["--trainer.max_epochs=3"],
                       slurm=["--time=01:00:00", "--gres=gpu:1"])
    bin_folder = tmp_path / "bin"
    bin_folder.mkdir()
    fake_command(bin_folder, "srun", 'echo "$WANDB_RUN_GROUP $WANDB_NAME | $*" >> "$SRUN_LOG"')
    fake_command(bin_folder, "sbatch", 'echo "$*" > "$SBATCH_LOG"')
    out = tmp_path / "out"
    env = {**os.environ, "PATH": f"{bin_folder}{os.pathsep}{os.environ['PATH']}",
           "SRUN_LOG": str(tmp_path / "srun.log"), "SBATCH_LOG": str(tmp_path / "sbatch.log")}

    assert main(["sweep", "--config", str(path), "--launcher", "slurm", "--out", str(out), "--dry_run"]) == 0
    printed = capsys.readouterr().out
    assert not out.exists()
    lines = printed.splitlines()
    for directive in ["--array=0-2", "--signal=SIGUSR1@90", "--requeue", "--time=01:00:00", "--gres=gpu:1"]:
        assert f"#SBATCH {directive}" in lines
    assert subprocess.run(["bash", "-n"], input=printed, text=True).returncode == 0

    done = launcher.run(["sweep", "--config", str(path), "--launcher", "slurm", "--out", str(out), "--submit"],
                        env=env)
    assert done.returncode == 0, done.stderr
    script = out / "sweep.sbatch"
    assert script.read_text() == printed
    assert (tmp_path / "sbatch.log").read_text().split() == [str(script)]

    def task(index: int) -> subprocess.CompletedProcess:
        return subprocess.run(["bash", str(script)], env={**env, "SLURM_ARRAY_TASK_ID": str(index)},
                              capture_output=True, text=True)

    assert task(1).returncode == 0
    fit, test = (tmp_path / "srun.log").read_text().splitlines()
    run = out / "beta=10"
    assert fit.startswith("beta beta=10 | vipr fit --config ")
    assert fit.split("| ")[1].split() == [
        "vipr", "fit", "--config", str(CONFIGS / "rpr_quickstart.yaml"), "--trainer.max_epochs=3",
        "--model.init_args.beta=10", "--trainer.default_root_dir", str(run), "--ckpt_path", "last"]
    assert test.split("| ")[1].split()[:2] == ["vipr", "test"]
    assert test.split()[-2:] == ["--ckpt_path", str(run / "checkpoints" / "last.ckpt")]
    assert (run / DONE).exists()
    # A finished task (requeued after it ended) runs nothing; a task id out of range fails.
    assert task(1).returncode == 0 and len((tmp_path / "srun.log").read_text().splitlines()) == 2
    assert task(3).returncode == 2 and "no grid point 3" in task(3).stderr
    assert task(2).returncode == 0 and "--model.init_args.beta=100" in (tmp_path / "srun.log").read_text()


@pytest.mark.slow
def test_local_sweep_runs_each_point_skips_finished_and_reports(synthetic_root, tmp_path, capsys):
    path = write_sweep(
        tmp_path / "sweep_tiny.yaml", grid={"model.init_args.beta": [1, 100]},
        configs=[str(CONFIGS / "rpr_quickstart.yaml"), str(CONFIGS / "overlays" / "debug.yaml")],
        args=[f"--dataset.root={synthetic_root}", f"--dataset.cache_dir={tmp_path / 'cache'}"])
    out = tmp_path / "out"
    assert main(["sweep", "--config", str(path), "--launcher", "local", "--out", str(out)]) == 0
    for name in ("beta=1", "beta=100"):
        assert (out / name / DONE).exists() and (out / name / "checkpoints" / "last.ckpt").exists()
    capsys.readouterr()
    assert main(["sweep", "--report", str(out)]) == 0
    table = capsys.readouterr().out.splitlines()
    assert table[1].split()[:3] == ["point", "status", "val/displacement_median_m"]
    rows = [line for line in table[2:] if "finished" in line]
    assert len(rows) == 2 and sum(row.startswith("*") for row in rows) == 1

    # Finished points are skipped: a launcher that would fail is never started.
    sweep = load_sweep(path)
    assert run_local(sweep, out, vipr=["false"]) == 0
    # An unfinished point runs again and resumes (--ckpt_path last); a failed one stays unfinished.
    (out / "beta=100" / DONE).unlink()
    recorder = fake_command(tmp_path, "record", f'echo "$*" >> {tmp_path / "calls.log"}')
    assert run_local(sweep, out, vipr=[str(recorder)]) == 0
    (call,) = (tmp_path / "calls.log").read_text().splitlines()
    assert call.startswith("fit --config") and call.endswith(f"--trainer.default_root_dir={out / 'beta=100'} "
                                                              "--ckpt_path=last")
    (out / "beta=100" / DONE).unlink()
    assert run_local(sweep, out, vipr=["false"]) == 1 and not (out / "beta=100" / DONE).exists()


def test_a_forked_point_exits_with_the_commands_status_and_its_error(tmp_path, capfd):
    from vipr.orchestration.sweep import run_forked

    assert run_forked(["fit", "--config", str(tmp_path / "missing.yaml")], {**os.environ, "WANDB_NAME": "beta=1"}) == 2
    assert "missing.yaml" in capfd.readouterr().err
    assert os.environ.get("WANDB_NAME") != "beta=1"  # the point's variables stayed in the point
