"""The `ur` backend: a Universal Robots arm (UR10, CB3 or e-Series) over RTDE with ur_rtde.

Install the optional extra (`pip install -c constraints.txt -e '.[ur]'`); the robot needs remote
control enabled (e-Series) and an address reachable from this PC (docs/hardware.md).

Two threads own the link, both at the controller's own rate (125 Hz CB3, 500 Hz e-Series,
detected from the controller's timestamps, see `controller_period_s`):

- the receive thread polls `RTDEReceiveInterface` for a new sample (a new controller timestamp),
  keeps it as the latest `Observation` (its arrival stamped on the local monotonic clock) with the
  robot's safety flags, and sets `wake` so robot_io publishes a RobotState for it;
- the stream thread sends `speedJ(dq, a, T)` once per controller period T with the set-point of
  the latest `send_action`, so the arm follows a continuous stream at its own rate with the
  acceleration `acceleration_rad_s2` (the bound the control core's shaping assumes).

What stops the arm, and how (every stop is `speedStop(stop_deceleration_rad_s2)`):

- the RTDE watchdog (`setWatchdog`, armed on every (re)connection before the first speedJ): if
  this process dies or hangs, no input reaches the controller for 1/`rtde_watchdog_hz` s and the
  controller stops the control script, and with it the arm;
- a protective or emergency stop reported by the robot, this backend's `disconnect`, and any
  exception from ur_rtde in the stream thread;
- a set-point older than `setpoint_timeout_s` (robot_io refreshes it every 20 ms): speedJ to zero
  at the configured acceleration, so a silent robot_io loop never leaves the arm at speed.

`connect` refuses to start (URBackendError) while the robot reports a protective or emergency
stop. After a dropped connection (an exception, or no new sample for `link_timeout_s`) the stream
thread reconnects every `reconnect_interval_s`, re-arms the watchdog and then holds the arm at zero
until `fresh_setpoints` set-points newer than the reconnection have arrived; the same holds after a
protective stop is cleared. Free-drive (a set-point with `freedrive`) is `teachMode` (or
`freedriveMode` on e-Series 5.10+, `freedrive_call`), entered after a speedStop and left before
the next speedJ; the watchdog is kicked while in it.

Targets are checked against the arm's limits in `guard_target`: a joint speed over its limit
scales the whole command down (the direction is kept), and a joint driven out of its position
window (`q_margin_rad` inside the limits) zeroes the command. robot_io has already rejected
commands beyond the limits; this is the last guard, as in the sim backend.

ur_rtde is reached only through `RTDEFactory`, so tests inject fakes of both interfaces
(`tests/test_ur_backend.py`) or the real receive interface against an RTDE emulator.
"""

from __future__ import annotations

import contextlib
import logging
import math
import socket
import statistics
import threading
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields
from typing import Any, Protocol

import numpy as np

from common.config import UR10_DQ_LIMIT_RAD_S, check_range, check_vector
from common.robot_model import finite_array
from services.robot_io.backend import Observation

RTDE_PORT = 30004  # fixed by the controller (and by ur_rtde's receive interface)
# The two controller periods a UR has: e-Series 500 Hz, CB3 125 Hz.
UR_PERIODS_S = (0.002, 0.008)
# The UR10's joint position limits: every joint ±2π (UR10 CB3 and UR10e data sheets).
UR10_Q_LIMIT_RAD = (2 * math.pi,) * 6
# What the receive interface is asked for: only what this backend reads.
RTDE_VARIABLES = (
    "timestamp",
    "actual_q",
    "actual_qd",
    "robot_mode",
    "safety_mode",
    "safety_status_bits",
    "runtime_state",
)
FREEDRIVE_CALLS = ("teach_mode", "freedrive_mode")
_ZERO6 = np.zeros(6)


class URBackendError(RuntimeError):
    """The UR backend cannot start (ur_rtde missing, robot unreachable or stopped)."""


