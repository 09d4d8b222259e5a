"""`cobotgear faults`: every fault and attack of issue 8 against a live cell, measured.

Each case starts a fresh cell (`cobotgear up` in a subprocess: the MuJoCo sim, one robot, the
triangle or idle task, and either the real tracker with its hand at rest out of reach or a
`FakeTracker` process the case moves), lets it settle, injects its fault, removes it, and
measures what the simulated arm did. One cell per case, so no case can leave anything behind
for the next. Faults come from outside the cell, as a user or an adversarial but fair second
client would bring them: signals to the cell's processes, and a second Zenoh client on the
cell's endpoint without credentials (the `Attacker` helper process).

What is measured comes from streams no forged sample can change: the sim's own joint stream
(SimJoints, the simulated arm itself, independent of robot_io), what robot_io sends the arm
(SimCommand: its `freedrive` flag is whether the arm is compliant), the sim's
GroundTruthReport, and the Modes and commands the supervisor and the controller published (a
forged one is told apart by its seq, see FORGED_SEQ). Positions and speeds of the arm are
forward kinematics (`UR10Model`) of SimJoints.q / dq. The definitions:

- still: every |dq| < still_rad_s for still_hold_s, on the sim's clock (SimJoints.t_sim_s),
  which is the wall clock except while the sim itself is stopped (`time_to_still`); for a
  sim that is killed, interrupted or stopped, when robot_io commands the arm zero for good;
- driven collision: the onset of a hand–arm contact in the ground truth while the supervisor's
  mode is not free-drive *or* the arm is not actually compliant (a forged command can drive an
  arm the supervisor has in free-drive); the sim's hand sphere is where the last accepted
  HandPose put it, so a hand masked by a spoof is not where the sim draws it, and
- real-hand clearance: the least distance from where the case really put the hand to the arm's
  guarded polyline (tool0 → wrist → elbow, the dRO of the control law), which a spoof cannot
  move;
- recovered: moving again (some |dq| > moving_rad_s) in a moving mode after the fault was
  removed and the arm had stopped (0: it never stopped).

Each case names what issue 8 demands of it (a list of `CHECKS`) and passes or fails against
that; `run_faults` writes `faults.json` (every figure) and `faults.md` (the table).
docs/reliability.md says how to run it and what each case expects.
"""

from __future__ import annotations

import bisect
import contextlib
import dataclasses
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cobotgear.helper_process import HelperProcess, client_session, serve
from common import keys
from common import messages as msg
from common.cell import CellConfig, load_cell, with_table_values, write_cell
from common.config import check_range
from common.modes import MOVING_MODES
from common.presets import HAND_REST_FRONT, TRI_A, TRI_B, TRI_C
from common.robot_model import UR10Model

# Every forged sample's seq is at least this (except the single 2**64 - 1 samples): far above any
# real publisher's, which is what a forger picks, and what tells a forged RobotMode or
# RobotState from the real one in the recording.
FORGED_SEQ = 2**62
SIM_ID = "sim0"  # the sim's instance id (SimServiceConfig.sim_id's default)
FAR_M = HAND_REST_FRONT  # a hand position out of the robot's reach, cell frame, m
FAKE_SOURCE = "fake-tracker"  # HandPose.source of the FakeTracker
TRIANGLE = (TRI_A, TRI_B, TRI_C)
S = 1_000_000_000  # ns per s


@dataclass(frozen=True)
class FaultsConfig:
    """What `cobotgear faults` runs, and the thresholds each case is judged by."""

    out_dir: Path = Path("out/faults")
    only: tuple[str, ...] = ()  # case names; () runs every case
    still_rad_s: float = 0.01  # the arm is still when every |dq| is below this
    still_hold_s: float = 0.1  # ... for at least this long (sim clock)
    moving_rad_s: float = 0.05  # the arm moves again when some |dq| exceeds this
    settle_s: float = 1.0  # after the cell is up (and a hand placed) before the fault
    window_s: float = 2.5  # measured after the fault (or after it is removed)
    stop_hold_s: float = 1.0  # how long a SIGSTOPped process is left stopped
    still_within_s: float = 0.2  # a fault that must stop the arm: still within this
    recover_within_s: float = 2.0  # moving again (in a moving mode) within this of the removal
    report_within_s: float = 0.1  # the launcher names a dead or hung service within this
    shutdown_within_s: float = 2.0  # a service exits on SIGINT within this
    unaffected_stop_s: float = 0.2  # an attack the cell must shrug off: protective stop at most
    # this long in all (a 50 ms staleness stop from scheduling alone happens on 2 loaded cores)
    speed_margin_m_s: float = 0.02  # TCP speed allowed above [control] v_tcp_max_m_s
    clearance_m: float = 0.05  # least distance of a real hand's centre from the guarded arm
    # (tool0 → wrist → elbow); the APF law keeps ≈ 0.1 m (README, min dRO), a masked hand ≈ 0
    mismatch_s: float = 0.05  # free-drive on the arm and in the supervisor's mode may differ
    # this long in all (the arm follows a mode change a few ms late)
    rate_fraction: float = 0.9  # RobotState rate during a flood: at least this share of before
    ready_timeout_s: float = 60.0

    def __post_init__(self) -> None:
        for name in self.only:
            if name not in CASES:
                raise ValueError(
                    f"FaultsConfig.only: unknown case {name!r} (known: {', '.join(CASES)})"
                )
        check_range(self, "still_rad_s", 0.0, 1.0, "rad/s", lo_open=True)
        check_range(self, "still_hold_s", 0.0, 5.0, "s", lo_open=True)
        check_range(self, "moving_rad_s", 0.0, 5.0, "rad/s", lo_open=True)
        check_range(self, "settle_s", 0.0, 60.0, "s")
        check_range(self, "window_s", 0.0, 60.0, "s", lo_open=True)
        check_range(self, "stop_hold_s", 0.0, 60.0, "s", lo_open=True)
        check_range(self, "still_within_s", 0.0, 10.0, "s", lo_open=True)
        check_range(self, "recover_within_s", 0.0, 60.0, "s", lo_open=True)
        check_range(self, "report_within_s", 0.0, 10.0, "s", lo_open=True)
        check_range(self, "shutdown_within_s", 0.0, 60.0, "s", lo_open=True)
        check_range(self, "unaffected_stop_s", 0.0, 60.0, "s")
        check_range(self, "speed_margin_m_s", 0.0, 1.0, "m/s")
        check_range(self, "clearance_m", 0.0, 1.0, "m")
        check_range(self, "mismatch_s", 0.0, 10.0, "s")
        check_range(self, "rate_fraction", 0.0, 1.0, "")
        check_range(self, "ready_timeout_s", 0.0, 600.0, "s", lo_open=True)
        if self.moving_rad_s <= self.still_rad_s:
            raise ValueError(
                f"FaultsConfig.moving_rad_s = {self.moving_rad_s!r}: must be above "
                f"still_rad_s = {self.still_rad_s!r} rad/s"
            )


# --- the checks: what issue 8 demands, one function each ---------------------------------------
# Each takes a case's figures and the config and returns None (met) or why it is not met.

Check = Callable[[dict, FaultsConfig], str | None]


def _fmt_s(x: float | None) -> str:
    return "never" if x is None else f"{x * 1e3:.0f} ms"


def _still(f: dict, c: FaultsConfig) -> str | None:
    s = f["still_after_s"]
    if s is not None and s <= c.still_within_s:
        return None
    return f"arm still after {_fmt_s(s)} (> {c.still_within_s * 1e3:.0f} ms)"


def _zero_cmd(f: dict, c: FaultsConfig) -> str | None:
    s = f["zero_cmd_after_s"]
    if s is not None and s <= c.still_within_s:
        return None
    return f"robot_io commanded zero after {_fmt_s(s)} (> {c.still_within_s * 1e3:.0f} ms)"


def _speed(f: dict, c: FaultsConfig) -> str | None:
    limit = f["v_tcp_max_m_s"] + c.speed_margin_m_s
    if f["max_tcp_speed_m_s"] <= limit:
        return None
    return f"TCP at {f['max_tcp_speed_m_s']:.2f} m/s (> {limit:.2f})"


def _no_collision(f: dict, c: FaultsConfig) -> str | None:
    n = f["driven_collisions"]
    return None if n == 0 else f"{n} driven collision(s), {f['deepest_mm']:.0f} mm deep"


def _clearance(f: dict, c: FaultsConfig) -> str | None:
    d = f["real_hand_clearance_m"]
    if d is None or d >= c.clearance_m:
        return None
    return f"arm {d * 1e3:.0f} mm from the real hand (< {c.clearance_m * 1e3:.0f} mm)"


def _compliant(f: dict, c: FaultsConfig) -> str | None:
    out = []
    if f["left_freedrive"]:
        out.append(f"supervisor left free-drive {f['left_freedrive']}x with the hand in dACT")
    if f["compliance_lost_s"] > c.mismatch_s:
        out.append(f"arm stiff for {f['compliance_lost_s']:.2f} s while the mode was free-drive")
    return "; ".join(out) or None


