"""A module for tests/test_spawn.py to fork into: ``main(args)`` does what args say."""

import atexit
import os
import sys
import time


def main(args: list[str]) -> int:
    what = args[0]
    print(f"out {os.environ.get('FORKEE')} {sys.argv} {os.getsid(0) == os.getpid()}")
    print("err line", file=sys.stderr)
    if what == "exit-text":
        raise SystemExit("a reason")
    if what == "raise":
        raise RuntimeError("boom")
    if what == "sleep":
        time.sleep(60)
    if what == "atexit":
        atexit.register(lambda: print("child atexit ran", file=sys.stderr))
    return int(args[1]) if len(args) > 1 else 0
