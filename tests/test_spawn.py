"""sitl.spawn: a swarm's children forked from the launcher behave as fresh interpreters
would (exit codes, stdio, session, command line, atexit), with real forks."""

import atexit
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from sitl.spawn import Forked, argv_of, can_fork

ARGV = [sys.executable, "-u", "-m", "forkee"]


def _run(tmp_path, *args, pipe=True, **kw):
    child = Forked([*ARGV, *args], log=tmp_path / "log", append=False, pipe_stdout=pipe,
                   env={"FORKEE": "yes"}, **kw)
    return child


def test_a_forked_child_is_its_own_session_with_its_args_env_stdio_and_exit_code(tmp_path):
    child = _run(tmp_path, "code", "7")
    assert child.wait(30) == 7 and child.poll() == 7
    out = b""
    while chunk := child.stdout.read():
        out += chunk
    assert out.decode() == f"out yes {['forkee', 'code', '7']} True\n"
    assert (tmp_path / "log").read_text() == "err line\n"
    child.stdout.close()


@pytest.mark.parametrize("what, code, text", [("exit-text", 1, "a reason"),
                                              ("raise", 1, "RuntimeError: boom"),
                                              ("atexit", 0, "child atexit ran")])
def test_what_a_child_ends_with_is_what_the_interpreter_would_make_of_it(tmp_path, what,
                                                                         code, text):
    def launchers() -> None:
        print("the launcher's atexit", file=sys.stderr)

    atexit.register(launchers)
    try:
        child = _run(tmp_path, what, pipe=False)
    finally:
        atexit.unregister(launchers)
    assert child.stdout is None and child.wait(30) == code
    log = (tmp_path / "log").read_text()
    assert text in log and "the launcher's atexit" not in log


def test_signals_and_the_command_line_of_a_running_child(tmp_path):
    child = _run(tmp_path, "sleep", "--id", "2", "--overrides", '{"a": 1}', pipe=False)
    try:
        with pytest.raises(subprocess.TimeoutExpired):
            child.wait(0.3)
        for _ in range(200):  # the title is set just after the fork
            argv = argv_of(Path(f"/proc/{child.pid}/cmdline").read_bytes())
            if "forkee" in argv:
                break
            threading.Event().wait(0.01)
        assert argv == [*ARGV, "sleep", "--id", "2", "--overrides", '{"a": 1}']
    finally:
        child.send_signal(signal.SIGTERM)
    assert child.wait(30) == -signal.SIGTERM
    child.kill()  # reaped already: nothing to signal, no error
    assert child.poll() == -signal.SIGTERM


def test_no_fork_with_threads_or_rerun_loaded(monkeypatch):
    monkeypatch.delitem(sys.modules, "rerun_bindings", raising=False)  # other tests load it
    assert can_fork() is None
    stop = threading.Event()
    thread = threading.Thread(target=stop.wait)
    thread.start()
    try:
        assert can_fork() == "the launcher runs 2 threads"
    finally:
        stop.set()
        thread.join()
    monkeypatch.setitem(sys.modules, "rerun_bindings", object())
    assert "Rerun" in can_fork()


def test_argv_of_reads_both_kinds_of_command_line():
    assert argv_of(b"python\0-m\0sitl.plant\0--id\0{\"a\": 1}\0") == \
        ["python", "-m", "sitl.plant", "--id", '{"a": 1}']
    assert argv_of(b"python -m sitl.plant --id '{\"a\": 1}'\0\0\0") == \
        ["python", "-m", "sitl.plant", "--id", '{"a": 1}']
    assert argv_of(b"python 'unbalanced\0") == ["python", "'unbalanced"]