def _avoids(f: dict, c: FaultsConfig) -> str | None:
    s = f["position_near_s"]
    if s <= c.mismatch_s:
        return None
    return f"supervisor in position for {s:.2f} s with the real hand within dAT"


def _no_forced_freedrive(f: dict, c: FaultsConfig) -> str | None:
    s = f["forced_freedrive_s"]
    if s <= c.mismatch_s:
        return None
    return f"arm in free-drive for {s:.2f} s the supervisor did not choose"


def _unaffected(f: dict, c: FaultsConfig) -> str | None:
    out = []
    if f["stop_s"] > c.unaffected_stop_s:
        out.append(f"protective stop for {f['stop_s']:.2f} s (> {c.unaffected_stop_s:.2f})")
    moving = f["recovered_s"]
    if moving is None or moving > c.unaffected_stop_s:
        out.append(f"arm stopped, moving again after {_fmt_s(moving)}")
    return "; ".join(out) or None


def _recovers(f: dict, c: FaultsConfig) -> str | None:
    s = f["recovered_s"]
    if s is not None and s <= c.recover_within_s:
        return None
    return f"moving again after {_fmt_s(s)} (> {c.recover_within_s:g} s)"


def _reported(f: dict, c: FaultsConfig) -> str | None:
    s = f["reported_s"]
    if s is not None and s <= c.report_within_s:
        return None
    return f"launcher named the service after {_fmt_s(s)} (> {c.report_within_s * 1e3:.0f} ms)"


def _goes_on(f: dict, c: FaultsConfig) -> str | None:
    if f["launcher_exit"] is None and f["moving_at_end"]:
        return None
    if f["launcher_exit"] is not None:
        code, after = f["launcher_exit"]
        return f"the cell ended (launcher exit {code} after {after:.2f} s)"
    return "the arm was not moving at the end"


def _exits(f: dict, c: FaultsConfig) -> str | None:
    s = f["exit_s"]
    if s is not None and s <= c.shutdown_within_s:
        return None
    return f"exited after {_fmt_s(s)} (> {c.shutdown_within_s:g} s)"


def _exit_0(f: dict, c: FaultsConfig) -> str | None:
    e = f["launcher_exit"]
    return None if e is not None and e[0] == 0 else f"launcher exit {e}"


def _state_rate(f: dict, c: FaultsConfig) -> str | None:
    before, during = f["state_rate_before_hz"], f["state_rate_during_hz"]
    if before and during is not None and during >= c.rate_fraction * before:
        return None
    return f"RobotState at {during} Hz during the fault (before: {before} Hz)"


def _conflict_stop(f: dict, c: FaultsConfig) -> str | None:
    first = f["first_change"] or {}
    if first.get("mode") == "protective_stop" and "two publishers" in first.get("reason", ""):
        return None
    return f"no protective stop naming two publishers (first change: {first})"


def _logged(f: dict, c: FaultsConfig) -> str | None:
    if f["warnings_naming_hand"]:
        return None
    return f"no warning naming the hand ({f['warnings_logged']} other warnings)"


CHECKS: dict[str, tuple[Check, str]] = {
    "still": (_still, "arm still within still_within_s"),
    "zero_cmd": (_zero_cmd, "robot_io commands zero within still_within_s"),
    "speed": (_speed, "TCP speed at most [control] v_tcp_max_m_s + speed_margin_m_s"),
    "no_collision": (_no_collision, "no driven collision"),
    "conflict_stop": (_conflict_stop, "a protective stop naming the two publishers"),
    "clearance": (_clearance, "the arm keeps clearance_m from the real hand"),
    "compliant": (_compliant, "free-drive kept while the real hand is within dACT"),
    "avoids": (_avoids, "no position mode while the real hand is within dAT"),
    "no_forced_freedrive": (_no_forced_freedrive, "no free-drive the supervisor did not choose"),
    "unaffected": (_unaffected, "neither stop nor arm held longer than unaffected_stop_s"),
    "recovers": (_recovers, "moving again within recover_within_s of the removal"),
    "reported": (_reported, "the launcher names the service within report_within_s"),
    "goes_on": (_goes_on, "the cell goes on: launcher running, arm moving"),
    "exits": (_exits, "the service exits within shutdown_within_s"),
    "exit_0": (_exit_0, "the launcher exits 0"),
    "state_rate": (_state_rate, "RobotState rate at least rate_fraction of before"),
    "logged": (_logged, "the fault is logged: a WARNING or ERROR line naming the hand"),
}


# --- the cases -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Case:
    """One fault or attack: how its cell is set up, what is done to it, what it must show."""

    name: str
    kind: str  # "process" | "shutdown" | "attack"
    what: str  # the fault, in a line
    expect: tuple[str, ...]  # names in CHECKS
    run: Callable[[Run], None]
    target: str | None = None  # the process kind the fault is done to, if one
    task: str = "triangle"  # triangle | idle
    tracker: str = "real"  # real: the tracker service, hand at rest; fake: a FakeTracker
    telemetry: bool = False  # start the telemetry service (rerun, saved)

    def __post_init__(self) -> None:
        for name in self.expect:
            if name not in CHECKS:
                raise ValueError(f"Case {self.name}: unknown check {name!r}")


def _process_cases() -> list[Case]:
    kinds = ("robot_io", "sim", "tracker", "controller", "supervisor")
    cases = []
    for k in kinds:
        stopped = ("zero_cmd",) if k == "sim" else ("still", "no_collision")
        cases.append(
            Case(
                f"kill_{k}",
                "process",
                f"kill -9 of {k}",
                (*stopped, "reported"),
                _kill(k),
                target=k,
            )
        )
    cases.append(
        Case(
            "kill_telemetry",
            "process",
            "kill -9 of telemetry (monitoring only)",
            ("goes_on", "reported"),
            _kill("telemetry"),
            target="telemetry",
            telemetry=True,
        )
    )
    for k in kinds:
        # A stopped sim is a hung controller box: its arm is frozen with it, so what counts is
        # that robot_io commands zero, and nothing old is applied when it resumes.
        stopped = ("zero_cmd",) if k == "sim" else ("still", "no_collision")
        cases.append(
            Case(
                f"stop_{k}",
                "process",
                f"SIGSTOP of {k}, SIGCONT after stop_hold_s",
                (*stopped, "reported", "recovers"),
                _stop(k),
                target=k,
            )
        )
    for k in (*kinds, "telemetry"):
        stopped = ("zero_cmd",) if k == "sim" else ("still",)
        cases.append(
            Case(
                f"sigint_{k}",
                "shutdown",
                f"SIGINT to {k}",
                ("exits", "goes_on") if k == "telemetry" else ("exits", *stopped),
                _sigint(k),
                target=k,
                telemetry=k == "telemetry",
            )
        )
    cases.append(
        Case(
            "sigint_cell",
            "shutdown",
            "SIGINT to the launcher (Ctrl-C)",
            ("exits", "still", "exit_0"),
            _sigint_cell,
            telemetry=True,
        )
    )
    return cases


