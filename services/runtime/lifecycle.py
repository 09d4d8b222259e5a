"""A service process from start to end: its logging, its stop signals, its final word, its exit."""

from __future__ import annotations

import contextlib
import gc
import logging
import os
import signal
import sys
import threading
import time
from typing import NoReturn

from services.runtime.traffic import TRAFFIC, TRAFFIC_DIR_ENV

GC_ENV = "COBOTGEAR_GC"  # the collector's policy once a service is up: see `settle_memory`
GC_POLICIES = ("python", "freeze")
GC_DEFAULT = "freeze"  # measured and kept in `cobotgear bench levers` (docs/performance.md)
SHUTDOWN_GRACE_S = 1.5  # after SIGINT/SIGTERM a service has this long to stop, then it exits
# Set by whatever starts a cell's processes (the launcher, a test's or the fault harness's cell):
# the pid of that parent. Once it is no longer this process's parent, the process stops as on
# SIGTERM (see `watch_parent`).
PARENT_ENV = "COBOTGEAR_PARENT_PID"
PARENT_POLL_S = 0.2
LAST_WORDS_S = 0.05  # how long a service waits after its last puts before its session closes


def setup_logging(service: str, level: str = "INFO") -> logging.Logger:
    logging.basicConfig(
        stream=sys.stderr,
        level=getattr(logging, level.upper(), logging.INFO),
        format=f"%(asctime)s {service} %(levelname)s %(name)s: %(message)s",
    )
    return logging.getLogger(f"cobotgear.{service}")


def settle_memory(log: logging.Logger) -> str:
    """Apply the garbage collector's policy (`GC_ENV`, else `GC_DEFAULT`) once start-up is done,
    and return it.

    `freeze`: collect once, then move every object alive after start-up (modules, the arm model,
    the configs) into the permanent generation, so that no later pass walks them; what the loop
    leaves as garbage is still collected as before. A full pass over a service's start-up heap
    takes milliseconds, longer than a control period, and a loaded machine can stretch it to tens
    (docs/performance.md: the longest pass on the control path, each way). `python`: Python's
    own collector, untouched. Another value is logged and the default used.
    """
    policy = os.environ.get(GC_ENV, GC_DEFAULT)
    if policy not in GC_POLICIES:
        log.error(
            "%s=%r is not a collector policy (%s): using %s",
            GC_ENV,
            policy,
            ", ".join(GC_POLICIES),
            GC_DEFAULT,
        )
        policy = GC_DEFAULT
    if policy == "freeze":
        gc.collect()
        gc.freeze()
    return policy


def release_memory() -> None:
    """Undo `freeze` at the end (a service's `Node` does, as it closes): a frozen object is never
    freed, so the interpreter's exit would leave the start-up heap standing, and ruckig's
    extension (built with nanobind) would report each of its objects in it as leaked."""
    gc.unfreeze()


def let_last_puts_leave() -> None:
    """Wait `LAST_WORDS_S` after a service's last puts (its zero commands, its final states).

    Zenoh sends a put asynchronously, and a session closed at once may drop what is still
    queued. On the way, a final word put with `Publisher.put(last=True)` is never dropped for
    congestion; this wait lets it leave before the session goes."""
    time.sleep(LAST_WORDS_S)


def stop_on_signals(grace_s: float = SHUTDOWN_GRACE_S) -> threading.Event:
    """An event set by SIGINT or SIGTERM (main thread only).

    The loop sees the event and leaves its robot at zero; should its cleanup hang after that
    (a session that will not close, a backend that will not disconnect), the process exits
    anyway `grace_s` after the signal, with status 1 and a line saying so, so a cell always
    stops within the launcher's patience.

    The event is set by a thread of its own, never by the Python signal handler. A handler runs
    in the main thread between two of its bytecodes, and `Event.set` takes the event's lock:
    when the signal lands while the loop itself holds that lock (inside its `stop.wait`), the
    handler waits for a lock its own thread holds, forever. That hung 3 in 100 SIGINTs of a
    loop pacing itself with `stop.wait`, and 3 in 5 of one spinning on `stop.wait(0)`
    (tests/test_runtime_signals.py), and each ended in the forced exit, its zero commands and
    last words unsent. Instead the interpreter's C-level handler writes the signal's number to
    a pipe (`signal.set_wakeup_fd`) the moment it arrives, and the thread reading the pipe sets
    the event and starts the grace: this also holds when the main thread is stuck in native
    code and would never run a Python handler. Every call hands out its own event; one signal
    sets them all.
    """
    stop = threading.Event()
    with _SIGNALS_LOCK:
        _STOPS.append((stop, grace_s))
        if not _SIGNALS_WATCHED:
            _watch_signals()
    return stop