@dataclass(frozen=True)
class URConfig:
    """One UR arm's link settings: `host` and `backend = "ur"` in the robot's `[[robot]]` table of
    the cell file, the rest in its `[robot.ur]` table (field names as here)."""

    host: str
    # speedJ's acceleration of the leading joint, rad/s²: the arm also brakes at this when the
    # controller commands zero. The latency budget (common/latency_budget.py, docs/hardware.md)
    # needs it: at URScript's movej default of 1.4 the TCP would coast 42 mm from 0.2 m/s; at 2.5
    # it travels 32 mm from a hand sample to standing still, inside the 50 mm share of dACT.
    acceleration_rad_s2: float = 2.5
    # speedStop's deceleration on every stop, rad/s²: only a stop may brake harder than a move.
    stop_deceleration_rad_s2: float = 4.0
    # The RTDE watchdog: with no input for 1/f s the controller stops the program and the arm.
    rtde_watchdog_hz: float = 20.0
    # A set-point older than this is not streamed: the arm is brought to zero (robot_io refreshes
    # its set-point at least every 20 ms).
    setpoint_timeout_s: float = 0.05
    # After a (re)connection or a cleared stop, this many new set-points before the arm moves.
    fresh_setpoints: int = 3
    reconnect_interval_s: float = 1.0
    # No new controller sample for this long: the link is down (and is reconnected).
    link_timeout_s: float = 0.1
    # How long connect() waits for the first samples (controller rate detection), s.
    connect_timeout_s: float = 5.0
    q_margin_rad: float = 0.05  # the guard keeps joints this far inside their position limits
    dq_limit_rad_s: tuple[float, ...] = UR10_DQ_LIMIT_RAD_S
    q_limit_rad: tuple[float, ...] = UR10_Q_LIMIT_RAD
    freedrive_call: str = "teach_mode"  # teach_mode (CB3 and e-Series) or freedrive_mode (5.10+)
    rt_priority: int = 0  # ur_rtde's real-time priority for its own threads; 0: its default

    def __post_init__(self) -> None:
        if not isinstance(self.host, str) or not self.host.strip():
            raise ValueError(
                f"URConfig.host = {self.host!r}: must be the robot's address (host = "
                f'"192.168.1.10" in its [[robot]] table)'
            )
        # ur_rtde refuses accelerations outside [0, 40] rad/s²
        check_range(self, "acceleration_rad_s2", 0.0, 40.0, "rad/s^2", lo_open=True)
        check_range(self, "stop_deceleration_rad_s2", 0.0, 40.0, "rad/s^2", lo_open=True)
        if self.stop_deceleration_rad_s2 < self.acceleration_rad_s2:
            raise ValueError(
                f"URConfig.stop_deceleration_rad_s2 = {self.stop_deceleration_rad_s2!r}: must be "
                f">= acceleration_rad_s2 = {self.acceleration_rad_s2!r} rad/s^2 (a stop brakes at "
                f"least as hard as a move)"
            )
        check_range(self, "rtde_watchdog_hz", 1.0, 500.0, "Hz")
        check_range(self, "setpoint_timeout_s", 0.0, 1.0, "s", lo_open=True)
        if type(self.fresh_setpoints) is not int or not 1 <= self.fresh_setpoints <= 100:
            raise ValueError(
                f"URConfig.fresh_setpoints = {self.fresh_setpoints!r}: must be an int in [1, 100]"
            )
        check_range(self, "reconnect_interval_s", 0.01, 60.0, "s")
        check_range(self, "link_timeout_s", 0.01, 5.0, "s")
        check_range(self, "connect_timeout_s", 0.1, 60.0, "s")
        check_range(self, "q_margin_rad", 0.0, 0.5, "rad")
        check_vector(self, "dq_limit_rad_s", 6, 0.0, 3.2, "rad/s", lo_open=True)
        check_vector(self, "q_limit_rad", 6, 0.0, 2 * math.pi, "rad", lo_open=True)
        if self.freedrive_call not in FREEDRIVE_CALLS:
            raise ValueError(
                f"URConfig.freedrive_call = {self.freedrive_call!r}: must be one of "
                f"{', '.join(FREEDRIVE_CALLS)}"
            )
        if type(self.rt_priority) is not int or not 0 <= self.rt_priority <= 99:
            raise ValueError(
                f"URConfig.rt_priority = {self.rt_priority!r}: must be an int in [0, 99]"
            )

    @staticmethod
    def from_table(host: str | None, table: dict[str, Any]) -> URConfig:
        """The config of a cell file's robot: its `host` and its `[robot.ur]` table."""
        known = {f.name for f in fields(URConfig)} - {"host"}
        unknown = sorted(set(table) - known)
        if unknown:
            raise ValueError(
                f"[robot.ur] has unknown keys {', '.join(unknown)}: must be among "
                f"{', '.join(sorted(known))}"
            )
        values = {k: tuple(v) if isinstance(v, list) else v for k, v in table.items()}
        return URConfig(host, **values)  # type: ignore[arg-type]


