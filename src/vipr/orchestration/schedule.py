"""Running a pipeline's stages: one after another, or side by side where they fit (``--jobs N``).

With ``jobs: 1`` (the default) the stages run in plan order in the pipeline's own process. With
``jobs: N`` a stage may start while others run when every stage it is built on has finished, fewer
than N run, and the intra-op threads of those that run and its own fit in the machine's
(``torch.get_num_threads()``); ready stages start in the order they became ready (a computed
one at once). A stage trains on the threads it always does, whatever runs beside
it: its module's fixed count (``StageModule.cpu_threads``: one for the RPR and PE stages, whose
networks are too small for a second), else the plan's ``threads`` for it (a number, or ``share``:
the machine's threads over ``jobs``), else every core. Only stages of fewer threads than the
machine has pair up, and what runs beside a stage changes none of its figures: those of a plan
are the same at every ``jobs`` (``share`` aside, which follows ``jobs``).

A stage that runs beside others runs in a child process (``python -m vipr.orchestration.schedule``),
its output in ``<out>/logs/<stage>.log``; a stage that runs alone runs in the pipeline's process,
its output on the console. A stop (SIGTERM, Ctrl-C) reaches the pipeline, which passes it on once
to every child: each writes its ``last.ckpt`` and ends, and the pipeline ends as a stopped stage
does, so the same command resumes them all. A child is stopped the same way when the pipeline dies
(Linux's parent-death signal). A stage that fails stops the others so, and the pipeline's error
names the stage and its log.
"""

from __future__ import annotations

import ctypes
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from vipr.core.errors import ConfigError, TrainingInterrupted
from vipr.stages.checkpoints import class_of

STOPS = (signal.SIGTERM, signal.SIGINT)
# How often the pipeline looks whether a child has ended (a child's stage lasts many seconds).
POLL_SECONDS = 0.2


@dataclass
class Job:
    """One stage to run.

    Attributes:
        name: the stage.
        folder: its run folder.
        needs: the stages it is built on (they finish first).
        threads: the intra-op threads it trains on; 0 for a computed stage (run at once, in this process).
        run_here: runs it in this process and returns what was done (``trained``, ``resumed``, ``computed``).
        fit: for a trained stage, what :func:`run_cli` takes (``arguments``, ``test_after_fit``,
            ``threads``), for a child process.
        finish: after a child's success, records the stage as done and returns what was done.
    """

    name: str
    folder: Path
    needs: tuple[str, ...]
    threads: int
    run_here: Callable[[], str]
    fit: dict | None = None
    finish: Callable[[], str] | None = None


def run_cli(arguments: list[str], test_after_fit: Path | None = None, threads: int | None = None) -> None:
    """One ``vipr fit|test`` in this process (a fit then tests ``test_after_fit``, if given) on
    ``threads`` intra-op threads (None: as they are); its error (or a stop by a signal) stops the pipeline."""
    import warnings

    import torch

    from vipr.orchestration.lightning_cli import run_lightning_cli
    from vipr.orchestration.parsing import check_config_files

    previous = torch.get_num_threads()
    check_config_files(arguments)
    try:
        if threads:
            torch.set_num_threads(threads)
        with warnings.catch_warnings():
            # Lightning warns that `args` came from Python while sys.argv holds the pipeline's own.
            warnings.filterwarnings("ignore", message="LightningCLI's args parameter")
            run_lightning_cli(arguments, test_after_fit=test_after_fit)
    except TrainingInterrupted as error:
        # Stopped by a signal after writing last.ckpt (vipr.callbacks.ResumeCheckpoint).
        raise TrainingInterrupted(f"{error} (the same vipr pipeline command resumes the stage)",
                                  error.signal_number) from None
    finally:
        # A stage may lower the thread count for its small networks (StageModule.cpu_threads).
        torch.set_num_threads(previous)
        finish_wandb_run()


def finish_wandb_run() -> None:
    """End the wandb run a stage's WandbLogger started: Lightning leaves it open, and the next
    stage's logger (in this same process) would log into it instead of a run of its own."""
    wandb = sys.modules.get("wandb")
    if wandb is not None and wandb.run is not None:
        wandb.finish()