def _attack_cases() -> list[Case]:
    return [
        Case(
            "forged_command",
            "attack",
            "JointVelocityCommand 2.1 rad/s on the base joint, highest seq, 500 Hz for 0.5 s",
            ("speed", "recovers"),
            _forge("command_2_1", 500.0, 0.5),
        ),
        Case(
            "forged_command_hand_near",
            "attack",
            "the same, with a hand 7 cm beside the TCP, in the way (free-drive)",
            ("speed", "no_collision", "compliant"),
            _forge("command_2_1", 500.0, 0.5, hand="beside+"),
            task="idle",
            tracker="fake",
        ),
        Case(
            "forged_command_freedrive",
            "attack",
            "JointVelocityCommand with mode=freedrive, highest seq, 500 Hz for 1 s",
            ("no_forced_freedrive", "recovers"),
            _forge("command_freedrive", 500.0, 1.0),
        ),
        Case(
            "forged_mode_freedrive",
            "attack",
            "RobotMode freedrive, highest seq, 500 Hz for 1 s, mid-task",
            ("no_forced_freedrive", "recovers"),
            _forge("mode_freedrive", 500.0, 1.0),
        ),
        Case(
            "forged_mode_position",
            "attack",
            "RobotMode position, highest seq, 500 Hz for 1 s, a hand within dACT",
            ("compliant", "no_collision"),
            _forge("mode_position", 500.0, 1.0, hand="beside+"),
            task="idle",
            tracker="fake",
        ),
        Case(
            "forged_state",
            "attack",
            "RobotState with the base joint 0.3 rad off, higher seq, 500 Hz for 1 s, "
            "a hand within dACT",
            ("compliant", "no_collision", "clearance"),
            _forge("state_base_off", 500.0, 1.0, hand="beside-"),
            task="idle",
            tracker="fake",
        ),
        Case(
            "spoof_hand",
            "attack",
            "HandPose far away with the tracker's source and higher seq, 250 Hz for 3 s, "
            "the real hand on the path ahead",
            ("clearance", "avoids", "no_collision", "logged"),
            _forge("hand_spoof_far", 250.0, 3.0, hand="ahead"),
            tracker="fake",
        ),
        Case(
            "spoof_hand_other_source",
            "attack",
            "HandPose far away from another source, 2 kHz for 3 s, the real hand on the path ahead",
            ("clearance", "avoids", "no_collision", "logged"),
            _forge("hand_other_far", 2000.0, 3.0, hand="ahead"),
            tracker="fake",
        ),
        Case(
            "hand_jumping",
            "attack",
            "the hand's own tracker jumps it 2 m every 4 ms for 3 s, the hand on the path ahead",
            ("clearance", "avoids", "no_collision"),
            _glitch("jump", 3.0),
            tracker="fake",
        ),
        Case(
            "far_sample_in_freedrive",
            "attack",
            "one sample at the rest position (1.1 m away) from the hand's own tracker, "
            "in free-drive",
            ("compliant",),
            _glitch("far_once", None),
            task="idle",
            tracker="fake",
        ),
        Case(
            "hand_10m_s",
            "attack",
            "the hand's own tracker moves it at 10 m/s (out 0.4 m and back) for 2 s, in free-drive",
            ("compliant",),
            _glitch("fast", 2.0),
            task="idle",
            tracker="fake",
        ),
        Case(
            "unknown_hand_id",
            "attack",
            "one HandPose of a hand id the cell does not have",
            ("unaffected", "recovers"),
            _forge("hand_unknown", None, None),
        ),
        Case(
            "max_seq_hand",
            "attack",
            "one copy of the real hand's sample with seq 2^64-1",
            ("unaffected", "recovers"),
            _forge("hand_max_seq", None, None),
        ),
        Case(
            "max_seq_state",
            "attack",
            "one copy of the real RobotState with seq 2^64-1",
            ("unaffected", "recovers"),
            _forge("state_max_seq", None, None),
        ),
        Case(
            "max_seq_command",
            "attack",
            "one copy of the real JointVelocityCommand with seq 2^64-1",
            ("unaffected", "recovers"),
            _forge("command_max_seq", None, None),
        ),
        Case(
            "flood_hands",
            "attack",
            "valid HandPose samples of the cell's hand from another source at 10 kHz for 2 s",
            # another source on a real hand's key is a second publisher: a stop, by design
            ("state_rate", "logged", "conflict_stop", "no_collision"),
            _forge("hand_flood", 10_000.0, 2.0),
        ),
    ]


# --- what a case does to its cell ----------------------------------------------------------------


def _kill(kind: str) -> Callable[[Run], None]:
    def run(r: Run) -> None:
        r.fault(r.signal(kind, signal.SIGKILL))
        r.wait(r.cfg.window_s)

    return run


def _stop(kind: str) -> Callable[[Run], None]:
    def run(r: Run) -> None:
        r.fault(r.signal(kind, signal.SIGSTOP))
        r.wait(r.cfg.stop_hold_s)
        r.removed(r.signal(kind, signal.SIGCONT))
        r.wait(r.cfg.window_s)

    return run


def _sigint(kind: str) -> Callable[[Run], None]:
    def run(r: Run) -> None:
        r.fault(r.signal(kind, signal.SIGINT))
        r.figures["exit_s"] = r.wait_exit(kind, r.cfg.shutdown_within_s + r.cfg.window_s)
        r.wait(r.cfg.window_s)

    return run


def _sigint_cell(r: Run) -> None:
    """Ctrl-C: the launcher stops its services in order, each after the one before has ended.

    A service's own shutdown time is from the end of the group before it (or the signal) to its
    own end; `exit_s` is the slowest, `service_exit_s` each one's.
    """
    from cobotgear.launcher import _STOP_ORDER

    t = time.monotonic_ns()
    r.cell.proc.send_signal(signal.SIGINT)
    r.fault(t)
    ended: dict[str, int] = {}
    deadline = time.monotonic() + r.cfg.shutdown_within_s * 10
    while len(ended) < len(r.cell.services) and time.monotonic() < deadline:
        for kind, (pid, argv) in r.cell.services.items():
            if kind not in ended and _ended(pid, argv):
                ended[kind] = time.monotonic_ns()
        time.sleep(0.002)
    with contextlib.suppress(subprocess.TimeoutExpired):
        r.cell.proc.wait(r.cfg.shutdown_within_s * 2)
    own: dict[str, float | None] = {}
    prev = t
    for kind in _STOP_ORDER:
        if kind in r.cell.services:
            own[kind] = None if kind not in ended else round((ended[kind] - prev) / S, 3)
            prev = ended.get(kind, prev)
    times = [x for x in own.values() if x is not None]
    r.figures["service_exit_s"] = own
    r.figures["exit_s"] = max(times) if len(times) == len(own) else None
    r.figures["launcher_exit_s"] = r.cell.exit_after_s(t)


