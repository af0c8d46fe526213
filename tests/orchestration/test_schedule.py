"""The pipeline's scheduler (vipr.orchestration.schedule) with stand-in children: which stages start
together and in what order, a failing child, a stop passed on, a child outliving a killed pipeline.

The children here are small Python processes that sleep and end as a stage's child would (0, the
CLI's status 2 with its one-line error, or 143 after SIGTERM); the real children, training real
stages side by side, are in tests/orchestration/test_pipeline_jobs.py.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

from vipr.core.errors import ConfigError, TrainingInterrupted
from vipr.orchestration import schedule
from vipr.orchestration.schedule import Job, run_jobs

CHILD = textwrap.dedent("""
    import signal, sys, time
    seconds, status, marker = float(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
    def stop(number, frame):
        open(marker, "w").write(str(number))
        print("vipr: stopped by SIGTERM", flush=True)
        sys.exit(128 + number)
    signal.signal(signal.SIGTERM, stop)
    time.sleep(seconds)
    if status:
        print("vipr: error: model.beta -1: expected a positive weight", flush=True)
    sys.exit(status)
""")


class Stand:
    """Jobs whose children are CHILD processes; records when each started and how."""

    def __init__(self, tmp_path: Path, monkeypatch):
        self.tmp_path, self.events, self.started = tmp_path, [], {}
        monkeypatch.setattr(schedule, "_start_child", self.start_child)
        monkeypatch.setattr(schedule, "POLL_SECONDS", 0.01)

    def job(self, name, threads, needs=(), seconds=0.3, status=0):
        def here():
            self.events.append(("here", name))
            time.sleep(seconds)
            return "computed" if threads == 0 else "trained"

        def finish():
            self.events.append(("done", name))
            return "trained"

        fit = {"seconds": seconds, "status": status}
        return Job(name, self.tmp_path / name, tuple(needs), threads, here, fit=fit, finish=finish)

    def start_child(self, job, log):
        self.events.append(("child", job.name))
        marker = self.tmp_path / f"{job.name}.stopped"
        with open(log, "w") as output:
            return subprocess.Popen([sys.executable, "-c", CHILD, str(job.fit["seconds"]), str(job.fit["status"]),
                                     str(marker)], stdout=output, stderr=subprocess.STDOUT)

    def run(self, jobs, limit=2, machine=2):
        (self.tmp_path / "logs").mkdir(exist_ok=True)
        lines = []
        run_jobs(jobs, limit=limit, machine=machine, logs=self.tmp_path / "logs", say=lines.append,
                 position=lambda name: name)
        return lines


def test_one_thread_stages_pair_up_and_a_stage_of_every_core_runs_alone(tmp_path, monkeypatch):
    stand = Stand(tmp_path, monkeypatch)
    jobs = [stand.job("apr", 2), stand.job("rpr", 1), stand.job("pe", 1, needs=["apr", "rpr"]),
            stand.job("pe_online", 1, needs=["apr", "rpr"]), stand.job("e2e", 2, needs=["apr", "rpr"]),
            stand.job("fusion_ekf", 0, needs=["apr", "rpr"], seconds=0.0), stand.job("posenet", 1)]
    lines = stand.run(jobs)
    # The APR takes both threads: alone, here. Then the RPR beside PoseNet (both ready since the
    # start); the RPR's stages next, in the order they became ready, the EKF at once; E2E, of two
    # threads, once nothing else runs.
    starts = [event for event in stand.events if event[0] != "done"]
    assert starts[:3] == [("here", "apr"), ("child", "rpr"), ("child", "posenet")]
    assert starts.index(("here", "fusion_ekf")) < starts.index(("child", "pe_online"))
    assert starts[-1] == ("here", "e2e")
    assert {name for kind, name in stand.events if kind == "done"} == {"rpr", "pe", "pe_online", "posenet"}
    assert any("rpr: fit and test in" in line and "beside other stages (1 thread" in line for line in lines)


def test_with_jobs_1_every_stage_runs_here_in_the_plans_order(tmp_path, monkeypatch):
    stand = Stand(tmp_path, monkeypatch)
    names = ["apr", "rpr", "pe", "e2e", "fusion_ekf", "posenet"]
    jobs = [stand.job(name, 0 if name == "fusion_ekf" else 1, seconds=0.0,
                      needs=[] if name in ("apr", "rpr", "posenet") else ["apr", "rpr"]) for name in names]
    stand.run(jobs, limit=1)
    assert stand.events == [("here", name) for name in names]


def test_a_failing_child_stops_the_other_and_names_its_stage_and_log(tmp_path, monkeypatch):
    stand = Stand(tmp_path, monkeypatch)
    jobs = [stand.job("pe", 1, seconds=0.2, status=2), stand.job("pe_votes", 1, seconds=30)]
    started = time.monotonic()
    with pytest.raises(ConfigError) as error:
        stand.run(jobs)
    assert time.monotonic() - started < 20
    message = str(error.value)
    assert message.startswith("stage pe failed (exit status 2; its output: ")
    assert str(tmp_path / "logs" / "pe.log") in message and "model.beta -1: expected a positive weight" in message
    assert (tmp_path / "pe_votes.stopped").read_text() == str(int(signal.SIGTERM))


def test_a_stop_reaches_every_child_once_and_ends_the_pipeline_as_stopped(tmp_path, monkeypatch):
    stand = Stand(tmp_path, monkeypatch)
    jobs = [stand.job("pe", 1, seconds=30), stand.job("pe_online", 1, seconds=30),
            stand.job("pe_votes", 1, needs=["pe"])]
    before = signal.getsignal(signal.SIGTERM)
    threading.Timer(1.0, os.kill, (os.getpid(), signal.SIGTERM)).start()
    with pytest.raises(TrainingInterrupted) as error:
        stand.run(jobs)
    assert error.value.signal_number == signal.SIGTERM
    assert "the same vipr pipeline command resumes them" in str(error.value)
    for name in ("pe", "pe_online"):
        assert (tmp_path / f"{name}.stopped").read_text() == str(int(signal.SIGTERM))
    assert ("child", "pe_votes") not in stand.events  # nothing starts after a stop
    assert signal.getsignal(signal.SIGTERM) is before  # the process's own handler again


def test_a_child_is_stopped_when_the_pipeline_is_killed(tmp_path):
    marker = tmp_path / "stopped"
    child = textwrap.dedent(f"""
        import os, signal, sys, time
        from vipr.orchestration.schedule import _stop_with_parent
        def stop(number, frame):
            open({str(marker)!r} + ".part", "w").write("TERM")
            os.replace({str(marker)!r} + ".part", {str(marker)!r})
            sys.exit(143)
        signal.signal(signal.SIGTERM, stop)
        _stop_with_parent(int(sys.argv[1]))
        open({str(tmp_path / "ready")!r}, "w").close()
        time.sleep(60)
    """)
    parent = textwrap.dedent(f"""
        import os, subprocess, sys, time
        subprocess.Popen([sys.executable, "-c", {child!r}, str(os.getpid())])
        time.sleep(60)
    """)
    process = subprocess.Popen([sys.executable, "-c", parent])
    deadline = time.monotonic() + 60
    while not (tmp_path / "ready").exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    process.kill()
    process.wait()
    while not marker.exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert marker.read_text() == "TERM"


@pytest.mark.parametrize("threads, expected", [(None, 2), (1, 1), ("share", 1), (8, 2)])
def test_a_stage_trains_on_its_modules_threads_else_the_plans_else_every_core(threads, expected):
    configs = Path(__file__).parents[2] / "configs"
    posenet = ["--config", str(configs / "posenet_quickstart.yaml")]
    assert schedule.fit_threads(posenet, threads, 2, 2) == expected
    # The RPR's network fixes one thread (StageModule.cpu_threads), whatever the plan says.
    assert schedule.fit_threads(["--config", str(configs / "rpr_quickstart.yaml")], threads, 2, 2) == 1


def test_a_stop_during_a_stage_alone_here_is_that_stages_to_handle(tmp_path):
    """With no child running, a fit in the pipeline's process handles SIGTERM. Lightning's handler
    calls the one it found when the fit began: that must not be one that ends the process (a
    pipeline whose default SIGTERM action was put back in its place would die without last.ckpt)."""
    script = textwrap.dedent(f"""
        import os, signal, sys, time
        from pathlib import Path
        from vipr.orchestration.schedule import Job, run_jobs

        def fit_here():
            found = signal.getsignal(signal.SIGTERM)
            def lightning(number, frame):  # as Lightning's _HandlersCompose: its own, then the one found
                print("noted SIGTERM", flush=True)
                if callable(found):
                    found(number, frame)
            signal.signal(signal.SIGTERM, lightning)
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0.2)
            signal.signal(signal.SIGTERM, found)
            return "trained"

        jobs = [Job("apr", Path("apr"), (), 2, fit_here), Job("fusion_ekf", Path("ekf"), ("apr",), 0, lambda: "computed")]
        run_jobs(jobs, limit=2, machine=2, logs=Path({str(tmp_path)!r}), say=print, position=str)
    """)
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr[-2000:]
    assert "noted SIGTERM" in result.stdout and "apr: trained and tested" in result.stdout
    assert "fusion_ekf: computed" in result.stdout
