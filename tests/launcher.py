"""`python -m vipr` for the tests, without importing torch and Lightning again for each command.

A fresh ``vipr`` process spends about ten seconds of this machine's CPU importing torch,
torchvision and Lightning (``python benchmarks/startup.py``) before it reads its first option; the
tests start a few dozen. :func:`start` runs the command instead in a child forked from a
server process (``multiprocessing``'s forkserver) that has imported ``vipr``'s CLI once per test
worker. The child is still a process of its own: the shipped entry point
(``vipr.orchestration.cli.main``) with the given arguments, environment, working directory and
captured output, stopped by real signals and exiting with the status a user's shell would see.

What it cannot be is a process that imports afresh, so the tests of start-up itself (the console
script, imports on their own) keep real fresh processes. Under DDP the forked process is rank 0;
Lightning's launcher starts rank 1 as a fresh ``python -m vipr`` (or script) process from it.
"""

from __future__ import annotations

import atexit
import multiprocessing
import os
import runpy
import signal
import subprocess
import sys
import tempfile
import traceback
from pathlib import Path

# What the server imports before it forks: everything a command's start-up spends its time on.
PRELOAD = ["vipr.orchestration.cli", "vipr.orchestration.lightning_cli", "vipr.orchestration.pipeline"]

_context = None


def _server():
    global _context
    if _context is None:
        _context = multiprocessing.get_context("forkserver")
        _context.set_forkserver_preload(PRELOAD)
    return _context


def _run(arguments: list[str], env: dict[str, str], cwd: str, stdout: str, stderr: str, script: str | None,
         new_session: bool) -> None:
    """The child: ``python -m vipr <arguments>`` (or ``python <script> <arguments>``) as a fresh
    interpreter would run it."""
    if new_session:
        os.setsid()
    os.environ.clear()
    os.environ.update(env)
    # What a fresh interpreter takes from the environment at start-up.
    for entry in reversed([entry for entry in env.get("PYTHONPATH", "").split(os.pathsep) if entry]):
        sys.path.insert(0, entry)
    os.chdir(cwd)
    for descriptor, path, mode in ((0, os.devnull, os.O_RDONLY), (1, stdout, os.O_WRONLY | os.O_APPEND),
                                   (2, stderr, os.O_WRONLY | os.O_APPEND)):
        opened = os.open(path, mode)
        os.dup2(opened, descriptor)
        os.close(opened)
    # A child of the forkserver defaults to starting its own processes (DataLoader workers) through
    # a forkserver too, whose workers would not see this process die; a fresh interpreter forks.
    multiprocessing.set_start_method(None, force=True)
    for number in (signal.SIGINT, signal.SIGTERM, signal.SIGUSR1, signal.SIGCHLD):
        signal.signal(number, signal.default_int_handler if number == signal.SIGINT else signal.SIG_DFL)
    if "OMP_NUM_THREADS" in env:
        import torch

        torch.set_num_threads(int(env["OMP_NUM_THREADS"]))
    code: object = 1
    try:
        # As `python -m vipr` and `python script` do: __main__ and sys.argv[0] are the module's
        # (Lightning's DDP launcher starts rank 1 from them).
        if script is None:
            sys.argv = ["-m", *arguments]
            runpy.run_module("vipr", run_name="__main__", alter_sys=True)
        else:
            sys.argv = [script, *arguments]
            runpy.run_path(script, run_name="__main__")
        code = 0
    except SystemExit as error:
        code = error.code
    except BaseException:
        traceback.print_exc()
        code = 1
    finally:
        atexit._run_exitfuncs()
        sys.stdout.flush()
        sys.stderr.flush()
    if code is None:
        code = 0
    elif not isinstance(code, int):
        print(code, file=sys.stderr)
        code = 1
    os._exit(code)