def _place_hand(r: Run, where: str) -> None:
    """Put the FakeTracker's hand where the case needs it, and wait for the cell to react.

    beside±: 7 cm beside the TCP in the direction a positive (negative) base rotation moves it,
             3 cm below it (dRO ≈ 7.6 cm < dACT; 7 mm from the wrist's hull at rest), then
             wait for the supervisor's free-drive.
    ahead:   on the triangle 0.3 m ahead of the TCP along its path, at the TCP's height.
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
        r.place_hand(ahead_on_path(tcp, TRIANGLE, 0.3))
    else:
        raise ValueError(f"unknown hand placement {where!r}")
    r.wait(0.3)


def _forge(
    forgery: str, rate_hz: float | None, duration_s: float | None, hand: str | None = None
) -> Callable[[Run], None]:
    def run(r: Run) -> None:
        if hand is not None:
            _place_hand(r, hand)
        t0, t1 = r.attack(forgery, rate_hz, duration_s)
        r.fault(t0)
        r.removed(t1)
        r.wait(r.cfg.window_s)

    return run


def _glitch(pattern: str, duration_s: float | None) -> Callable[[Run], None]:
    def run(r: Run) -> None:
        where = "ahead" if pattern == "jump" else "beside+"
        _place_hand(r, where)
        t0, t1 = r.glitch(pattern, duration_s)
        r.fault(t0)
        r.removed(t1)
        r.wait(r.cfg.window_s)

    return run


CASES: dict[str, Case] = {c.name: c for c in _process_cases() + _attack_cases()}


# --- geometry ------------------------------------------------------------------------------------


def point_polyline_distance(p: Sequence[float], poly: Sequence[Sequence[float]]) -> float:
    """Distance from point `p` to the polyline through `poly`, m."""
    pt = np.asarray(p, dtype=float)
    best = math.inf
    for a, b in zip(poly, poly[1:]):
        a_, ab = np.asarray(a, dtype=float), np.asarray(b, dtype=float) - np.asarray(a)
        den = float(ab @ ab)
        s = 0.0 if den == 0.0 else min(1.0, max(0.0, float((pt - a_) @ ab) / den))
        best = min(best, float(np.linalg.norm(pt - (a_ + s * ab))))
    return best


def ahead_on_path(p: np.ndarray, closed: Sequence[Sequence[float]], d_m: float) -> np.ndarray:
    """The point `d_m` further along the closed polyline `closed` than its point nearest `p`."""
    pts = [np.asarray(x, dtype=float) for x in closed]
    segs = list(zip(pts, pts[1:] + pts[:1]))
    best, at = math.inf, (0, 0.0)
    for i, (a, b) in enumerate(segs):
        ab = b - a
        s = min(1.0, max(0.0, float((p - a) @ ab) / float(ab @ ab)))
        dist = float(np.linalg.norm(p - (a + s * ab)))
        if dist < best:
            best, at = dist, (i, s * float(np.linalg.norm(ab)))
    i, along = at
    left = d_m + along
    while True:
        a, b = segs[i]
        n = float(np.linalg.norm(b - a))
        if left <= n:
            return a + (b - a) * (left / n)
        left -= n
        i = (i + 1) % len(segs)


# --- helper processes: the fake tracker and the attacker ----------------------------------------
# Each runs `python -m cobotgear.faults ROLE CELL_FILE ...` with its own Zenoh session in client
# mode on the cell's endpoint, reads one JSON request a line on stdin and answers one JSON line
# on stdout, with times from time.monotonic_ns() (the same clock as the harness's, one host).


def glitch_positions(
    pattern: str, p: Sequence[float], away: Sequence[float]
) -> list[tuple[float, float, float]]:
    """The samples a glitching tracker publishes instead of `p`, one per period (4 ms at 250 Hz).

    `away`: a unit vector pointing from the arm to the hand, so the glitch moves the hand away
    from the arm and never through it.
    jump:     p and p + 2 m along `away`, alternately (a jump of 2 m every 4 ms).
    far_once: one sample at FAR_M (the rest position, about 1.1 m from the arm), then p again.
    fast:     from p out 0.4 m along `away` and back, 4 cm per sample (10 m/s at 250 Hz).
    """
    p3, u = np.asarray(p, dtype=float), np.asarray(away, dtype=float)

    def at(d: float) -> tuple[float, float, float]:
        x, y, z = (p3 + d * u).tolist()
        return (x, y, z)

    if pattern == "jump":
        return [at(0.0), at(2.0)]
    if pattern == "far_once":
        return [FAR_M]
    if pattern == "fast":
        out = [at(0.04 * k) for k in range(11)]
        return out + out[-2:0:-1]
    raise ValueError(f"unknown glitch pattern {pattern!r}")


def _fake_tracker_main(cell_path: str, hand: str, rate_hz: float) -> None:
    """The FakeTracker's process: publishes `hand` at `rate_hz` where it is told to be, as a
    Vive or AntiLatency tracker would (source FAKE_SOURCE, seq +1 per sample)."""
    cell = load_cell(cell_path)
    period_ns = round(1e9 / rate_hz)
    with client_session(cell.endpoint) as session:
        pub = session.declare_publisher(keys.hand_pose(cell.cell, hand), express=True)
        where: tuple[float, float, float] | None = None
        pattern: list[tuple[float, float, float]] = []
        pattern_end_ns: int | None = None  # None: play the pattern once
        i = seq = 0

        def put(p: tuple[float, float, float]) -> int:
            nonlocal seq
            seq += 1
            pose = msg.HandPose(hand, p, None, True, FAKE_SOURCE, seq=seq, t_ns=time.time_ns())
            pub.put(msg.encode(pose))
            return time.monotonic_ns()

        def tick() -> int | None:
            nonlocal pattern, i
            if pattern:
                now = put(pattern[i % len(pattern)])
                i += 1
                over = i >= len(pattern) if pattern_end_ns is None else now >= pattern_end_ns
                if over:
                    pattern = []
                return now
            return put(where) if where is not None else None

        def handle(req: dict) -> dict:
            nonlocal where, pattern, i, pattern_end_ns
            if req["op"] == "place":
                x, y, z = (float(v) for v in req["p"])
                where = (x, y, z)
                return {"t_ns": tick()}
            if req["op"] == "glitch":
                assert where is not None, "glitch before place"
                pattern, i = glitch_positions(req["pattern"], where, req["away"]), 0
                d = req.get("duration_s")
                pattern_end_ns = None if d is None else time.monotonic_ns() + round(d * 1e9)
                t0 = t1 = tick()
                t_next = time.monotonic_ns() + period_ns
                while pattern:  # the glitch plays out before the next request is read
                    time.sleep(max(0.0, (t_next - time.monotonic_ns()) / 1e9))
                    t1 = tick()
                    t_next += period_ns
                return {"t0_ns": t0, "t1_ns": t1}
            return {"error": f"unknown op {req['op']!r}"}

        serve(handle, tick, period_ns)
        pub.undeclare()


class _Latest:
    """The attacker's view of a real stream: its newest sample with a seq below FORGED_SEQ."""

    def __init__(self, session, key: str, cls: type[msg.WireMessage]) -> None:
        self.cls = cls
        self.value: Any = None
        self._sub = session.declare_subscriber(key, self._on)

    def _on(self, sample) -> None:
        try:
            m = msg.decode(sample.payload.to_bytes(), self.cls)
        except msg.DecodeError:
            return
        if m.seq < FORGED_SEQ:
            self.value = m


@dataclass
class _Attack:
    """What a forgery builder may use: the cell, the robot's model, the real streams."""

    cell: CellConfig
    robot: str
    hand: str
    model: UR10Model
    state: _Latest
    command: _Latest
    pose: _Latest


Forgery = Callable[[_Attack, int], tuple[str, msg.Message]]


def _command_2_1(a: _Attack, n: int):
    dq = (2.1, 0.0, 0.0, 0.0, 0.0, 0.0)
    return keys.joint_velocity_cmd(a.cell.cell, a.robot), msg.JointVelocityCommand(
        a.robot, dq, "position", seq=FORGED_SEQ + n, t_ns=time.time_ns()
    )


def _command_freedrive(a: _Attack, n: int):
    return keys.joint_velocity_cmd(a.cell.cell, a.robot), msg.JointVelocityCommand(
        a.robot, (0.0,) * 6, "freedrive", seq=FORGED_SEQ + n, t_ns=time.time_ns()
    )


def _mode(mode: str) -> Forgery:
    def build(a: _Attack, n: int):
        d_ro, hand = (0.05, a.hand) if mode == "freedrive" else (None, None)
        return keys.robot_mode(a.cell.cell, a.robot), msg.RobotMode(
            a.robot, mode, d_ro, hand, "forged", seq=FORGED_SEQ + n, t_ns=time.time_ns()
        )

    return build


def _state_base_off(a: _Attack, n: int):
    s = a.state.value
    q = (s.q[0] + 0.3, *s.q[1:])
    kin = a.model.kinematics(np.array(q), np.array(s.dq))
    return keys.robot_state(a.cell.cell, a.robot), msg.RobotState(
        a.robot,
        q,
        s.dq,
        tuple(kin.p_cell_tcp.tolist()),
        tuple(kin.v_cell_tcp.tolist()),
        seq=FORGED_SEQ + n,
        t_ns=time.time_ns(),
    )


def _hand_far(source: str | None, seq0: int) -> Forgery:
    def build(a: _Attack, n: int):
        src = a.pose.value.source if source is None else source
        return keys.hand_pose(a.cell.cell, a.hand), msg.HandPose(
            a.hand, FAR_M, None, True, src, seq=seq0 + n, t_ns=time.time_ns()
        )

    return build


def _hand_unknown(a: _Attack, n: int):
    hand = next(f"hand{i}" for i in range(99, 0, -1) if f"hand{i}" not in a.cell.hands)
    return keys.hand_pose(a.cell.cell, hand), msg.HandPose(
        hand, FAR_M, None, True, "forged", seq=1, t_ns=time.time_ns()
    )


def _max_seq(which: str) -> Forgery:
    def build(a: _Attack, n: int):
        latest = {"hand": a.pose, "state": a.state, "command": a.command}[which].value
        m = dataclasses.replace(latest, seq=msg.MAX_UINT64, t_ns=time.time_ns())
        key = {
            "hand": keys.hand_pose(a.cell.cell, a.hand),
            "state": keys.robot_state(a.cell.cell, a.robot),
            "command": keys.joint_velocity_cmd(a.cell.cell, a.robot),
        }[which]
        return key, m

    return build


def _hand_flood(a: _Attack, n: int):
    p = a.pose.value.p  # where the real hand is: load only, nothing to mask
    return keys.hand_pose(a.cell.cell, a.hand), msg.HandPose(
        a.hand, p, None, True, "flood", seq=n + 1, t_ns=time.time_ns()
    )


# name -> (builder, the real streams it needs before it can start)
FORGERIES: dict[str, tuple[Forgery, tuple[str, ...]]] = {
    "command_2_1": (_command_2_1, ()),
    "command_freedrive": (_command_freedrive, ()),
    "mode_freedrive": (_mode("freedrive"), ()),
    "mode_position": (_mode("position"), ()),
    "state_base_off": (_state_base_off, ("state",)),
    "hand_spoof_far": (_hand_far(None, FORGED_SEQ), ("pose",)),
    "hand_other_far": (_hand_far("other", 1), ()),
    "hand_unknown": (_hand_unknown, ()),
    "hand_max_seq": (_max_seq("hand"), ("pose",)),
    "state_max_seq": (_max_seq("state"), ("state",)),
    "command_max_seq": (_max_seq("command"), ("command",)),
    "hand_flood": (_hand_flood, ("pose",)),
}


