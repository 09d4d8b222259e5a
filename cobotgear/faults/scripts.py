"""What a case does to its cell: the scripts a case's `Action` names, each given its Run."""

from __future__ import annotations

import contextlib
import signal
import subprocess
import time
from collections.abc import Callable

import numpy as np

from cobotgear.faults.cases import Case
from cobotgear.faults.config import FAR_M, TRIANGLE, S
from cobotgear.faults.geometry import ahead_on_path, chase
from cobotgear.faults.live import ended
from cobotgear.faults.run import Run


def kill(r: Run, kind: str) -> None:
    r.fault(r.signal(kind, signal.SIGKILL))
    r.wait(r.cfg.window_s)


def stop(r: Run, kind: str) -> None:
    r.fault(r.signal(kind, signal.SIGSTOP))
    r.wait(r.cfg.stop_hold_s)
    r.removed(r.signal(kind, signal.SIGCONT))
    r.wait(r.cfg.window_s)


def sigint(r: Run, kind: str) -> None:
    r.fault(r.signal(kind, signal.SIGINT))
    r.figures["exit_s"] = r.wait_exit(kind, r.cfg.shutdown_within_s + r.cfg.window_s)
    r.wait(r.cfg.window_s)


def sigint_cell(r: Run) -> None:
    """Ctrl-C: the launcher stops its services in order, each after the one before has ended.

    A service's own shutdown time is from the end of the group before it (or the signal) to its
    own end; `exit_s` is the slowest, `service_exit_s` each one's.
    """
    from cobotgear.launcher import STOP_ORDER

    t = time.monotonic_ns()
    r.cell.proc.send_signal(signal.SIGINT)
    r.fault(t)
    gone: dict[str, int] = {}
    deadline = time.monotonic() + r.cfg.shutdown_within_s * 10
    while len(gone) < len(r.cell.services) and time.monotonic() < deadline:
        for kind, (pid, argv) in r.cell.services.items():
            if kind not in gone and ended(pid, argv):
                gone[kind] = time.monotonic_ns()
        time.sleep(0.002)
    with contextlib.suppress(subprocess.TimeoutExpired):
        r.cell.proc.wait(r.cfg.shutdown_within_s * 2)
    own: dict[str, float | None] = {}
    prev = t
    for kind in STOP_ORDER:
        if kind in r.cell.services:
            own[kind] = None if kind not in gone else round((gone[kind] - prev) / S, 3)
            prev = gone.get(kind, prev)
    times = [x for x in own.values() if x is not None]
    r.figures["service_exit_s"] = own
    r.figures["exit_s"] = max(times) if len(times) == len(own) else None
    r.figures["launcher_exit_s"] = r.cell.exit_after_s(t)


def _place_hand(r: Run, where: str) -> None:
    """Put the FakeTracker's hand where the case needs it, and wait for the cell to react.

    beside±: 7 cm beside the TCP in the direction a positive (negative) base rotation moves it,
             3 cm below it (dRO ≈ 7.6 cm < dACT; 7 mm from the wrist's hull at rest), then
             wait for the supervisor's free-drive.
    ahead:   on the triangle 0.3 m ahead of the TCP along its path, at the TCP's height, come
             to at GLIDE_M_S as a hand moves (a hand that jumps there is implausible tracking,
             a protective stop before the fault, and the case's premise of a moving arm fails),
             then wait until the arm moves again: the default law, which sees the hands'
             velocities, holds the arm for a hand that comes at it that fast, and a fault on an
             arm still held is not measured.
    """
    tcp = r.tcp()
    if where.startswith("beside"):
        sign = 1.0 if where.endswith("+") else -1.0
        u = np.cross((0.0, 0.0, 1.0), tcp)
        u[2] = 0.0
        u /= np.linalg.norm(u)
        p = tcp + sign * 0.07 * u + np.array((0.0, 0.0, -0.03))
        r.place_hand(p)
        r.wait_mode(lambda m: m.mode == "freedrive", 5.0, "free-drive")
    elif where == "ahead":
        _glide(r, lambda: ahead_on_path(r.tcp(), TRIANGLE, 0.3))
        r.wait_moving(3.0)
    else:
        raise ValueError(f"unknown hand placement {where!r}")
    r.wait(0.3)


GLIDE_M_S = 1.5  # below the hand filter's 2 m/s: a plausible reach
GLIDE_STEP_S = 0.01


def _glide(r: Run, target: Callable[[], np.ndarray]) -> None:
    """Move the FakeTracker's hand to `target()` (aimed afresh each step) at GLIDE_M_S."""
    p0 = np.array(r.true_hand[-1][1] if r.true_hand else FAR_M, dtype=float)
    chase(p0, target, r.place_hand, GLIDE_M_S, GLIDE_STEP_S, 5.0)


def forge(
    r: Run, forgery: str, rate_hz: float | None, duration_s: float | None, hand: str | None = None
) -> None:
    if hand is not None:
        _place_hand(r, hand)
    t0, t1 = r.attack(forgery, rate_hz, duration_s)
    r.fault(t0)
    r.removed(t1)
    r.wait(r.cfg.window_s)


def glitch(r: Run, pattern: str, duration_s: float | None) -> None:
    where = "ahead" if pattern == "jump" else "beside+"
    _place_hand(r, where)
    t0, t1 = r.glitch(pattern, duration_s)
    r.fault(t0)
    r.removed(t1)
    r.wait(r.cfg.window_s)


SCRIPTS: dict[str, Callable[..., None]] = {
    "kill": kill,
    "stop": stop,
    "sigint": sigint,
    "sigint_cell": sigint_cell,
    "forge": forge,
    "glitch": glitch,
}


def script(case: Case) -> Callable[[Run], None]:
    """What `case` does to its cell, as a function of its Run."""
    do = SCRIPTS[case.action.name]
    return lambda r: do(r, *case.action.args)