class Command:
    """A running ``vipr`` command, with the parts of :class:`subprocess.Popen` the tests use."""

    def __init__(self, arguments: list[str], env: dict[str, str] | None = None, cwd: str | Path | None = None, *,
                 script: str | Path | None = None, stderr: str | Path | None = None, new_session: bool = False):
        self.args = ["vipr" if script is None else str(script), *map(str, arguments)]
        self._folder = tempfile.TemporaryDirectory(prefix="vipr-command-")
        self._stdout = Path(self._folder.name) / "stdout"
        self._stderr = Path(self._folder.name) / "stderr" if stderr is None else Path(stderr)
        self._stdout.touch()
        self._stderr.write_text("")
        self._process = _server().Process(
            target=_run, args=(self.args[1:], dict(os.environ if env is None else env),
                               str(os.getcwd() if cwd is None else cwd), str(self._stdout), str(self._stderr),
                               None if script is None else str(script), new_session))
        self._process.start()
        self.pid = self._process.pid
        self.stderr = open(self._stderr, encoding="utf-8", errors="replace")

    @property
    def returncode(self) -> int | None:
        return self._process.exitcode

    def poll(self) -> int | None:
        return self._process.exitcode

    def wait(self, timeout: float | None = None) -> int:
        self._process.join(timeout)
        if self._process.exitcode is None:
            raise subprocess.TimeoutExpired(self.args, timeout)
        return self._process.exitcode

    def send_signal(self, number: int) -> None:
        os.kill(self.pid, number)

    def kill(self) -> None:
        self._process.kill()

    def communicate(self, timeout: float | None = None) -> tuple[str, str]:
        """Wait for the end; the whole stdout and stderr (a timeout kills the command first)."""
        try:
            self.wait(timeout)
        except subprocess.TimeoutExpired:
            self.kill()
            self.wait()
            raise
        return (self._stdout.read_text(encoding="utf-8", errors="replace"),
                self._stderr.read_text(encoding="utf-8", errors="replace"))

    def close(self) -> None:
        self.stderr.close()
        self._folder.cleanup()

    def __del__(self):
        try:
            if self._process.exitcode is None:
                self._process.kill()
                self._process.join(10)
            self.close()
        except Exception:
            pass


def start(arguments: list[str], env: dict[str, str] | None = None, cwd: str | Path | None = None,
          **options) -> Command:
    """Start ``vipr <arguments>`` (see the module docstring); ``env`` replaces the environment.

    Options: ``script`` runs ``python <script> <arguments>`` instead; ``stderr`` appends the
    command's stderr to that file; ``new_session`` starts it in a session and process group of
    its own (``start_new_session`` of :class:`subprocess.Popen`).
    """
    return Command(arguments, env, cwd, **options)


def start_ranks(arguments: list[str], ranks: int, env: dict[str, str] | None = None, **options) -> list[Command]:
    """``vipr <arguments>`` once per DDP rank, as ``torchrun --nproc_per_node <ranks>`` starts them:
    each rank a process of its own with torchelastic's variables (Lightning then starts no
    processes itself), on a free local port. ``env`` and ``options`` as :func:`start`."""
    from helpers import free_port

    port = free_port()
    base = dict(os.environ if env is None else env)
    return [start(arguments, {**base, "TORCHELASTIC_RUN_ID": "vipr-tests", "MASTER_ADDR": "127.0.0.1",
                              "MASTER_PORT": str(port), "WORLD_SIZE": str(ranks), "LOCAL_WORLD_SIZE": str(ranks),
                              "RANK": str(rank), "LOCAL_RANK": str(rank), "GROUP_RANK": "0"}, **options)
            for rank in range(ranks)]


def end_all(commands: list[Command]) -> None:
    """Kill those of ``commands`` still running, wait for them and close every one: the other ranks
    of a DDP run whose rank failed would wait for it in a collective."""
    for command in commands:
        if command.poll() is None:
            command.kill()
            command.wait()
        command.close()


def run(arguments: list[str], env: dict[str, str] | None = None, cwd: str | Path | None = None,
        timeout: float = 300, **options) -> subprocess.CompletedProcess:
    """``vipr <arguments>`` to its end, as :func:`subprocess.run` with ``capture_output=True, text=True``."""
    command = start(arguments, env, cwd, **options)
    try:
        stdout, stderr = command.communicate(timeout)
        return subprocess.CompletedProcess(command.args, command.returncode, stdout, stderr)
    finally:
        command.close()
