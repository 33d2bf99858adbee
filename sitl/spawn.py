"""Starting a swarm's children: forked from the launcher, or as fresh interpreters.

Theory of operation
-------------------
A fresh ``python -m chaoslink.agent`` spends about 2.6 s of CPU before its first
period (py-spy, five-robots): 1.1 s importing numpy, numba, pymavlink and Rerun, 0.75 s
loading the compiled kernel from numba's cache, the rest building its state. Seven of
them on two cores were 11 s of every swarm's start, and the same again for every agent
restarted by ``--respawn``. The launcher has imported those modules and warmed the
kernel already, so on Linux it *forks* each child (``fork``, the default there): the
child drops what a fresh interpreter would not have (the launcher's session, signal
handlers, stdio buffers, atexit handlers and logging), takes on the command line it
would have had (``setproctitle``: ``ps`` and the tools that find a part by its command
line see the same), and calls its module's ``main(args)``. Each child is still its own
process with its own sockets, clock and recording part.

Forking is only safe from a process with a single thread. Rerun starts threads when
it is imported, so nothing the launcher runs before its children are up imports it
(:mod:`chaoslink.runs` imports the recording module only where it is used), and the
CLI's progress bar refreshes without a thread. :func:`can_fork` checks, and the
launcher starts its children with ``exec`` (``subprocess.Popen``, exactly as before)
when it cannot fork or is told to (``--start-method exec``).
"""

from __future__ import annotations

import atexit
import gc
import importlib
import io
import logging
import os
import shlex
import signal
import subprocess
import sys
import threading
import time
import traceback
from pathlib import Path
from typing import ClassVar, NoReturn

START_METHODS = ("fork", "exec")
DEFAULT_START_METHOD = "fork" if sys.platform == "linux" else "exec"


def can_fork() -> str | None:
    """None if this process can fork its children, else why not."""
    if not hasattr(os, "fork") or sys.platform != "linux":
        return f"fork is not used on {sys.platform}"
    if "rerun_bindings" in sys.modules:
        return "Rerun is loaded in the launcher (its threads do not survive a fork)"
    if threading.active_count() > 1:
        return f"the launcher runs {threading.active_count()} threads"
    return None


def module_of(argv: list[str]) -> tuple[str, list[str]]:
    """``[python, -u, -m, MODULE, *args]`` → (MODULE, args)."""
    at = argv.index("-m")
    return argv[at + 1], argv[at + 2:]


class Forked:
    """A child forked from this process, with the part of :class:`subprocess.Popen` that
    the supervisor uses (``pid``, ``poll``, ``wait``, ``send_signal``, ``kill``,
    ``stdout``)."""

    _pipes: ClassVar[set[int]] = set()  # our ends of earlier children's pipes: not inherited

    def __init__(self, argv: list[str], *, log: Path, append: bool, pipe_stdout: bool,
                 env: dict[str, str]) -> None:
        module, args = module_of(argv)
        main = importlib.import_module(module).main  # here, once: every later fork has it
        ours = theirs = None
        if pipe_stdout:
            ours, theirs = os.pipe()
        err = os.open(log, os.O_WRONLY | os.O_CREAT | (os.O_APPEND if append else os.O_TRUNC),
                      0o644)
        sys.stdout.flush()
        sys.stderr.flush()
        gc.freeze()  # the child's first collection skips all it inherits (gc docs: fork)
        pid = os.fork()
        if pid == 0:
            _become(main, module, args, argv, theirs, err, env,
                    {*Forked._pipes, *([ours] if ours is not None else [])})
        os.close(err)
        if theirs is not None:
            os.close(theirs)
            Forked._pipes.add(ours)
        self.args, self.pid, self.returncode = argv, pid, None
        self.stdout = None if ours is None else _Pipe(ours)

    def poll(self) -> int | None:
        if self.returncode is None:
            pid, status = os.waitpid(self.pid, os.WNOHANG)
            if pid:
                self._reaped(status)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        if timeout is None:
            if self.returncode is None:
                self._reaped(os.waitpid(self.pid, 0)[1])
            return self.returncode
        deadline = time.monotonic() + timeout
        while self.poll() is None:
            if time.monotonic() >= deadline:
                raise subprocess.TimeoutExpired(self.args, timeout)
            time.sleep(0.005)
        return self.returncode

    def send_signal(self, signum: int) -> None:
        if self.poll() is None:
            os.kill(self.pid, signum)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def _reaped(self, status: int) -> None:
        self.returncode = os.waitstatus_to_exitcode(status)


class _Pipe(io.FileIO):
    """Our end of a child's stdout, read without blocking."""

    def __init__(self, fd: int) -> None:
        super().__init__(fd, "rb")
        os.set_blocking(fd, False)

    def close(self) -> None:
        if not self.closed:
            Forked._pipes.discard(self.fileno())
        super().close()


def _become(main, module: str, args: list[str], argv: list[str], stdout: int | None,
            stderr: int, env: dict[str, str], inherited: set[int]) -> NoReturn:
    """In the forked child: become ``python -u -m MODULE ARGS`` and exit with its code."""
    code: object = 1
    try:
        os.setsid()  # as start_new_session=True: a Ctrl-C at the terminal is the launcher's
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        null = os.open(os.devnull, os.O_RDWR)
        os.dup2(null, 0)
        os.dup2(null if stdout is None else stdout, 1)
        os.dup2(stderr, 2)
        for fd in {null, stdout, stderr, *inherited} - {None, 0, 1, 2}:
            os.close(fd)
        sys.stdin = io.TextIOWrapper(io.FileIO(0, "r", closefd=False))
        sys.stdout = io.TextIOWrapper(io.FileIO(1, "w", closefd=False), write_through=True)
        sys.stderr = io.TextIOWrapper(io.FileIO(2, "w", closefd=False), write_through=True,
                                      errors="backslashreplace")
        os.environ.update(env)
        import setproctitle

        setproctitle.setproctitle(shlex.join(argv))
        logging.root.handlers.clear()  # the module's main configures its own
        atexit._clear()  # the launcher's handlers are the launcher's
        sys.argv = [module, *args]
        code = main(args)
    except SystemExit as exc:
        code = exc.code
    except BaseException:  # noqa: BLE001  as the interpreter would: the traceback, to the log
        traceback.print_exc()
        code = 1
    finally:
        try:
            atexit._run_exitfuncs()  # the child's own (Rerun's flush among them)
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(_exit_status(code))


def _exit_status(code: object) -> int:
    """What the interpreter makes of ``SystemExit(code)``."""
    if code is None:
        return 0
    if isinstance(code, int):
        return code & 0xFF
    print(code, file=sys.stderr)
    return 1


def argv_of(cmdline: bytes) -> list[str]:
    """A process's arguments from its ``/proc/PID/cmdline``: NUL-separated as exec'd, or
    one shell-quoted title as a forked child sets it."""
    parts = cmdline.rstrip(b"\0").split(b"\0")
    if len(parts) > 1:
        return [p.decode(errors="replace") for p in parts]
    try:
        return shlex.split(parts[0].decode(errors="replace"))
    except ValueError:
        return parts[0].decode(errors="replace").split()