# --- what ur_rtde offers (the subset used here) ---------------------------------------------------


class RTDEReceive(Protocol):
    def getTimestamp(self) -> float: ...
    def getActualQ(self) -> list[float]: ...
    def getActualQd(self) -> list[float]: ...
    def isProtectiveStopped(self) -> bool: ...
    def isEmergencyStopped(self) -> bool: ...
    def getSafetyMode(self) -> int: ...
    def getRobotMode(self) -> int: ...
    def isConnected(self) -> bool: ...
    def disconnect(self) -> None: ...


class RTDEControl(Protocol):
    def speedJ(self, qd: list[float], acceleration: float, time: float) -> bool: ...
    def speedStop(self, a: float) -> bool: ...
    def teachMode(self) -> bool: ...
    def endTeachMode(self) -> bool: ...
    def freedriveMode(self) -> bool: ...
    def endFreedriveMode(self) -> bool: ...
    def setWatchdog(self, min_frequency: float) -> bool: ...
    def kickWatchdog(self) -> bool: ...
    def isProgramRunning(self) -> bool: ...
    def isConnected(self) -> bool: ...
    def reuploadScript(self) -> bool: ...
    def stopScript(self) -> None: ...
    def disconnect(self) -> None: ...


class RTDEFactory(Protocol):
    def receive(self, host: str, variables: Sequence[str], rt_priority: int) -> RTDEReceive: ...

    def control(self, host: str, rt_priority: int) -> RTDEControl: ...


class URRTDEFactory:
    """The real ur_rtde interfaces (imported here, so robot_io runs without ur_rtde for sim).

    ur_rtde's constructors hold the Python GIL while they wait for the controller (its methods
    release it), so every other thread of robot_io pauses during a connection attempt. A plain
    TCP probe of the RTDE port with `probe_timeout_s` first keeps an unreachable robot from
    stalling the process for the operating system's connect timeout (minutes).
    """

    def __init__(self, probe_timeout_s: float = 0.5) -> None:
        self.probe_timeout_s = probe_timeout_s

    @staticmethod
    def _modules():
        try:
            import rtde_control
            import rtde_receive
        except ImportError as exc:
            raise URBackendError(
                f"backend 'ur' needs ur_rtde ({exc}): install it with "
                f"pip install -c constraints.txt -e '.[ur]'"
            ) from None
        return rtde_receive, rtde_control

    def receive(self, host: str, variables: Sequence[str], rt_priority: int) -> RTDEReceive:
        rtde_receive, _ = self._modules()
        try:
            socket.create_connection((host, RTDE_PORT), self.probe_timeout_s).close()
        except OSError as exc:
            raise RuntimeError(f"{host}:{RTDE_PORT} not reachable ({exc})") from None
        # frequency -1: ur_rtde picks the controller's rate from its version (125 / 500 Hz)
        return rtde_receive.RTDEReceiveInterface(
            host, -1.0, list(variables), False, False, rt_priority
        )

    def control(self, host: str, rt_priority: int) -> RTDEControl:
        _, rtde_control = self._modules()
        flags = rtde_control.RTDEControlInterface.FLAGS_DEFAULT
        return rtde_control.RTDEControlInterface(host, -1.0, flags, 50002, rt_priority)


# --- pure rules ------------------------------------------------------------------------------------