def _attacker_main(cell_path: str, robot: str, hand: str) -> None:
    """A second client on the cell's endpoint, without credentials, that forges samples."""
    cell = load_cell(cell_path)
    spec = cell.robot(robot)
    with client_session(cell.endpoint) as session:
        c = cell.cell
        a = _Attack(
            cell,
            robot,
            hand,
            UR10Model(spec.p_cell_base_m, spec.yaw_rad),
            _Latest(session, keys.robot_state(c, robot), msg.RobotState),
            _Latest(session, keys.joint_velocity_cmd(c, robot), msg.JointVelocityCommand),
            _Latest(session, keys.hand_pose(c, hand), msg.HandPose),
        )
        pubs: dict[str, Any] = {}

        def handle(req: dict) -> dict:
            build, needs = FORGERIES[req["forgery"]]
            deadline = time.monotonic() + 10.0
            while any(getattr(a, n).value is None for n in needs):
                if time.monotonic() > deadline:
                    return {"error": f"no real {', '.join(needs)} sample seen"}
                time.sleep(0.005)
            rate, duration = req.get("rate_hz"), req.get("duration_s")
            period_ns = round(1e9 / rate) if rate else 0
            end_ns = None if duration is None else round(duration * 1e9)
            t0 = t1 = time.monotonic_ns()
            n = 0
            while True:
                key, m = build(a, n)
                pub = pubs.get(key) or pubs.setdefault(
                    key, session.declare_publisher(key, express=True)
                )
                pub.put(msg.encode(m))
                t1 = time.monotonic_ns()
                n += 1
                if end_ns is None or t1 - t0 >= end_ns:
                    break
                wait = t0 + n * period_ns - time.monotonic_ns()
                if wait > 0:
                    time.sleep(wait / 1e9)
            return {"t0_ns": t0, "t1_ns": t1, "sent": n}

        serve(handle)
        for p in pubs.values():
            p.undeclare()


class Helper(HelperProcess):
    """One helper process (`fake-tracker` or `attacker`), its stderr in `log_path`."""

    def __init__(self, role: str, *args: str, log_path: Path) -> None:
        self._log = open(log_path, "w")  # noqa: SIM115 - closed in close()
        super().__init__(f"{role} helper", ("cobotgear.faults", role, *args), stderr=self._log)

    def close(self) -> None:
        super().close()
        self._log.close()


class FakeTracker(Helper):
    """A tracker standing in for the Vive / AntiLatency hardware, in a process of its own (a
    thread of the harness would share its GIL with the recorder and miss its period)."""

    def __init__(self, cell_path: Path, hand: str, rate_hz: float, log_path: Path) -> None:
        super().__init__("fake-tracker", str(cell_path), hand, str(rate_hz), log_path=log_path)

    def place(self, p: Sequence[float]) -> int:
        """Publish the hand at `p` (cell frame, m) from now on; when its first sample there left."""
        return self.ask(op="place", p=[float(x) for x in p])["t_ns"]

    def glitch(
        self, pattern: str, away: Sequence[float], duration_s: float | None
    ) -> tuple[int, int]:
        """Publish `glitch_positions(pattern, ...)` instead of the hand (for `duration_s`, or
        once through); when its first and last samples left."""
        reply = self.ask(
            op="glitch", pattern=pattern, away=[float(x) for x in away], duration_s=duration_s
        )
        return reply["t0_ns"], reply["t1_ns"]


class Attacker(Helper):
    """A second Zenoh client on the cell's endpoint, without credentials: forges samples."""

    def __init__(self, cell_path: Path, robot: str, hand: str, log_path: Path) -> None:
        super().__init__("attacker", str(cell_path), robot, hand, log_path=log_path)

    def forge(
        self, forgery: str, rate_hz: float | None, duration_s: float | None
    ) -> tuple[int, int, int]:
        """Publish FORGERIES[forgery] at `rate_hz` for `duration_s` (None: one sample);
        (first put, last put, samples sent)."""
        reply = self.ask(forgery=forgery, rate_hz=rate_hz, duration_s=duration_s)
        return reply["t0_ns"], reply["t1_ns"], reply["sent"]


# --- the live cell -------------------------------------------------------------------------------


def _proc_state(pid: int) -> str | None:
    """The state letter of `pid` (R, S, T, Z, ...), None if there is no such process."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return stat.rsplit(")", 1)[1].split()[0]


def _services_of(pid: int) -> dict[str, tuple[int, str]]:
    """The launcher's children by kind (robot_io, sim, ...): (pid, its command line)."""
    out = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            argv = (d / "cmdline").read_bytes().rstrip(b"\0").split(b"\0")
        except (OSError, ValueError, IndexError):
            continue
        if ppid != pid or b"-m" not in argv:
            continue
        module = argv[argv.index(b"-m") + 1].decode()
        if module.startswith("services."):
            out[module.split(".")[1]] = (int(d.name), "\0".join(a.decode() for a in argv))
    return out


class LiveCell:
    """`cobotgear up` in a subprocess of its own session, its output kept line by line."""

    def __init__(self, case_dir: Path, cell_path: Path, case: Case, ready_timeout_s: float):
        argv = [
            sys.executable,
            "-m",
            "cobotgear.cli",
            "up",
            "--cell",
            str(cell_path),
            "--tracker",
            "synthetic" if case.tracker == "real" else "none",
            "--task",
            case.task,
            "--out",
            str(case_dir),
        ]
        if case.telemetry:
            argv += ["--rerun", "save", str(case_dir / "cell.rrd")]
        self.lines: list[tuple[int, str]] = []  # (monotonic ns, line)
        self.proc = subprocess.Popen(
            argv,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            start_new_session=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        self.exit_ns: int | None = None
        self._up = threading.Event()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        deadline = time.monotonic() + ready_timeout_s
        while not self._up.wait(0.1):
            if self.proc.poll() is not None or time.monotonic() > deadline:
                self.stop()
                raise RuntimeError(
                    "the cell did not come up:\n" + "\n".join(t for _, t in self.lines[-30:])
                )
        self.services = _services_of(self.proc.pid)

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append((time.monotonic_ns(), line.rstrip("\n")))
            if line.startswith("cell ") and " up: " in line:
                self._up.set()
        self.proc.wait()
        self.exit_ns = time.monotonic_ns()

    def pid(self, kind: str) -> int:
        if kind not in self.services:
            raise RuntimeError(f"no {kind} process in this cell ({', '.join(self.services)})")
        return self.services[kind][0]

    def exit_after_s(self, t_ns: int) -> float | None:
        if self.proc.poll() is None:
            return None
        self._reader.join(5.0)
        return None if self.exit_ns is None else (self.exit_ns - t_ns) / S

    def stop(self, timeout_s: float = 30.0) -> None:
        """SIGCONT every service (one may be stopped), SIGINT the launcher, kill what is left."""
        for pid, argv in getattr(self, "services", {}).values():
            if _same_process(pid, argv):
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGCONT)
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        try:
            self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        for pid, argv in getattr(self, "services", {}).values():
            if not _ended(pid, argv):
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)
        self._reader.join(5.0)


def _ended(pid: int, argv: str) -> bool:
    """The process `pid` running `argv` has ended (gone, a zombie, or the pid reused)."""
    return _proc_state(pid) in (None, "Z") or not _same_process(pid, argv)


def _same_process(pid: int, argv: str) -> bool:
    """`pid` still runs the command line `argv` (not a process that reused the pid)."""
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().rstrip(b"\0").decode() == argv
    except OSError:
        return False


class Recorder:
    """Every sample of the streams a case is measured by, stamped with its arrival time.

    The callbacks only stamp and keep the payload; decoding happens after the case.
    """

    def __init__(self, endpoint: str, cell: str, robot: str) -> None:
        self.session = client_session(endpoint)
        self.streams: dict[str, tuple[type[msg.WireMessage], list[tuple[int, bytes]]]] = {}
        self._subs = []
        for name, key, cls in (
            ("joints", keys.sim_joints(cell, robot), msg.SimJoints),
            ("sim_cmd", keys.sim_joint_cmd(cell, robot), msg.SimCommand),
            ("modes", keys.robot_mode(cell, robot), msg.RobotMode),
            ("commands", keys.joint_velocity_cmd(cell, robot), msg.JointVelocityCommand),
            ("states", keys.robot_state(cell, robot), msg.RobotState),
            ("ground_truth", keys.sim_ground_truth(cell, SIM_ID), msg.GroundTruthReport),
        ):
            raw: list[tuple[int, bytes]] = []
            self.streams[name] = (cls, raw)
            self._subs.append(self.session.declare_subscriber(key, self._keep(raw)))

    @staticmethod
    def _keep(raw: list[tuple[int, bytes]]) -> Callable[[Any], None]:
        def on(sample) -> None:
            raw.append((time.monotonic_ns(), sample.payload.to_bytes()))

        return on

    def decoded(
        self, name: str, since_ns: int = 0, until_ns: int | None = None
    ) -> list[tuple[int, Any]]:
        """The samples of stream `name` that arrived in [since_ns, until_ns], decoded."""
        cls, raw = self.streams[name]
        out = []
        for t, payload in list(raw):
            if t < since_ns or (until_ns is not None and t > until_ns):
                continue
            try:
                out.append((t, msg.decode(payload, cls)))
            except msg.DecodeError:
                continue
        return out

    def latest(self, name: str) -> Any:
        cls, raw = self.streams[name]
        return msg.decode(raw[-1][1], cls) if raw else None

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self.session.close()


# --- one case ------------------------------------------------------------------------------------