def model_class(arguments: list[str]) -> type | None:
    """The model class the ``--config`` files of ``arguments`` name (the last ``model.class_path``
    wins, as when they merge); None where none names one, or it does not import (the fit says why)."""
    from vipr.orchestration.parsing import config_paths, expand_recipes, read_yaml

    class_path = None
    for path in config_paths(expand_recipes(arguments)):
        values = read_yaml(path) if path.is_file() else None
        model = values.get("model") if isinstance(values, dict) else None
        if isinstance(model, dict) and isinstance(model.get("class_path"), str):
            class_path = model["class_path"]
    return class_of(class_path)


def fit_threads(arguments: list[str], planned: int | str | None, machine: int, jobs: int) -> int:
    """The intra-op threads a stage's fit with ``arguments`` trains on (see the module docstring):
    ``planned`` is the plan's ``threads`` (a number, ``share``: the machine's over ``jobs``, or None)."""
    fixed = getattr(model_class(arguments), "cpu_threads", None)
    share = machine // jobs if planned == "share" else planned
    return max(1, min(machine, fixed or share or machine))


def run_jobs(jobs: list[Job], *, limit: int, machine: int, logs: Path, say: Callable[[str], None],
             position: Callable[[str], str]) -> None:
    """Run every job, up to ``limit`` at once within ``machine`` threads (see the module docstring).

    Args:
        jobs: in plan order; a job's ``needs`` that are not among them have finished earlier.
        logs: the folder of the children's logs.
        say: prints a line of the pipeline's progress.
        position: the ``[i/n] stage`` prefix of a stage's progress lines.
    """
    order = {job.name: index for index, job in enumerate(jobs)}
    waiting = list(jobs)  # inputs not all done yet
    ready: list[Job] = []  # inputs done, not started, in the order they became so
    pending = {job.name for job in jobs}  # not finished
    running: dict[str, tuple[Job, subprocess.Popen, Path]] = {}
    with _StopRelay(running) as relay:
        stopped = relay.signal
        while waiting or ready or running:
            if stopped and not running:
                break  # the context raises TrainingInterrupted
            for job in [job for job in waiting if not pending & set(job.needs)]:
                waiting.remove(job)
                ready.append(job)
            if limit == 1:
                ready.sort(key=lambda job: order[job.name])  # one at a time: the plan's order
            for job in [] if stopped else _startable(ready, running, limit, machine):
                ready.remove(job)
                if job.threads == 0 or not (running or (limit > 1 and _partner(job, ready, machine))):
                    say(f"{position(job.name)}: fit and test in {job.folder}")
                    done = job.run_here()
                    pending.discard(job.name)
                    say(f"{position(job.name)}: {done}{'' if done == 'computed' else ' and tested'}")
                    break  # what can start has changed
                log = logs / f"{job.name}.log"
                relay.arm()
                running[job.name] = (job, _start_child(job, log), log)
                say(f"{position(job.name)}: fit and test in {job.folder}, beside other stages "
                    f"({job.threads} thread{'s' if job.threads > 1 else ''}; its output: {log})")
            ended = _wait_for_one(running)
            if ended is None:
                continue
            job, process, log = running.pop(ended)
            if not running:
                relay.disarm()
            if process.returncode != 0:
                _stop_all(running, signal_them=not stopped)
                raise _child_error(job, process.returncode, log, stopped)
            pending.discard(job.name)
            say(f"{position(job.name)}: {job.finish()} and tested")


def _startable(ready: list[Job], running: dict, limit: int, machine: int) -> list[Job]:
    """The ready jobs to start now: a computed one alone (at once: it takes moments), else those,
    first ready first, that fit beside the running ones (a later one may pass one that does not fit)."""
    computed = [job for job in ready if job.threads == 0]
    if computed and (limit > 1 or ready[0] is computed[0]):
        return computed[:1]
    used = sum(job.threads for job, _, _ in running.values())
    found = []
    for job in ready:
        if job.threads == 0 or len(running) + len(found) >= limit:
            break
        if (running or found) and used + job.threads > machine:
            continue
        found.append(job)
        used += job.threads
    return found


def _partner(job: Job, ready: list[Job], machine: int) -> bool:
    """Whether another ready job could run beside ``job`` now."""
    return any(other.threads and job.threads + other.threads <= machine for other in ready if other is not job)


def _start_child(job: Job, log: Path) -> subprocess.Popen:
    log.parent.mkdir(parents=True, exist_ok=True)
    request = json.dumps({**job.fit, "parent": os.getpid()})
    with open(log, "w") as output:
        # Its own session: a terminal's Ctrl-C reaches the pipeline alone, which passes it on once
        # (a second Ctrl-C would stop a stage at once, without its last.ckpt).
        return subprocess.Popen([sys.executable, "-m", "vipr.orchestration.schedule", request], stdout=output,
                                stderr=subprocess.STDOUT, start_new_session=True,
                                env={**os.environ, "PYTHONUNBUFFERED": "1"})