_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
_STOPS: list[tuple[threading.Event, float]] = []  # what stop_on_signals has handed out
_SIGNALS_LOCK = threading.Lock()
_SIGNALS_WATCHED: list[int] = []  # the wakeup pipe's two ends, once it is watched


def _watch_signals() -> None:
    read_fd, write_fd = os.pipe()
    os.set_blocking(write_fd, False)  # the C handler must never block: a full pipe drops bytes
    for signum in _STOP_SIGNALS:
        signal.signal(signum, _on_signal)
    signal.set_wakeup_fd(write_fd, warn_on_full_buffer=False)
    _SIGNALS_WATCHED.extend((read_fd, write_fd))
    threading.Thread(
        target=_stop_on_first_signal, args=(read_fd,), name="stop-on-signals", daemon=True
    ).start()
    watch_parent()


def watch_parent() -> None:
    """Stop this process, as SIGTERM would, once the parent named by `PARENT_ENV` has gone.

    A launcher stops its services in order on SIGINT or SIGTERM; killed outright (SIGKILL, an
    OOM kill, a test run ended with `pkill`) it stopped none of them, and a whole cell went on
    running with no one to stop it: six services for two hours here, half a core, holding their
    ports. A process started with `PARENT_ENV` checks every `PARENT_POLL_S` that the pid is still
    its parent (an orphan is adopted by init or a subreaper) and, once it is not, says so and
    sends itself SIGTERM: the same clean stop, robot at zero and last words, and the same grace.
    The variable is taken out of this process's environment, so what it starts in turn does not
    take this process's parent for its own. Not set (compose, systemd, a service started by
    hand): nothing is watched."""
    text = os.environ.pop(PARENT_ENV, None)
    if text is None:
        return
    try:
        pid = int(text)
    except ValueError:
        print(f"{PARENT_ENV}={text!r} is not a pid: the parent is not watched", file=sys.stderr)
        return
    threading.Thread(
        target=_stop_once_orphaned, args=(pid,), name="watch-parent", daemon=True
    ).start()


def _stop_once_orphaned(pid: int) -> None:
    while os.getppid() == pid:
        time.sleep(PARENT_POLL_S)
    print(f"the process that started this one (pid {pid}) is gone: stopping", file=sys.stderr,
          flush=True)  # fmt: skip
    os.kill(os.getpid(), signal.SIGTERM)


def _forget_signals_in_child() -> None:
    """A child forked after `stop_on_signals` (a multiprocessing worker) has no thread reading
    the pipe it inherited, which is its parent's: its own SIGTERM, a pool's way to end it, went
    into that pipe and stopped the parent (a test run whose campaign pool ended stopped pytest).
    It gets the default handlers back, and no stop of its parent's."""
    global _SIGNALS_LOCK
    _SIGNALS_LOCK = threading.Lock()  # another thread may have held it at the fork
    if not _SIGNALS_WATCHED:
        return
    with contextlib.suppress(ValueError):  # forked from a thread that is not the main one
        signal.set_wakeup_fd(-1)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
    for fd in _SIGNALS_WATCHED:
        with contextlib.suppress(OSError):
            os.close(fd)
    _SIGNALS_WATCHED.clear()
    _STOPS.clear()


os.register_at_fork(after_in_child=_forget_signals_in_child)


def _on_signal(signum, _frame) -> None:
    """The Python-level handler does nothing: the wakeup pipe has carried the signal already."""


def _force_exit(grace_s: float) -> None:
    print(f"shutdown took longer than {grace_s:g} s: exiting now", file=sys.stderr, flush=True)
    os._exit(1)


def _stop_on_first_signal(read_fd: int) -> None:
    while not any(b in _STOP_SIGNALS for b in os.read(read_fd, 64)):
        pass
    TRAFFIC.close()
    with _SIGNALS_LOCK:
        stops = list(_STOPS)
    grace_s = min(g for _, g in stops)
    timer = threading.Timer(grace_s, _force_exit, args=(grace_s,))
    timer.daemon = True
    timer.start()
    for stop, _ in stops:
        stop.set()


def exit_now(status: int) -> NoReturn:
    """End a service process at once once its `main` has returned (and left its robot at zero).

    Interpreter teardown of the native runtimes (Zenoh, MuJoCo, pinocchio) took up to 1.8 s
    after the loop had stopped (15 ms) in a trial of ten SIGINTs here; nothing in it matters
    once logs and output are flushed.
    """
    directory = os.environ.get(TRAFFIC_DIR_ENV)
    if directory:
        try:
            TRAFFIC.write(directory)
        except OSError as exc:
            print(f"traffic figures not written to {directory}: {exc}", file=sys.stderr)
    logging.shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(status)