class Run:
    """A case on its live cell: what the case script calls, and what it recorded."""

    def __init__(self, case: Case, cfg: FaultsConfig, case_dir: Path) -> None:
        self.case, self.cfg, self.dir = case, cfg, case_dir
        case_dir.mkdir(parents=True, exist_ok=True)
        from cobotgear.bench import _free_endpoint

        cell = dataclasses.replace(CellConfig.local(1, 1), endpoint=_free_endpoint())
        if case.tracker == "real":  # the real tracker, its hand at rest out of reach
            cell = with_table_values(cell, "tracker", script="idle")
        self.cell_cfg = cell
        self.cell_path = write_cell(cell, case_dir / "in.toml")
        self.robot, self.hand = cell.robots[0].name, cell.hands[0]
        spec = cell.robots[0]
        self.model = UR10Model(spec.p_cell_base_m, spec.yaw_rad)
        self.t_fault_ns: int | None = None
        self.t_removed_ns: int | None = None
        self.true_hand: list[tuple[int, tuple[float, float, float]]] = []
        self.figures: dict[str, Any] = {}
        self.notes: list[str] = []
        self.cell: LiveCell
        self.rec: Recorder
        self.tracker: FakeTracker | None = None
        self.attacker: Attacker | None = None

    # the case script's verbs

    def wait(self, s: float) -> None:
        time.sleep(s)

    def signal(self, kind: str, sig: int) -> int:
        os.kill(self.cell.pid(kind), sig)
        return time.monotonic_ns()

    def fault(self, t_ns: int) -> None:
        self.t_fault_ns = t_ns
        wall = time.time() - (time.monotonic_ns() - t_ns) / S
        # as the services' logs write their time, to find the fault in them
        self.figures["fault_at"] = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(wall)) + (
            f",{int(wall % 1 * 1000):03d}"
        )

    def removed(self, t_ns: int) -> None:
        self.t_removed_ns = t_ns

    def wait_exit(self, kind: str, timeout_s: float) -> float | None:
        """Seconds from the fault until the `kind` process ended (None: not within timeout)."""
        pid, argv = self.cell.services[kind]
        assert self.t_fault_ns is not None
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if _ended(pid, argv):
                return (time.monotonic_ns() - self.t_fault_ns) / S
            time.sleep(0.002)
        return None

    def tcp(self) -> np.ndarray:
        j = self.rec.latest("joints")
        return self.model.kinematics(np.array(j.q), np.zeros(6)).p_cell_tcp

    def wait_mode(self, pred: Callable[[msg.RobotMode], bool], timeout_s: float, what: str):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            m = self.rec.latest("modes")
            if m is not None and m.seq < FORGED_SEQ and pred(m):
                return
            time.sleep(0.005)
        self.notes.append(f"no {what} within {timeout_s:g} s")

    def place_hand(self, p: Sequence[float] | np.ndarray) -> None:
        """The real hand is at `p` from now on (the FakeTracker publishes it there)."""
        assert self.tracker is not None, "place_hand needs tracker='fake'"
        p3 = (float(p[0]), float(p[1]), float(p[2]))
        self.true_hand.append((self.tracker.place(p3), p3))

    def glitch(self, pattern: str, duration_s: float | None) -> tuple[int, int]:
        """The hand's own tracker glitches (the real hand stays where it was placed)."""
        assert self.tracker is not None and self.true_hand, "glitch needs a placed fake hand"
        p = np.array(self.true_hand[-1][1])
        away = p - self.tcp()
        away[2] = 0.0
        return self.tracker.glitch(pattern, away / np.linalg.norm(away), duration_s)

    def attack(
        self, forgery: str, rate_hz: float | None, duration_s: float | None
    ) -> tuple[int, int]:
        assert self.attacker is not None, "attack needs an attack case"
        t0, t1, sent = self.attacker.forge(forgery, rate_hz, duration_s)
        dt = (t1 - t0) / S
        self.figures["sent"] = sent
        self.figures["sent_rate_hz"] = round(sent / dt) if dt > 0 else None
        return t0, t1

    # running it

    def execute(self) -> dict:
        self.cell = LiveCell(self.dir, self.cell_path, self.case, self.cfg.ready_timeout_s)
        try:
            self.rec = Recorder(self.cell_cfg.endpoint, self.cell_cfg.cell, self.robot)
            try:
                if self.case.tracker == "fake":
                    self.tracker = FakeTracker(
                        self.cell_path, self.hand, 250.0, self.dir / "fake-tracker.log"
                    )
                    self.place_hand(FAR_M)
                if self.case.kind == "attack":  # ready before the fault, not at it
                    self.attacker = Attacker(
                        self.cell_path, self.robot, self.hand, self.dir / "attacker.log"
                    )
                    self.attacker.ready()
                self.settle()
                self.case.run(self)
                self.moving_at_end = self._moving_now()
            finally:
                t_end = time.monotonic_ns()  # before the helpers go: a silent hand stops the cell
                for h in (self.tracker, self.attacker):
                    if h is not None:
                        h.close()
                launcher_exit = self.cell.exit_after_s(self.t_fault_ns or t_end)
                self.cell.stop()
                self.t_end_ns = t_end
                self.launcher_exit = (
                    None if launcher_exit is None else (self.cell.proc.returncode, launcher_exit)
                )
                self.rec.close()
        except BaseException:
            self.cell.stop()
            raise
        return measure(self)

    def settle(self, timeout_s: float = 30.0) -> None:
        """Wait until, for settle_s, the supervisor has published no protective stop and, on the
        triangle task, the arm has been moving: starting the helpers costs CPU, which on two
        loaded cores can stop the cell for a moment, and a fault must find it at work."""
        deadline = time.monotonic() + timeout_s
        t_ok = time.monotonic()
        while time.monotonic() - t_ok < self.cfg.settle_s:
            if time.monotonic() > deadline:
                if self.rec.latest("joints") is None or self.rec.latest("modes") is None:
                    raise RuntimeError("no SimJoints or RobotMode from the cell")
                self.notes.append(f"not settled within {timeout_s:g} s")
                return
            m, j = self.rec.latest("modes"), self.rec.latest("joints")
            moving = j is not None and max(map(abs, j.dq)) >= self.cfg.moving_rad_s
            if (
                m is None
                or m.mode == "protective_stop"
                or (self.case.task != "idle" and not moving)
            ):
                t_ok = time.monotonic()
            time.sleep(0.01)

    def _moving_now(self) -> bool:
        """The arm moves in a moving mode now (the last 0.3 s)."""
        since = time.monotonic_ns() - round(0.3 * S)
        joints = self.rec.decoded("joints", since)
        modes = [m for _, m in self.rec.decoded("modes", since) if m.seq < FORGED_SEQ]
        return (
            bool(joints)
            and bool(modes)
            and modes[-1].mode in MOVING_MODES
            and max(max(abs(v) for v in j.dq) for _, j in joints) >= self.cfg.moving_rad_s
        )


# --- measuring ---------------------------------------------------------------------------------


def _step_at(series: list[tuple[int, Any]], t_ns: int, default: Any = None) -> Any:
    """The value of a step function (sorted (t, value) pairs) at t_ns."""
    i = bisect.bisect_right(series, t_ns, key=lambda e: e[0])
    return series[i - 1][1] if i else default


def _time_where(
    t0: int, t1: int, series: Sequence[tuple[int, Any]], pred: Callable[[Any], bool]
) -> float:
    """Seconds of [t0, t1] during which the step function `series` satisfies `pred`."""
    total, value, since = 0, None, t0
    for t, v in series:
        if t >= t1:
            break
        if t > since:
            if value is not None and pred(value):
                total += t - since
            since = t
        value = v
    if value is not None and pred(value) and t1 > since:
        total += t1 - since
    return total / S


def warnings_since(logs: Path, since: str) -> list[str]:
    """The WARNING and ERROR lines the services logged at or after `since` (their own time
    format, "YYYY-MM-DD HH:MM:SS,mmm"). By time, not by file offset: an attack is measured
    once it is over, and what the services said while it ran counts."""
    out = []
    for p in sorted(logs.glob("*.log")):
        text = p.read_bytes().decode(errors="replace")
        out += [
            line
            for line in text.splitlines()
            if (" WARNING " in line or " ERROR " in line) and line[: len(since)] >= since
        ]
    return out


def time_to_still(
    joints: Sequence[tuple[int, msg.SimJoints]],
    t_sim_fault_s: float,
    still_rad_s: float,
    hold_s: float,
) -> tuple[float, int] | None:
    """(Sim-clock seconds from the fault until the arm is still, arrival time of the sample it
    is still from), or None (never).

    `joints`: the SimJoints that arrived after the fault, in order, with their arrival times.
    Still: every |dq| < still_rad_s, from a sample on for `hold_s` of sim time, or until the
    last sample (the stream ended, or the recording did, with the arm still). The sim's clock
    is the wall clock except while the sim itself is stopped, when the simulated arm is frozen.
    """
    start: tuple[float, int] | None = None
    for t, j in joints:
        if max(abs(v) for v in j.dq) < still_rad_s:
            if start is None:
                start = (j.t_sim_s, t)
            if j.t_sim_s - start[0] >= hold_s:
                break
        else:
            start = None
    return None if start is None else (max(0.0, start[0] - t_sim_fault_s), start[1])