def controller_period_s(timestamps_s: Sequence[float]) -> float:
    """The controller's period from controller timestamps polled in order: 0.008 or 0.002 s.

    The controller stamps its samples on its own clock, so every step between two distinct
    timestamps is a whole number of periods however late the poll was: the period is the longest
    of UR_PERIODS_S that divides every step (within 10 % of the shorter period).
    """
    steps = [b - a for a, b in zip(timestamps_s, timestamps_s[1:]) if b > a]
    if len(steps) < 3:
        raise URBackendError(
            f"controller rate: {len(steps) + 1 if steps else len(set(timestamps_s))} distinct "
            f"samples, need at least 4"
        )
    tol = 0.1 * min(UR_PERIODS_S)
    for period in sorted(UR_PERIODS_S, reverse=True):
        if all(abs(x - period * round(x / period)) <= tol and x >= period - tol for x in steps):
            return period
    raise URBackendError(
        f"controller rate: samples {statistics.median(steps) * 1e3:.2f} ms apart, neither a CB3 "
        f"(8 ms) nor an e-Series (2 ms) controller"
    )


def guard_target(
    dq_rad_s: np.ndarray, q_rad: np.ndarray | None, cfg: URConfig
) -> tuple[np.ndarray, str | None]:
    """The set-point that may be streamed, and why it was changed ("over_speed", "q_limit") or None.

    Over a joint's speed limit: the whole vector is scaled into the limits (direction kept). A
    joint within `q_margin_rad` of a position limit and driven towards it: zero (the arm stops).
    """
    fault = None
    lim = np.asarray(cfg.dq_limit_rad_s)
    ratio = float(np.max(np.abs(dq_rad_s) / lim))
    if ratio > 1.0:
        dq_rad_s, fault = dq_rad_s / ratio, "over_speed"
    if q_rad is not None:
        hi = np.asarray(cfg.q_limit_rad) - cfg.q_margin_rad
        if np.any(((q_rad >= hi) & (dq_rad_s > 0)) | ((q_rad <= -hi) & (dq_rad_s < 0))):
            return _ZERO6, "q_limit"
    return dq_rad_s, fault


# --- the backend -----------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class _Setpoint:
    dq_rad_s: np.ndarray
    freedrive: bool
    stamp_ns: int  # local monotonic time of send_action


@dataclass
class _Link:
    """What the receive thread knows (read by the stream thread under the lock)."""

    obs: Observation | None = None
    last_sample_ns: int = 0
    down: str | None = None  # why the link is down, None while up


@dataclass
class URStats:
    speedj: int = 0  # speedJ calls
    speedj_refused: int = 0  # speedJ returned False (the controller did not take it)
    speed_stops: int = 0
    reconnects: int = 0
    guarded: Counter[str] = field(default_factory=Counter)  # set-points changed by guard_target