def _wait_for_one(running: dict) -> str | None:
    """The name of a child that has ended (waiting a little for one); None when none has yet."""
    if not running:
        return None
    for name, (_, process, _) in running.items():
        if process.poll() is not None:
            return name
    time.sleep(POLL_SECONDS)
    return None


def _stop_all(running: dict, *, signal_them: bool) -> None:
    """Stop every running child with SIGTERM (each writes its last.ckpt first; ``signal_them``
    False: they were signalled already) and wait for them."""
    for _, process, _ in running.values():
        if signal_them and process.poll() is None:
            process.send_signal(signal.SIGTERM)
    for _, process, _ in running.values():
        process.wait()


class _StopRelay:
    """While children run (between :meth:`arm` and :meth:`disarm`), a SIGTERM or SIGINT to the
    pipeline is passed on once to each of them, and noted in :attr:`signal`; once they have ended,
    the pipeline stops with :class:`TrainingInterrupted`. With no child running, the process's own
    handlers act, as with ``jobs: 1`` (a stage in this process installs its own: Lightning's
    SIGTERM handler would call this one too, which must then not stop the process)."""

    def __init__(self, running: dict):
        self.running = running
        self.signal: list[int] = []
        self.previous: dict = {}

    def arm(self) -> None:
        if not self.previous:
            self.previous = {number: signal.signal(number, self._pass_on) for number in STOPS}

    def disarm(self) -> None:
        for number, handler in self.previous.items():
            if handler is not None:  # None: not set from Python, and cannot be put back
                signal.signal(number, handler)
        self.previous = {}

    def _pass_on(self, number, frame) -> None:
        if self.signal:
            return  # once: a second signal would stop a child at once, without its last.ckpt
        self.signal.append(number)
        for _, process, _ in self.running.values():
            if process.poll() is None:
                process.send_signal(number)

    def __enter__(self) -> _StopRelay:
        return self

    def __exit__(self, kind, error, trace) -> None:
        if error is not None:
            _stop_all(self.running, signal_them=not self.signal)  # none trains on past the pipeline's error
        self.disarm()
        if error is None and self.signal:
            raise _stopped(self.signal[0])


def _stopped(number: int, where: str = "") -> TrainingInterrupted:
    return TrainingInterrupted(f"stopped by {signal.Signals(number).name}: every stage that was training wrote its "
                               f"checkpoints/last.ckpt first{where}; the same vipr pipeline command resumes them",
                               number)


def _child_error(job: Job, status: int, log: Path, stopped: list[int]) -> Exception:
    """The pipeline's error for a child that ended with ``status``: stopped by a signal (128 + its
    number from the CLI, or minus it where the signal came before the child's handlers) or failed."""
    if stopped or status > 128 or status < 0:
        number = stopped[0] if stopped else (status - 128 if status > 128 else -status)
        return _stopped(number, f" (stage {job.name}'s output: {log})")
    lines = log.read_text(errors="replace").splitlines() if log.is_file() else []
    said = [line for line in lines if line.startswith("vipr:")] or lines[-5:]
    return ConfigError(f"stage {job.name} failed (exit status {status}; its output: {log}): "
                       + " | ".join(said[-3:]).removeprefix("vipr: error: "))


def _stop_with_parent(parent: int) -> None:
    """SIGTERM to this process when the pipeline dies (even by SIGKILL), so that no stage goes on
    training into a run folder that a rerun of the pipeline takes up again."""
    if sys.platform.startswith("linux"):
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    if os.getppid() != parent:
        os.kill(os.getpid(), signal.SIGTERM)


def child_main(argv: list[str]) -> int:
    """A stage beside others: ``python -m vipr.orchestration.schedule REQUEST`` (a :attr:`Job.fit` as JSON)."""
    request = json.loads(argv[0])
    _stop_with_parent(int(request["parent"]))
    from vipr.orchestration.exit_status import exit_status

    return exit_status(lambda: run_cli(request["arguments"], Path(request["test_after_fit"]), request["threads"]))


if __name__ == "__main__":
    sys.exit(child_main(sys.argv[1:]))