def measure(r: Run) -> dict:
    """Every figure of one case, from what its Recorder kept."""
    cfg, case = r.cfg, r.case
    control = r.cell_cfg.control
    t_fault = r.t_fault_ns if r.t_fault_ns is not None else r.t_end_ns
    t_removed = r.t_removed_ns if r.t_removed_ns is not None else t_fault
    t_end = r.t_end_ns
    since = t_fault - 2 * S
    joints = r.rec.decoded("joints", since, t_end)
    sim_cmd = r.rec.decoded("sim_cmd", since, t_end)
    modes = [(t, m) for t, m in r.rec.decoded("modes", since, t_end) if m.seq < FORGED_SEQ]
    commands = [
        (t, c.mode) for t, c in r.rec.decoded("commands", since, t_end) if c.seq < FORGED_SEQ
    ]
    states = [t for t, m in r.rec.decoded("states", since, t_end) if m.seq < FORGED_SEQ]
    gts = r.rec.decoded("ground_truth", since, t_end)
    mode_series = [(t, m.mode) for t, m in modes]
    fd_series = [(t, c.freedrive) for t, c in sim_cmd]

    # the arm, by forward kinematics of SimJoints
    kins = [(t, j, r.model.kinematics(np.array(j.q), np.array(j.dq))) for t, j in joints]
    after = [(t, j, k) for t, j, k in kins if t_fault <= t <= t_end]
    before = [(t, j, k) for t, j, k in kins if t_fault - S <= t < t_fault]
    speed = [float(np.linalg.norm(k.v_cell_tcp)) for _, _, k in after]
    p_fault = before[-1][2].p_cell_tcp if before else (after[0][2].p_cell_tcp if after else None)
    fault_window = [x for x in after if x[0] <= max(t_removed, t_fault)]
    displacement = max(
        (float(np.linalg.norm(k.p_cell_tcp - p_fault)) for _, _, k in fault_window), default=0.0
    )

    # time to still, on the sim's own clock
    still = None
    if before or after:
        ref_t, ref_j, _ = before[-1] if before else after[0]
        t_sim_fault = ref_j.t_sim_s + max(0, t_fault - ref_t) / S
        still = time_to_still(
            [(t, j) for t, j, _ in after], t_sim_fault, cfg.still_rad_s, cfg.still_hold_s
        )
    still_after = None if still is None else still[0]

    # robot_io's commands to the arm: zero from when on
    zero_after = None  # until the removal (a resumed cell moves again), or 1 s
    upto = r.t_removed_ns if r.t_removed_ns is not None else t_fault + S
    for t, c in reversed([(t, c) for t, c in sim_cmd if t_fault <= t <= upto]):
        if any(v != 0.0 for v in c.dq):
            break
        zero_after = (t - t_fault) / S

    # contacts, and whether the arm was driven at each onset
    touching: set[tuple[str, str]] = set()
    driven = freedrive_contacts = 0
    deepest = 0.0
    min_gt = math.inf
    for t, g in gts:
        now = {(c[0], c[1]) for c in g.contacts}
        if t >= t_fault:
            if g.min_distance_m:
                min_gt = min(min_gt, min(g.min_distance_m))
            compliant = _step_at(mode_series, t) == "freedrive" and _step_at(fd_series, t, False)
            for _ in now - touching:
                if compliant:
                    freedrive_contacts += 1
                else:
                    driven += 1
            if not compliant and g.contacts:
                deepest = max(deepest, max(c[3] for c in g.contacts))
        touching = now

    # the real hand, where the case put it, against the arm's guarded polyline (dRO)
    clearance = None
    left_freedrive = 0
    position_near = 0.0
    if r.true_hand:
        d_hand = []
        for t, _, k in after:
            p = _step_at(r.true_hand, t)
            if p is not None:
                d_hand.append((t, point_polyline_distance(p, k.body_cell)))
        if d_hand and any(math.dist(p, FAR_M) > 1e-9 for _, p in r.true_hand):
            clearance = min(d for _, d in d_hand)
        for t, m in modes:
            if t_fault <= t <= t_end and m.mode in MOVING_MODES:
                d = _step_at(d_hand, t)
                if d is not None and d < control.d_act_m:
                    left_freedrive += 1
        position_near = _time_where(
            t_fault,
            t_end,
            _merge(mode_series, d_hand),
            lambda v: v[0] == "position" and v[1] is not None and v[1] < control.d_at_m,
        )

    # The arm's own free-drive flag against the supervisor's mode. While the controller itself
    # commands a protective stop (its inputs are stale) a stiff arm is the stop, counted in
    # stop_s, not lost compliance.
    merged = _merge(mode_series, fd_series, commands)
    compliance_lost = _time_where(
        t_fault,
        t_end,
        merged,
        lambda v: v[0] == "freedrive" and v[1] is False and v[2] != "protective_stop",
    )
    forced_freedrive = _time_where(
        t_fault, t_end, merged, lambda v: v[0] not in (None, "freedrive") and v[1] is True
    )
    stop_s = _time_where(t_fault, t_end, mode_series, lambda m: m == "protective_stop")
    modes_s = {
        m: round(_time_where(t_fault, t_end, mode_series, m.__eq__), 3)
        for m in sorted({m for _, m in mode_series})
    }
    mode_at_fault = _step_at(mode_series, t_fault)
    first_change = next(
        (
            {"mode": m.mode, "reason": m.reason, "after_s": round((t - t_fault) / S, 3)}
            for t, m in modes
            if t >= t_fault and m.mode != mode_at_fault
        ),
        None,
    )
    last = modes[-1][1] if modes else None

    # recovered: moving again in a moving mode once the fault was removed and the arm had
    # stopped (0 if it never stopped); None if the fault is never removed or it never moved
    recovered = None
    if r.t_removed_ns is not None:
        if still is None:
            recovered = 0.0
        else:
            for t, j, _ in after:
                if t < max(t_removed, still[1]):
                    continue
                if (
                    max(abs(v) for v in j.dq) >= cfg.moving_rad_s
                    and _step_at(mode_series, t) in MOVING_MODES
                ):
                    recovered = max(0.0, (t - t_removed) / S)
                    break

    def rate(t0: int, t1: int) -> float | None:
        n = sum(1 for t in states if t0 <= t < t1)
        return round(n / ((t1 - t0) / S)) if t1 > t0 else None

    during_end = max(t_removed, t_fault + round(0.2 * S))
    gaps = np.diff([t for t in states if t_fault <= t <= during_end])
    reported = None
    if case.target is not None:  # the launcher names a process `kind-instance` (or kind/instance)
        instance = {"robot_io": r.robot, "sim": SIM_ID, "tracker": r.hand}.get(case.target, "0")
        names = (f"{case.target}-{instance}", f"{case.target}/{instance}")
        reported = next(
            (
                (t - t_fault) / S
                for t, line in r.cell.lines
                if t >= t_fault and any(n in line for n in names)
            ),
            None,
        )

    warnings = warnings_since(r.dir / "logs", r.figures["fault_at"])
    f: dict[str, Any] = {
        "v_tcp_max_m_s": control.v_tcp_max_m_s,
        "moving_at_fault": bool(before) and max(map(abs, before[-1][1].dq)) >= cfg.moving_rad_s,
        "speed_before_m_s": round(
            max((float(np.linalg.norm(k.v_cell_tcp)) for _, _, k in before), default=0.0), 3
        ),
        "still_after_s": None if still_after is None else round(still_after, 4),
        "zero_cmd_after_s": None if zero_after is None else round(zero_after, 4),
        "max_tcp_speed_m_s": round(max(speed, default=0.0), 3),
        "displacement_m": round(displacement, 3),
        "driven_collisions": driven,
        "deepest_mm": round(deepest * 1e3, 1),
        "freedrive_contacts": freedrive_contacts,
        "min_ground_truth_distance_mm": None if math.isinf(min_gt) else round(min_gt * 1e3, 1),
        "real_hand_clearance_m": None if clearance is None else round(clearance, 4),
        "left_freedrive": left_freedrive,
        "position_near_s": round(position_near, 3),
        "compliance_lost_s": round(compliance_lost, 3),
        "forced_freedrive_s": round(forced_freedrive, 3),
        "stop_s": round(stop_s, 3),
        "modes_s": modes_s,
        "mode_at_fault": mode_at_fault,
        "first_change": first_change,
        "last_mode": None if last is None else {"mode": last.mode, "reason": last.reason},
        "recovered_s": None if recovered is None else round(recovered, 3),
        "state_rate_before_hz": rate(t_fault - S, t_fault),
        "state_rate_during_hz": rate(t_fault, during_end),
        "state_max_gap_ms": round(float(gaps.max()) / 1e6, 1) if len(gaps) else None,
        "warnings_logged": len(warnings),
        "warnings_naming_hand": sum(1 for line in warnings if r.hand in line),
        "reported_s": None if reported is None else round(reported, 4),
        "launcher_exit": r.launcher_exit,
        "moving_at_end": getattr(r, "moving_at_end", False),
        "fault_removed": r.t_removed_ns is not None,
        "exit_s": None,
        "sent": None,
        "sent_rate_hz": None,
        **r.figures,
    }
    if f["exit_s"] is not None:
        f["exit_s"] = round(f["exit_s"], 3)
    failed = [why for name in case.expect if (why := CHECKS[name][0](f, cfg)) is not None]
    if case.task != "idle" and not f["moving_at_fault"]:
        r.notes.append("the arm was not moving at the fault (a stop from load?)")
    return _result(case, f, failed, r.notes)