class URBackend:
    """robot_io's backend for a UR arm (see the module docstring)."""

    name = "ur"

    def __init__(
        self,
        robot: str,
        cfg: URConfig,
        factory: RTDEFactory | None = None,
        wake: threading.Event | None = None,
        logger: logging.Logger | None = None,
        clock_ns: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        self.robot, self.cfg = robot, cfg
        self._factory: RTDEFactory = factory or URRTDEFactory()
        self._wake = wake
        self._log = logger or logging.getLogger("cobotgear.robot_io.ur")
        self._now = clock_ns
        self._lock = threading.Lock()
        self._link = _Link()
        self._setpoint: _Setpoint | None = None
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._rx: RTDEReceive | None = None
        self._ctl: RTDEControl | None = None
        self.period_s: float | None = None  # the controller's period, detected by connect()
        self.stats = URStats()
        # stream-thread state
        self._in_freedrive = False
        self._hold_reason: str | None = "connecting"  # not None: the arm is held at zero
        self._fresh_since_ns = 0  # set-points must be stamped after this to count as fresh
        self._fresh_count = 0
        self._last_stamp_ns = -1
        self._stopped_for: str | None = None  # the stop already sent (one speedStop per event)

    # --- Backend ---

    def connect(self) -> None:
        """Open both interfaces, detect the rate, refuse a stopped robot, arm the watchdog, start."""
        self._open()
        self._threads = [
            threading.Thread(target=self._receive_loop, name=f"ur-rx-{self.robot}", daemon=True),
            threading.Thread(target=self._stream_loop, name=f"ur-tx-{self.robot}", daemon=True),
        ]
        for t in self._threads:
            t.start()

    def get_observation(self) -> Observation | None:
        with self._lock:
            return self._link.obs

    def send_action(
        self, dq_rad_s: np.ndarray, freedrive: bool, *, last: bool = False
    ) -> np.ndarray:
        # `last` needs nothing here: the set-point is handed to the RTDE thread, not a network
        # that may drop it, and `disconnect` ends the stream with speedStop.
        now = self._now()
        if freedrive:
            dq = _ZERO6
        else:
            dq = finite_array(f"send_action({self.robot!r}) dq_rad_s", dq_rad_s, (6,))
        with self._lock:
            obs, held = self._link.obs, self._hold_reason is not None or self._link.down
            self._setpoint = _Setpoint(dq, bool(freedrive), now)
        if freedrive or held:
            return _ZERO6
        return guard_target(dq, None if obs is None else obs.q_rad, self.cfg)[0]

    def disconnect(self) -> None:
        """Stop streaming (speedStop, free-drive left), stop the control script, close both."""
        self._stop.set()
        for t in self._threads:
            t.join(5.0)
            if t.is_alive():
                self._log.error("%s: %s did not stop within 5 s", self.robot, t.name)
        self._threads = []
        self._close("shutdown")

    # --- opening and closing ---

    def _open(self) -> None:
        cfg = self.cfg
        try:
            rx = self._factory.receive(cfg.host, RTDE_VARIABLES, cfg.rt_priority)
        except URBackendError:
            raise
        except Exception as exc:  # noqa: BLE001 - ur_rtde raises RuntimeError and others
            raise URBackendError(
                f"{self.robot}: cannot open RTDE to {cfg.host} ({exc}); is the robot on and "
                f"the address right?"
            ) from None
        try:
            self._refuse_if_stopped(rx)
            self.period_s = self._detect_period(rx)
            ctl = self._factory.control(cfg.host, cfg.rt_priority)
        except Exception as exc:
            with contextlib.suppress(Exception):
                rx.disconnect()
            if isinstance(exc, URBackendError):
                raise
            raise URBackendError(
                f"{self.robot}: cannot start the control interface on {cfg.host} ({exc}); is "
                f"remote control enabled on the pendant?"
            ) from None
        try:
            self._arm(ctl)
        except Exception as exc:  # noqa: BLE001 - whatever it was, close both and say so
            for iface in (ctl, rx):
                with contextlib.suppress(Exception):
                    iface.disconnect()
            raise URBackendError(f"{self.robot}: cannot arm the RTDE watchdog ({exc})") from None
        with self._lock:
            self._link = _Link(last_sample_ns=self._now())
            self._rx, self._ctl = rx, ctl
        self._log.info(
            "%s: connected to %s, controller at %g Hz, watchdog %g Hz, speedJ a = %g rad/s^2",
            self.robot,
            cfg.host,
            1.0 / self.period_s,
            cfg.rtde_watchdog_hz,
            cfg.acceleration_rad_s2,
        )

    def _refuse_if_stopped(self, rx: RTDEReceive) -> None:
        if rx.isEmergencyStopped():
            raise URBackendError(
                f"{self.robot}: the robot reports an emergency stop: release it and reset the "
                f"robot on the pendant, then start robot_io again"
            )
        if rx.isProtectiveStopped():
            raise URBackendError(
                f"{self.robot}: the robot reports a protective stop: clear it on the pendant, "
                f"then start robot_io again"
            )

    def _detect_period(self, rx: RTDEReceive) -> float:
        deadline = self._now() + round(self.cfg.connect_timeout_s * 1e9)
        stamps: list[float] = []
        while len(stamps) < 25:
            t = float(rx.getTimestamp())
            if not stamps or t != stamps[-1]:
                stamps.append(t)
            elif self._now() > deadline:
                raise URBackendError(
                    f"{self.robot}: {len(stamps)} controller samples in "
                    f"{self.cfg.connect_timeout_s:g} s, need 25 to detect the controller's rate"
                )
            else:
                time.sleep(0.0005)
        return controller_period_s(stamps)

    def _arm(self, ctl: RTDEControl) -> None:
        """The watchdog before any motion; the fresh-set-point count starts again."""
        if not ctl.setWatchdog(self.cfg.rtde_watchdog_hz):
            raise URBackendError("setWatchdog was refused (is the control script running?)")
        with self._lock:
            self._fresh_since_ns = self._now()
            self._fresh_count = 0
            self._hold_reason = "awaiting_fresh_setpoints"
        self._stopped_for = None

    def _close(self, why: str) -> None:
        with self._lock:
            ctl, rx = self._ctl, self._rx
            self._ctl = self._rx = None
        if ctl is not None:
            self._speed_stop(ctl, why)
            if self._in_freedrive:
                with contextlib.suppress(Exception):
                    self._end_freedrive(ctl)
            with contextlib.suppress(Exception):
                ctl.stopScript()
            with contextlib.suppress(Exception):
                ctl.disconnect()
        if rx is not None:
            with contextlib.suppress(Exception):
                rx.disconnect()

    # --- receive thread ---

    def _receive_loop(self) -> None:
        poll_s = (self.period_s or 0.002) / 2  # twice per controller period: no sample missed
        last_t: float | None = None
        while not self._stop.is_set():
            rx = self._rx
            if rx is None:
                self._stop.wait(poll_s)
                continue
            now = self._now()
            try:
                t = float(rx.getTimestamp())
                if t != last_t:
                    last_t = t
                    obs = Observation(
                        np.array(rx.getActualQ(), dtype=float),
                        np.array(rx.getActualQd(), dtype=float),
                        now,
                    )
                    with self._lock:
                        if self._rx is not rx:  # reconnected meanwhile: not this link's sample
                            continue
                        self._link.obs = obs
                        self._link.last_sample_ns = now
                    if self._wake is not None:
                        self._wake.set()
                elif not rx.isConnected():
                    self._link_down("the receive interface lost the robot", rx)
                elif now - self._link.last_sample_ns > self.cfg.link_timeout_s * 1e9:
                    self._link_down(f"no sample for {self.cfg.link_timeout_s * 1e3:g} ms", rx)
            except Exception as exc:  # noqa: BLE001 - any ur_rtde failure is a lost link
                self._link_down(f"receive failed: {exc}", rx)
            self._stop.wait(poll_s)

    def _link_down(self, why: str, rx: RTDEReceive | None = None) -> None:
        """Mark the link down (once), unless `rx` is an interface already replaced."""
        with self._lock:
            if self._link.down is None and (rx is None or rx is self._rx):
                self._link.down = why

    # --- stream thread ---

    def _stream_loop(self) -> None:
        period_ns = round((self.period_s or 0.002) * 1e9)
        deadline = self._now()
        last_reconnect_ns = -(10**18)
        try:
            while not self._stop.is_set():
                now = self._now()
                if now < deadline:
                    self._stop.wait((deadline - now) / 1e9)
                    continue
                deadline += period_ns
                if deadline <= now:  # overran: skip the missed periods, never burst
                    deadline += ((now - deadline) // period_ns + 1) * period_ns
                with self._lock:
                    down = self._link.down
                if down is not None or self._ctl is None:
                    if now - last_reconnect_ns >= self.cfg.reconnect_interval_s * 1e9:
                        last_reconnect_ns = now
                        self._reconnect(down or "no control interface")
                    continue
                try:
                    self._tick(now)
                except Exception as exc:  # noqa: BLE001 - every failure: stop, then reconnect
                    self._log.error(
                        "%s: RTDE failed (%s): stopping, will reconnect", self.robot, exc
                    )
                    ctl = self._ctl
                    if ctl is not None:
                        self._speed_stop(ctl, "exception")
                    self._link_down(f"control failed: {exc}")
        finally:
            self._log.debug("%s: stream thread ends", self.robot)

    def _tick(self, now: int) -> None:
        ctl = self._ctl
        assert ctl is not None
        with self._lock:
            link = self._link
            obs, rx = link.obs, self._rx
            sp = self._setpoint
            if sp is not None and sp.stamp_ns != self._last_stamp_ns:
                self._last_stamp_ns = sp.stamp_ns
                if sp.stamp_ns > self._fresh_since_ns:
                    self._fresh_count += 1
        # The safety flags are read now, not from the receive thread's last sample, so a stop is
        # never missed nor taken as cleared a period late.
        assert rx is not None
        pstop, estop = rx.isProtectiveStopped(), rx.isEmergencyStopped()
        if pstop or estop:
            self._on_safety_stop("emergency stop" if estop else "protective stop")
            return
        if self._stopped_for in ("protective stop", "emergency stop"):
            self._after_safety_stop(ctl)
            return
        fresh = sp is not None and now - sp.stamp_ns <= self.cfg.setpoint_timeout_s * 1e9
        if self._hold_reason is not None:
            if self._fresh_count >= self.cfg.fresh_setpoints and fresh:
                self._log.info("%s: fresh set-points: following", self.robot)
                with self._lock:
                    self._hold_reason = None
            else:
                self._stream_zero(ctl)
                return
        if not fresh:
            self._stream_zero(ctl)
            return
        assert sp is not None
        if sp.freedrive:
            if not self._in_freedrive:
                self._speed_stop(ctl, "free-drive")
                self._begin_freedrive(ctl)
            ctl.kickWatchdog()
            return
        if self._in_freedrive:
            self._end_freedrive(ctl)
        dq, why = guard_target(sp.dq_rad_s, None if obs is None else obs.q_rad, self.cfg)
        if why is not None:
            self.stats.guarded[why] += 1
        self._speedj(ctl, dq)

    def _stream_zero(self, ctl: RTDEControl) -> None:
        if self._in_freedrive:
            self._end_freedrive(ctl)
        self._speedj(ctl, _ZERO6)

    def _speedj(self, ctl: RTDEControl, dq: np.ndarray) -> None:
        assert self.period_s is not None
        self.stats.speedj += 1
        if not ctl.speedJ(dq.tolist(), self.cfg.acceleration_rad_s2, self.period_s):
            self.stats.speedj_refused += 1
            if not ctl.isProgramRunning():
                # A safety stop ends the script in the same cycle; the receive thread may not
                # have reported it yet: ask, so that a stop is handled as a stop.
                rx = self._rx
                if rx is not None and (rx.isProtectiveStopped() or rx.isEmergencyStopped()):
                    self._on_safety_stop(
                        "emergency stop" if rx.isEmergencyStopped() else "protective stop"
                    )
                    return
                raise RuntimeError("speedJ refused: the control script is not running")

    def _speed_stop(self, ctl: RTDEControl, why: str) -> None:
        self.stats.speed_stops += 1
        try:
            ctl.speedStop(self.cfg.stop_deceleration_rad_s2)
        except Exception as exc:  # noqa: BLE001 - a stop that cannot be sent: the watchdog stops it
            self._log.error("%s: speedStop (%s) failed: %s", self.robot, why, exc)

    def _begin_freedrive(self, ctl: RTDEControl) -> None:
        ok = ctl.teachMode() if self.cfg.freedrive_call == "teach_mode" else ctl.freedriveMode()
        self._in_freedrive = True
        self._log.info(
            "%s: free-drive (%s%s)", self.robot, self.cfg.freedrive_call, "" if ok else ", refused"
        )

    def _end_freedrive(self, ctl: RTDEControl) -> None:
        self._in_freedrive = False
        if self.cfg.freedrive_call == "teach_mode":
            ctl.endTeachMode()
        else:
            ctl.endFreedriveMode()
        self._log.info("%s: free-drive left", self.robot)

    def _on_safety_stop(self, what: str) -> None:
        if self._stopped_for == what:
            return
        self._log.error(
            "%s: the robot reports a %s: speedStop, held until cleared", self.robot, what
        )
        ctl = self._ctl
        if ctl is not None:
            self._speed_stop(ctl, what)
        self._in_freedrive = False  # the controller leaves teach mode on a stop
        self._stopped_for = what
        with self._lock:
            self._hold_reason = what

    def _after_safety_stop(self, ctl: RTDEControl) -> None:
        """The stop is cleared: restart the control script if the stop ended it, re-arm."""
        if not ctl.isProgramRunning() and not ctl.reuploadScript():
            return  # try again next period
        self._arm(ctl)
        self._log.info("%s: stop cleared: watchdog re-armed, awaiting fresh set-points", self.robot)

    def _reconnect(self, why: str) -> None:
        self._log.warning("%s: link down (%s): reconnecting to %s", self.robot, why, self.cfg.host)
        self._close("link down")
        self._in_freedrive = False
        try:
            self._open()
        except URBackendError as exc:
            self._log.warning("%s: reconnection failed: %s", self.robot, exc)
            return
        self.stats.reconnects += 1
        self._log.info("%s: reconnected: awaiting fresh set-points", self.robot)
