"""A service's stop signals (services.runtime.lifecycle.stop_on_signals), in real processes.

Each case runs a small Python program that takes its stop the way every service does and gets a
real SIGINT or SIGTERM from this test.
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from tests.support.cell_client import process_running

ROOT = Path(__file__).resolve().parents[1]

# A loop that spends most of its time inside `stop.wait`, holding the event's own lock: a Python
# signal handler that set the event there waited for that lock forever (3 SIGINTs in 5 hung).
SPINNER = """
    import sys, time
    from services.runtime.lifecycle import stop_on_signals
    stop = stop_on_signals(1.0)
    print("ready", flush=True)
    while not stop.wait(0):
        pass
    print("stopped cleanly", flush=True)
"""

# The main thread stuck in native code (a pthread mutex another thread holds for 6 s: it never
# returns early on a signal, and runs no Python handler until it returns).
STUCK = """
    import ctypes, threading, time
    from services.runtime.lifecycle import stop_on_signals
    libc = ctypes.CDLL(None)
    mutex = ctypes.create_string_buffer(64)  # zeroed: PTHREAD_MUTEX_INITIALIZER
    stop = stop_on_signals(1.0)
    held = threading.Event()
    seen = []

    def holder():
        libc.pthread_mutex_lock(mutex)
        held.set()
        time.sleep(6.0)
        libc.pthread_mutex_unlock(mutex)

    def witness():
        stop.wait()
        seen.append(time.monotonic())
        print("stop seen", flush=True)

    threading.Thread(target=holder, daemon=True).start()
    threading.Thread(target=witness, daemon=True).start()
    held.wait()
    print("ready", flush=True)
    libc.pthread_mutex_lock(mutex)  # blocks the main thread in native code for 6 s
    print("main thread back", flush=True)
"""


# A child forked after the stop was taken (as a multiprocessing pool forks its workers) and ended
# with SIGTERM (as the pool ends them): it wrote its signal into its parent's pipe, which stopped
# the parent, and itself stayed alive.
FORKED = """
    import os, signal, time
    from services.runtime.lifecycle import stop_on_signals
    stop = stop_on_signals(1.0)
    print("ready", flush=True)
    pid = os.fork()
    if pid == 0:
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(5.0)
        os._exit(3)
    _, status = os.waitpid(pid, 0)
    ended = os.WIFSIGNALED(status) and os.WTERMSIG(status) == signal.SIGTERM
    print("child ended by its SIGTERM" if ended else f"child status {status}", flush=True)
    time.sleep(1.5)
    print("parent stopped" if stop.is_set() else "parent running on", flush=True)
"""


def _start(program: str) -> subprocess.Popen:
    proc = subprocess.Popen(
        [sys.executable, "-c", textwrap.dedent(program)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout is not None
    assert proc.stdout.readline().strip() == "ready", proc.stderr.read() if proc.stderr else ""
    return proc


def _finish(proc: subprocess.Popen, timeout_s: float) -> tuple[int, str, str]:
    try:
        out, err = proc.communicate(timeout=timeout_s)
    finally:
        if proc.poll() is None:
            proc.kill()
    return proc.returncode, out, err


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_in_the_middle_of_the_loops_own_wait_stops_it_cleanly(sig):
    rng = random.Random(sig)
    for _ in range(8):  # the old handler hung each with a chance of 3 in 5
        proc = _start(SPINNER)
        time.sleep(rng.uniform(0.0, 0.05))
        proc.send_signal(sig)
        rc, out, err = _finish(proc, 10.0)
        assert rc == 0 and "stopped cleanly" in out, (rc, out, err)
        assert "shutdown took longer" not in err


def test_the_grace_runs_from_the_signal_even_while_the_main_thread_is_stuck_in_native_code():
    proc = _start(STUCK)
    signalled = time.monotonic()
    proc.send_signal(signal.SIGINT)
    rc, out, err = _finish(proc, 15.0)
    took = time.monotonic() - signalled
    assert "stop seen" in out, (out, err)  # the event was set while the main thread was stuck
    assert "main thread back" not in out  # and the process did not wait for it (6 s)
    assert rc == 1 and "shutdown took longer than 1 s: exiting now" in err, (rc, err)
    assert took < 5.0, took  # 1 s of grace; a Python handler would have run only after 6 s


def test_a_forked_childs_signal_ends_the_child_and_not_its_parent():
    proc = _start(FORKED)
    rc, out, err = _finish(proc, 15.0)
    assert rc == 0 and "shutdown took longer" not in err, (rc, out, err)
    assert "child ended by its SIGTERM" in out and "parent running on" in out, (out, err)


# A service started with the parent's pid in `PARENT_ENV` (as the launcher starts every one), by
# a parent that is then killed outright: it stops itself, cleanly, as on SIGTERM.
ORPHAN_PARENT = """
    import os, subprocess, sys, time
    from services.runtime.lifecycle import PARENT_ENV
    child = subprocess.Popen(
        [sys.executable, "-c", sys.argv[1]],
        stdout=open(sys.argv[2], "w"), stderr=subprocess.STDOUT,
        env={**os.environ, PARENT_ENV: str(os.getpid())},
    )
    print(child.pid, flush=True)
    time.sleep(60.0)
"""
ORPHAN_CHILD = """
import os, time
from services.runtime.lifecycle import PARENT_ENV, stop_on_signals
stop = stop_on_signals(1.0)
print("ready", PARENT_ENV in os.environ, flush=True)
while not stop.wait(0.1):
    print("tick", flush=True)
print("stopped cleanly", flush=True)
"""


def _gone(pid: int) -> bool:
    """The process has exited (reaped, or a zombie no one has reaped yet)."""
    return not process_running(pid)


def _wait_for(test, timeout_s: float) -> float:
    t0 = time.monotonic()
    while not test():
        assert time.monotonic() - t0 < timeout_s, f"not within {timeout_s} s"
        time.sleep(0.02)
    return time.monotonic() - t0


def test_a_process_whose_parent_is_killed_outright_stops_itself_cleanly(tmp_path):
    log = tmp_path / "child.log"
    parent = subprocess.Popen(
        [sys.executable, "-c", textwrap.dedent(ORPHAN_PARENT), ORPHAN_CHILD, str(log)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        text=True,
    )
    child = None
    try:
        assert parent.stdout is not None
        child = int(parent.stdout.readline())
        _wait_for(lambda: "ready" in log.read_text(), 30.0)
        # the variable is its own, not handed on to what it starts
        assert log.read_text().startswith("ready False"), log.read_text()
        # with its parent there it runs on: ten ticks, five of the watch's polls
        _wait_for(lambda: log.read_text().count("tick") >= 10, 30.0)
        assert not _gone(child), log.read_text()
        parent.kill()
        parent.wait()
        took = _wait_for(lambda: _gone(child), 5.0)
    finally:
        if parent.poll() is None:
            parent.kill()
        if child is not None and not _gone(child):  # never left running, whatever failed
            os.kill(child, signal.SIGKILL)
    text = log.read_text()
    assert f"(pid {parent.pid}) is gone: stopping" in text and "stopped cleanly" in text, text
    assert "shutdown took longer" not in text, text
    assert took < 1.0, took  # one poll (0.2 s) and the stop