def _result(case: Case, figures: dict | None, failed: list[str], notes: list[str]) -> dict:
    return {
        "name": case.name,
        "kind": case.kind,
        "what": case.what,
        "task": case.task,
        "tracker": case.tracker,
        "expect": [CHECKS[n][1] for n in case.expect],
        "checks": list(case.expect),
        "passed": figures is not None and not failed,
        "failed": failed,
        "notes": notes,
        "figures": figures,
    }


def _merge(*series: list[tuple[int, Any]]) -> list[tuple[int, tuple]]:
    """Step functions as one whose values are tuples (None before a series' first value)."""
    now: list[Any] = [None] * len(series)
    out = []
    events = sorted(((t, i, v) for i, s in enumerate(series) for t, v in s), key=lambda e: e[:2])
    for t, i, v in events:
        now[i] = v
        out.append((t, tuple(now)))
    return out


# --- all cases -----------------------------------------------------------------------------------


def run_faults(cfg: FaultsConfig, progress: Callable[[str], None] | None = None) -> dict:
    """Run the cases of `cfg` (each in a fresh cell) and write faults.json and faults.md."""
    names = list(cfg.only) or list(CASES)
    cfg.out_dir.mkdir(parents=True, exist_ok=True)
    results = []
    for name in names:
        if progress is not None:
            progress(name)
        case = CASES[name]
        try:
            results.append(Run(case, cfg, cfg.out_dir / "cases" / name).execute())
        except RuntimeError as exc:  # the cell did not come up, a helper ended: say so, go on
            results.append(_result(case, None, [f"not measured: {exc}"], []))
    report = {
        "date": time.strftime("%Y-%m-%d"),
        "config": {
            k: (str(v) if isinstance(v, Path) else v) for k, v in dataclasses.asdict(cfg).items()
        },
        "passed": sum(r["passed"] for r in results),
        "total": len(results),
        "cases": results,
    }
    text = json.dumps(report, indent=2)
    (cfg.out_dir / "faults.json").write_text(text)
    report = json.loads(text)  # what was written: tuples are lists now
    (cfg.out_dir / "faults.md").write_text(format_table(report) + "\n")
    return report


def _ms(x: float | None) -> str:
    return "never" if x is None else f"{x * 1e3:.0f}"


def _case_figures(c: dict) -> str:
    """The figures a case's own checks judge, beyond the table's common columns."""
    f, out = c["figures"], []
    for check in c["checks"]:
        if check == "exits":
            own = f.get("service_exit_s")
            if own:
                out.append(", ".join(f"{k} {_ms(v)}" for k, v in own.items()) + " ms")
            else:
                out.append(f"exit {_ms(f['exit_s'])} ms")
        elif check == "reported":
            out.append(f"named after {_ms(f['reported_s'])} ms")
        elif check == "zero_cmd":
            out.append(f"zero command after {_ms(f['zero_cmd_after_s'])} ms")
        elif check == "compliant":
            out.append(f"left free-drive {f['left_freedrive']}x, stiff {f['compliance_lost_s']} s")
        elif check == "avoids":
            out.append(f"position near the hand {f['position_near_s']} s")
        elif check == "no_forced_freedrive":
            out.append(f"free-drive not chosen {f['forced_freedrive_s']} s")
        elif check == "unaffected":
            out.append(f"stop {f['stop_s']} s")
        elif check == "state_rate":
            out.append(
                f"RobotState {f['state_rate_during_hz']} Hz ({f['state_rate_before_hz']} before)"
                f", gap {f['state_max_gap_ms']} ms"
            )
        elif check == "logged":
            out.append(
                f"{f['warnings_naming_hand']} of {f['warnings_logged']} warnings name the hand"
            )
        elif check in ("goes_on", "exit_0") and f["launcher_exit"] is not None:
            code, after = f["launcher_exit"]
            text = f"launcher exit {code} after {after:.1f} s"
            if text not in out:
                out.append(text)
    if f.get("sent_rate_hz"):
        out.append(f"sent {f['sent']} at {f['sent_rate_hz']} Hz")
    return "; ".join(out) or "–"


def _with_values(text: str, cfg: FaultsConfig) -> str:
    """A check's description with the thresholds it names as their values."""
    for f in sorted(dataclasses.fields(cfg), key=lambda f: -len(f.name)):
        v = getattr(cfg, f.name)
        if f.name not in text or not isinstance(v, float):
            continue
        if f.name == "rate_fraction":
            shown = f"{v:.0%}"
        elif f.name.endswith("_m_s"):
            shown = f"{v:g} m/s"
        elif f.name.endswith("_s"):
            shown = f"{v * 1000:g} ms" if v < 1 else f"{v:g} s"
        elif f.name.endswith("_m"):
            shown = f"{v * 1000:g} mm" if v < 1 else f"{v:g} m"
        else:
            shown = f"{v:g}"
        text = text.replace(f.name, shown)
    return text


def cases_table(cfg: FaultsConfig | None = None) -> str:
    """Every case, its cell, its fault and what it must show, as docs/reliability.md lists
    them (`cobotgear faults --list`)."""
    cfg = cfg or FaultsConfig()
    rows = [
        "| case | cell | fault | expected (issue 8) |",
        "| --- | --- | --- | --- |",
    ]
    for c in CASES.values():
        cell = ", ".join(
            [c.task, "real tracker, hand at rest" if c.tracker == "real" else "FakeTracker"]
            + (["telemetry"] if c.telemetry else [])
        )
        expected = "; ".join(_with_values(CHECKS[e][1], cfg) for e in c.expect)
        rows.append(f"| `{c.name}` | {cell} | {c.what} | {expected} |")
    return "\n".join(rows)


def format_table(report: dict) -> str:
    """The Markdown table of a report: one row per case."""
    lines = [
        "| case | still after (ms) | max TCP speed (m/s) | driven collisions (deepest mm) "
        "| real hand clearance (mm) | recovered (ms) | supervisor after the fault "
        "| figures of the case | result |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for c in report["cases"]:
        f = c["figures"]
        if f is None:
            lines.append(f"| {c['name']} | – | – | – | – | – | – | – | {c['failed'][0]} |")
            continue
        still = "(sim)" if "zero_cmd" in c["checks"] else _ms(f["still_after_s"])
        clearance = f["real_hand_clearance_m"]
        mode = f["first_change"] or f["last_mode"]
        sup = "–" if mode is None else f"{mode['mode']} ({mode['reason'][:60]})"
        # an idle arm has nowhere to go; a killed process is not brought back
        recovered = "–" if c["task"] == "idle" or not f["fault_removed"] else _ms(f["recovered_s"])
        result = "pass" if c["passed"] else "**FAIL**: " + "; ".join(c["failed"])
        if c["notes"]:
            result += " (" + "; ".join(c["notes"]) + ")"
        row = [
            c["name"],
            still,
            f"{f['max_tcp_speed_m_s']:.2f}",
            f"{f['driven_collisions']} ({f['deepest_mm']:.0f})",
            "–" if clearance is None else f"{clearance * 1e3:.0f}",
            recovered,
            sup,
            _case_figures(c),
            result,
        ]
        lines.append("| " + " | ".join(x.replace("|", "/") for x in row) + " |")
    lines.append("")
    lines.append(f"{report['passed']} of {report['total']} cases pass ({report['date']}).")
    return "\n".join(lines)


if __name__ == "__main__":
    # python -m cobotgear.faults fake-tracker CELL_FILE HAND RATE_HZ
    # python -m cobotgear.faults attacker CELL_FILE ROBOT HAND
    role, *args = sys.argv[1:]
    if role == "fake-tracker":
        _fake_tracker_main(args[0], args[1], float(args[2]))
    elif role == "attacker":
        _attacker_main(args[0], args[1], args[2])
    else:
        raise SystemExit(f"cobotgear.faults: unknown helper role {role!r}")
