"""The `ur` backend end to end: the REAL ur_rtde 1.6.5 against the UR controller emulator.

No fake stands between the backend and the wire: its receive and control interfaces are
ur_rtde's own, talking RTDE, the dashboard and the script port to `cobotgear urcontroller` (its
own process on a loopback address of its own, tests/support/urcontroller.py), which runs
ur_rtde's control script as the controller does. The test plays the operator through the
emulator's controls (stop buttons, a cable) and ur_rtde's DashboardClient, and watches the arm
through a receive interface of its own.

First the backend alone (URBackend, fed like robot_io's loop feeds it): the stream and the arm's
acceleration, every stop a hold that only a resume ends, a robot found stopped, the control
script re-armed whenever it restarts, free-drive, the tool; then robot_io as a process with
`cobotgear robot`: states and heartbeats through a stop, the resume, the dashboard commands, a
killed robot_io. Every wait is on something observed.

On this shared host a process can stall for 0.1 s; where the behaviour under test does not
depend on them, the configs here give ur_rtde's link timeout and the RTDE watchdog room for
that (the defaults, 0.1 s and 20 Hz, are what tests/test_urcontroller.py and the watchdog test
below exercise).
"""

from __future__ import annotations

import contextlib
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator

import dashboard_client
import numpy as np
import pytest
import rtde_receive
from scipy.spatial.transform import Rotation

from cobotgear import robot as robot_cli
from common import keys
from common.arm_dynamics import ArmDynamics
from common.messages import (
    Heartbeat,
    JointVelocityCommand,
    RobotMode,
    RobotState,
    encode,
)
from common.robot_model import UR10Model
from common.tool import Tool
from services.robot_io.ur import URBackend, URBackendError, URConfig, URRTDEFactory
from tests.support.net import free_endpoint
from tests.support.ur_backend_process import BackendProcess
from tests.support.urcontroller import (
    ROOT,
    Emulator,
    Recorder,
    controller_time_passes,
    free_address,
)
from tests.support.zenoh_client import Client, wait_for

DQ = np.array([0.2, 0.0, 0.0, 0.0, 0.0, 0.0])
LOADED = dict(link_timeout_s=1.0, rtde_watchdog_hz=5.0)  # room for a stalled host (see above)
WATCHDOG = "input_int_register_0@5"  # what the emulator reports of the watchdog LOADED arms


def arm(series: str = "e-series", a_stop: float = 4.0) -> ArmDynamics:
    base = ArmDynamics.ur10_cb3() if series == "cb3" else ArmDynamics.ur10e()
    a = (min(2.5, a_stop),) * 6
    return ArmDynamics(
        base.period_s,
        base.dq_max_rad_s,
        a,
        (a_stop,) * 6,
        base.j_comfort_rad_s3,
        base.j_stop_rad_s3,
        base.lag_s,
        base.q_min_rad,
        base.q_max_rad,
    )


@pytest.fixture
def emu(request):
    e = Emulator(**getattr(request, "param", {}))
    yield e
    e.close()


@contextlib.contextmanager
def watching(host: str) -> Iterator:
    """The test's own receive interface on the emulated controller."""
    rx = rtde_receive.RTDEReceiveInterface(host)
    try:
        yield rx
    finally:
        rx.disconnect()


@contextlib.contextmanager
def dashboard(host: str) -> Iterator:
    db = dashboard_client.DashboardClient(host)
    db.connect()
    try:
        yield db
    finally:
        db.disconnect()


@contextlib.contextmanager
def connected(emu: Emulator, series: str = "e-series", **kw) -> Iterator[URBackend]:
    tool = kw.pop("tool", None)
    a_stop = kw.pop("a_stop", 4.0)
    cfg = URConfig(emu.host, **{**LOADED, **kw})
    backend = URBackend("robot0", cfg, arm(series, a_stop), tool, wake=threading.Event())
    backend.connect()
    try:
        yield backend
    finally:
        backend.disconnect()


class Feeder:
    """Calls send_action every 10 ms, as robot_io's loop does (at least every 20 ms)."""

    def __init__(self, backend: URBackend, dq=DQ, freedrive: bool = False) -> None:
        self.backend, self.dq, self.freedrive = backend, np.asarray(dq, float), freedrive
        self.sent: list[np.ndarray] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            self.sent.append(self.backend.send_action(self.dq, self.freedrive))
            self._stop.wait(0.01)

    def __enter__(self) -> Feeder:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(5)


def obs(backend: URBackend):
    o = backend.get_observation()
    assert o is not None
    return o


def moving(backend: URBackend, dq=DQ, rx=None) -> bool:
    """The backend follows `dq` (and, with `rx`, the test's own receive interface shows it: a
    view that may lag the backend's by a few samples)."""
    o = backend.get_observation()
    if o is None or o.hold is not None or not np.allclose(o.dq_rad_s, dq, atol=1e-9):
        return False
    return rx is None or rx.getActualQd() == list(dq)


def held(backend: URBackend, word: str) -> bool:
    o = backend.get_observation()
    return o is not None and o.hold == word


def at_rest(rx) -> bool:
    return rx.getActualQd() == [0.0] * 6 and rx.getTargetQd() == [0.0] * 6


def stays_still(rx, seconds: float) -> bool:
    """Every controller sample over `seconds` of controller time is at rest (AssertionError
    naming the first that is not)."""
    rec = Recorder(rx)
    controller_time_passes(rx, seconds)
    samples = rec.stop()
    assert len(samples) > 10, samples
    moved = [(t, v) for t, v, _ in samples if v != [0.0] * 6]
    assert not moved, f"{len(moved)} of {len(samples)} samples moving, first {moved[0]}"
    return True


def resumed_and_moving(backend: URBackend, emu: Emulator, armed_before: int, rx=None) -> None:
    assert backend.resume() is None
    wait_for(lambda: moving(backend, rx=rx), 15.0)
    assert emu.state()["watchdog"] == WATCHDOG  # its reply follows every line printed before it
    assert emu.count("watchdog set") > armed_before  # the new script was armed before it moved


# --- the stream ------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("emu", "series", "period"),
    [({"series": "cb3"}, "cb3", 0.008), ({"series": "e-series"}, "e-series", 0.002)],
    indirect=["emu"],
)
def test_speedj_streams_at_the_controller_rate_with_the_arms_own_acceleration(emu, series, period):
    """speedJ's acceleration is the cell's ArmDynamics (1 rad/s² here, not a figure of the
    backend's), and nothing is streamed before the watchdog is armed."""
    dq = np.array([0.3, 0.0, 0.0, 0.0, 0.0, 0.0])
    with watching(emu.host) as rx:
        rec = Recorder(rx)
        with connected(emu, series, a_stop=1.0) as backend, Feeder(backend, dq):
            assert backend.period_s == period and backend.accel_rad_s2 == 1.0
            wait_for(lambda: moving(backend, dq), 15.0)
            controller_time_passes(rx, 0.1)
            calls, t0 = backend.stats.speedj, time.monotonic()
            controller_time_passes(rx, 0.5)
            rate = (backend.stats.speedj - calls) / (time.monotonic() - t0)
        samples = rec.stop()
    t_full = next(t for t, v, _ in samples if v[0] == dq[0])
    ramp = [(t, v[0]) for t, v, _ in samples if 0.0 < v[0] < dq[0] and t < t_full]
    (ta, va), (tb, vb) = ramp[0], ramp[-1]
    assert tb - ta > 0.03 and (vb - va) / (tb - ta) == pytest.approx(1.0, rel=1e-6)
    assert rate <= 1.05 / period  # one speedJ a controller period, never more
    # the watchdog was set (controller time) before the arm began to move
    t_armed = float(emu.wait_line("cmd set_watchdog t=").split("=")[1])
    assert t_armed < ta - va / 1.0  # the ramp's start, from its first sample


def test_reduced_mode_is_normal_motion(emu):
    with connected(emu) as backend, Feeder(backend):
        wait_for(lambda: moving(backend), 15.0)
        emu.send("reduced on")
        wait_for(lambda: obs(backend).safety_mode == "reduced", 5.0)
        with watching(emu.host) as rx:
            controller_time_passes(rx, 0.2)
            assert rx.getActualQd() == DQ.tolist()
        o = obs(backend)
        assert o.hold is None and o.robot_mode == "running" and moving(backend)
        assert backend.stats.reconnects == 0


# --- every stop a hold -----------------------------------------------------------------------------


def _unlock_after_5_s(emu: Emulator, db, rx) -> None:
    controller_time_passes(rx, 5.0)  # the controller refuses an unlock sooner
    db.unlockProtectiveStop()


def _brake_release(emu, db, rx) -> None:
    db.brakeRelease()  # powers the arm on first if need be, as the dashboard does


# Each stop: the operator's command, the backend's hold and the safety mode reported while it
# lasts, and the steps that clear it (each with the hold it leaves, None: the robot is ready).
STOPS = {
    "protective": (
        "protective_stop",
        "robot_protective_stop",
        "protective_stop",
        [(_unlock_after_5_s, None)],
    ),
    "safeguard": (
        "safeguard_stop",
        "safeguard_stop",
        "safeguard_stop",
        [(lambda emu, db, rx: emu.send("safeguard_reset"), None)],
    ),
    "emergency": (
        "emergency_stop",
        "emergency_stop",
        "emergency_stop",
        [(lambda emu, db, rx: emu.send("emergency_release"), "power_off"), (_brake_release, None)],
    ),
    "violation": (
        "violation",
        "violation",
        "violation",
        [(lambda emu, db, rx: db.restartSafety(), "power_off"), (_brake_release, None)],
    ),
    "fault": (
        "fault",
        "fault",
        "fault",
        [(lambda emu, db, rx: db.restartSafety(), "power_off"), (_brake_release, None)],
    ),
    "power_off": ("power_off", "power_off", "normal", [(_brake_release, None)]),
}


@pytest.mark.parametrize("case", list(STOPS))
def test_every_stop_is_a_hold_with_states_flowing_and_only_a_resume_moves_the_arm_again(emu, case):
    stop, hold, safety, steps = STOPS[case]
    with (
        watching(emu.host) as rx,
        dashboard(emu.host) as db,
        connected(emu) as backend,
        Feeder(backend) as feeder,
    ):
        wait_for(lambda: moving(backend, rx=rx), 15.0)
        emu.send(stop)
        wait_for(lambda: held(backend, hold) and obs(backend).safety_mode == safety, 5.0)
        assert backend.resume() is not None  # nothing to resume while stopped
        # held, not reconnected: the samples keep coming, the arm comes to rest
        first = obs(backend).arrival_ns
        wait_for(lambda: at_rest(rx), 10.0)
        controller_time_passes(rx, 0.3)
        assert obs(backend).arrival_ns > first + 0.2e9 and obs(backend).hold == hold
        armed = emu.count("watchdog set")
        for step, then in steps:
            step(emu, db, rx)
            if then is not None:
                wait_for(lambda w=then: held(backend, w), 10.0)
        # cleared: normal and running, but the arm stays still until an operator resumes it,
        # though the set-points keep coming and ask for motion
        wait_for(lambda: held(backend, "awaiting_resume"), 10.0)
        o = obs(backend)
        assert (o.robot_mode, o.safety_mode) == ("running", "normal")
        assert stays_still(rx, 0.5)
        assert not feeder.sent[-1].any()  # what send_action says was sent: zero
        assert backend.stats.reconnects == 0 and backend.stats.resumes == 0
        resumed_and_moving(backend, emu, armed, rx)
        assert backend.stats.resumes == 1 and backend.stats.reconnects == 0


def test_a_program_paused_on_the_pendant_is_held_until_resumed(emu):
    with (
        watching(emu.host) as rx,
        dashboard(emu.host) as db,
        connected(emu) as backend,
        Feeder(backend),
    ):
        wait_for(lambda: moving(backend, rx=rx), 15.0)
        armed = emu.count("watchdog set")
        db.pause()
        wait_for(lambda: held(backend, "awaiting_resume"), 5.0)
        wait_for(lambda: at_rest(rx), 5.0)  # the pause brakes it
        assert stays_still(rx, 0.3)
        resumed_and_moving(backend, emu, armed, rx)


@pytest.mark.parametrize("emu", [{"start_mode": "power_off"}], indirect=True)
def test_a_robot_found_powered_off_is_held_with_its_states_and_moves_after_power_on_and_resume(
    emu,
):
    with dashboard(emu.host) as db, connected(emu) as backend, Feeder(backend):
        wait_for(lambda: held(backend, "power_off"), 5.0)
        assert obs(backend).robot_mode == "power_off"
        assert emu.count("connection script") == 0  # no control script: only the receive side
        db.powerOn()
        wait_for(lambda: held(backend, "idle"), 5.0)
        db.brakeRelease()
        wait_for(lambda: held(backend, "awaiting_resume"), 5.0)
        assert emu.count("connection script") == 0
        resumed_and_moving(backend, emu, 0)
        assert emu.count("program playing rtde_control") == 1


# --- the control script and its watchdog ---------------------------------------------------------


LINK_LOSSES = {
    # the control interface's RTDE connection alone: ur_rtde reconnects by itself (its receive
    # thread, or the command under way) and uploads its control script again, without the
    # watchdog, passing it the command it was sending
    "control interface": ("drop control", 0),
    # every connection, as a controller reboot: the backend reconnects too
    "every connection": ("drop", 1),
}


@pytest.mark.parametrize("loss", list(LINK_LOSSES))
def test_a_lost_link_brakes_the_arm_and_nothing_moves_it_until_resumed_and_rearmed(emu, loss):
    """Whichever reconnects, nothing but zero reaches a script the backend has not armed, and
    the arm moves again only after a resume (again each time ur_rtde's reconnect replaced the
    script after one), with the watchdog armed first. ur_rtde 1.6.5 may
    end the process hosting it in this race (its receive thread, once it has reconnected,
    keeps reconnecting, each time uploading its script again): then the arm must still stop."""
    command, reconnects = LINK_LOSSES[loss]
    with BackendProcess(emu.host) as child:
        with watching(emu.host) as rx:
            wait_for(lambda: child.moving and rx.getActualQd() == DQ.tolist(), 30.0)
            armed = emu.count("watchdog set")
            rec = Recorder(rx)
            emu.send(command)
            wait_for(lambda: not child.alive or child.hold == "awaiting_resume", 30.0)
            if not reconnects:  # the test's own link stayed up: the whole stop is recorded
                wait_for(lambda: at_rest(rx), 10.0)
                controller_time_passes(rx, 0.3)
                samples = rec.stop()
                # The one command ur_rtde may pass on inside its reconnect can start the arm
                # for a period or two: braked at once, never more than three periods' worth.
                t_still = min(t for t, v, _ in samples if v == [0.0] * 6)
                assert max(v[0] for t, v, _ in samples if t > t_still) <= 4.0 * 0.006
        with watching(emu.host) as rx:  # a new one: `drop` resets the test's link too
            wait_for(lambda: at_rest(rx), 10.0)
            assert stays_still(rx, 0.5)
            if child.alive:
                if reconnects:  # the backend's own link went too: it reconnects, then holds
                    # (the program's end can put it on hold before it sees the link gone)
                    wait_for(
                        lambda: (
                            not child.alive
                            or (
                                int(child.last["reconnects"]) >= 1
                                and child.hold == "awaiting_resume"
                            )
                        ),
                        30.0,
                    )
                    assert not child.alive or int(child.last["reconnects"]) >= 1
                    assert stays_still(rx, 0.3)  # reconnected, and held
                else:  # its link stayed: it armed nothing while held, whatever ur_rtde did
                    assert child.last["reconnects"] == "0" and emu.count("watchdog set") == armed
                resumed_until_moving(child, 30.0)
            if child.alive:
                assert "resume ok" in child.lines
                # state() first: its reply follows every line the emulator printed before it
                watchdog = emu.state()["watchdog"]
                assert emu.count("watchdog set") > armed  # armed again before it moved
                if watchdog != WATCHDOG:
                    # ur_rtde's receive thread reconnected again since, and its script, which
                    # none arms, replaced ours: the backend must have stopped following it
                    wait_for(lambda: not child.alive or child.hold != "none", 1.0)
            else:  # ur_rtde's race, not the backend's: the arm stopped regardless
                print(f"{loss}: the backend's process ended ({child.proc.returncode})")
                wait_for(lambda: at_rest(rx), 10.0)
                assert stays_still(rx, 0.5)


def resumed_until_moving(child: BackendProcess, timeout_s: float) -> None:
    """Resume, as an operator would again each time the arm is held anew: ur_rtde 1.6.5's
    receive thread can keep reconnecting after a lost control link, and each of its uploads
    replaces the armed script, which the backend answers with a hold of its own."""
    deadline, sent = time.monotonic() + timeout_s, -1.0
    while child.alive and not child.moving:
        now = time.monotonic()
        assert now < deadline, f"not following within {timeout_s} s: {child.lines[-10:]}"
        if child.hold == "awaiting_resume" and now - sent > 0.5:
            with contextlib.suppress(OSError):
                child.send("resume")
            sent = now
        time.sleep(0.005)


def test_the_watchdog_is_armed_at_its_configured_rate_before_anything_moves(emu):
    with connected(emu, rtde_watchdog_hz=8.0) as backend:
        assert emu.state()["watchdog"] == "input_int_register_0@8"  # armed by connect
        with Feeder(backend):
            wait_for(lambda: moving(backend), 15.0)
        assert emu.count("watchdog set") == 1


# --- free-drive ------------------------------------------------------------------------------------


def test_free_drive_is_entered_only_at_a_standstill_braked_by_streaming_never_by_speedstop(emu):
    """From 0.3 rad/s at 1 rad/s² the arm needs 0.3 s to stop, three times the watchdog's
    period (here 10 Hz): a blocking speedStop would have let it end the script."""
    dq = np.array([0.3, 0.0, 0.0, 0.0, 0.0, 0.0])
    cfg = dict(a_stop=1.0, rtde_watchdog_hz=10.0)
    with watching(emu.host) as rx, connected(emu, **cfg) as backend:
        with Feeder(backend, dq):
            wait_for(lambda: moving(backend, dq, rx), 15.0)
        rec = Recorder(rx)  # (stopped once in free-drive: its polling competes for the GIL)
        with Feeder(backend, dq, freedrive=True):
            wait_for(lambda: held(backend, "entering_freedrive"), 5.0)
            wait_for(lambda: obs(backend).freedrive, 10.0)
            samples = rec.stop()
            assert emu.state()["freedrive"] == "true" and obs(backend).hold is None
            expired = emu.count("watchdog expired")  # (leaving it: robot_io's test below)
    # braked at the arm's 1 rad/s², then still for standstill_s before teach mode
    braking = [(t, v[0]) for t, v, _ in samples if 0.0 < v[0] < dq[0]]  # the only ramp here
    (ta, va), (tb, vb) = braking[0], braking[-1]
    assert tb - ta > 0.1 and (va - vb) / (tb - ta) == pytest.approx(1.0, rel=1e-6)
    t_still = min(t for t, v, _ in samples if t > tb and v == [0.0] * 6)
    t_teach = float(emu.wait_line("cmd teach_mode t=").split("=")[1])
    assert t_teach >= t_still + URConfig("x").standstill_s - 0.0021
    assert emu.count("cmd teach_mode") == 1
    assert emu.count("cmd speed_stop") == 0 and expired == 0
    assert emu.count("runtime error") == 0  # the controller found the arm at a standstill


def test_a_refused_teach_mode_is_never_reported_as_free_drive(emu):
    """A backend set to take a braking arm as stopped (0.5 rad/s, at once) asks teach mode of a
    moving arm; the controller refuses it (a runtime error ends the script): never free-drive."""
    dq = np.array([0.3, 0.0, 0.0, 0.0, 0.0, 0.0])
    with connected(emu, standstill_rad_s=0.1, standstill_s=0.0, a_stop=1.0) as backend:
        with Feeder(backend, dq):
            wait_for(lambda: moving(backend, dq), 15.0)
        seen: list[tuple[str | None, bool]] = []
        with Feeder(backend, dq, freedrive=True):
            deadline = time.monotonic() + 3.0
            while time.monotonic() < deadline and obs(backend).hold != "awaiting_resume":
                seen.append((obs(backend).hold, obs(backend).freedrive))
                time.sleep(0.001)
        assert "the arm is moving" in emu.wait_line("runtime error")
        assert not any(fd for _, fd in seen)
        assert obs(backend).hold == "awaiting_resume" and emu.state()["freedrive"] == "false"


# --- the tool --------------------------------------------------------------------------------------

TOOL = Tool(
    payload_kg=1.2, payload_cog_m=(0.0, 0.01, 0.06), tcp_offset=(0.0, 0.0, 0.15, 0.0, 0.0, 0.5)
)


def test_the_tools_payload_and_tcp_are_set_when_the_script_starts_and_checked(emu):
    with watching(emu.host) as rx:
        with connected(emu, tool=TOOL) as backend, Feeder(backend):
            wait_for(lambda: moving(backend), 15.0)
            assert rx.getPayload() == pytest.approx(1.2)
            assert rx.getPayloadCog() == pytest.approx([0.0, 0.01, 0.06])
            assert emu.count("cmd set_payload") == 1 and emu.count("cmd set_tcp") == 1
        # On an e-Series a centre of gravity of zeros leaves the controller's as it was
        # (URScript 5.x set_payload), so a tool whose CoG is the flange's is not what it reports:
        # held, with the two named in the log.
        bare = Tool(payload_kg=1.2, tcp_offset=TOOL.tcp_offset)
        with connected(emu, tool=bare) as backend, Feeder(backend):
            wait_for(lambda: held(backend, "tool_mismatch"), 15.0)
            assert stays_still(rx, 0.3)


# --- refusals at connect ---------------------------------------------------------------------------


@pytest.mark.parametrize("emu", [{"series": "cb3"}], indirect=True)
def test_freedrive_mode_on_a_cb3_is_refused_at_connect(emu):
    backend = URBackend("robot0", URConfig(emu.host, freedrive_call="freedrive_mode"))
    with pytest.raises(URBackendError) as err:
        backend.connect()
    assert str(err.value) == (
        'robot0: freedrive_call = "freedrive_mode" needs an e-Series controller (PolyScope '
        '5.10+), this one is a CB3: set freedrive_call = "teach_mode"'
    )


def test_an_address_where_no_controller_listens_is_refused_with_a_clear_message():
    host = free_address()  # nothing listens on its port 30004
    backend = URBackend("robot0", URConfig(host), factory=URRTDEFactory(probe_timeout_s=0.2))
    with pytest.raises(URBackendError) as err:
        backend.connect()
    assert str(err.value) == (
        f"robot0: cannot open RTDE to {host} ({host}:30004 not reachable ([Errno 111] "
        f"Connection refused)); is the robot on and the address right?"
    )


# --- robot_io as a process, and `cobotgear robot` ------------------------------------------------

ROBOT = "robot0"


class Supervisor(threading.Thread):
    """Stands for the supervisor and the controller: RobotMode every 10 ms (mode, d_ro, hand as
    set) and the command `dq` every 4 ms, well inside robot_io's freshness limits."""

    def __init__(self, client: Client, dq=DQ) -> None:
        super().__init__(daemon=True)
        self.client, self.dq = client, tuple(float(x) for x in dq)
        self.mode, self.d_ro, self.hand = "position", None, None
        self._halt = threading.Event()

    def run(self) -> None:
        n = 0
        while not self._halt.wait(0.004):
            mode = self.mode
            dq = (0.0,) * 6 if mode in ("freedrive", "protective_stop") else self.dq
            if n % 3 == 0:
                m = RobotMode(ROBOT, mode, self.d_ro, self.hand, seq=self.client.seq())
                self.client.put(keys.robot_mode("cell0", ROBOT), encode(m))
            cmd = JointVelocityCommand(ROBOT, dq, mode, seq=self.client.seq())
            self.client.put(keys.joint_velocity_cmd("cell0", ROBOT), encode(cmd))
            n += 1

    def stop(self) -> None:
        self._halt.set()
        self.join(5)


@contextlib.contextmanager
def robot_io_cell(tmp_path, emu: Emulator, watchdog_hz: float = 5.0, arm_a_stop: float = 4.0):
    """robot_io for a UR at the emulator, as a process, and the test's client: (client,
    states, heartbeats, robot_io's process, the cell file, the endpoint)."""
    cell_file = tmp_path / "cell.toml"
    a = min(2.5, arm_a_stop)
    cell_file.write_text(
        f'[cell]\nid = "cell0"\nhands = ["hand0"]\n\n[[robot]]\nname = "{ROBOT}"\n'
        f'backend = "ur"\nhost = "{emu.host}"\n\n[robot.ur]\nlink_timeout_s = 1.0\n'
        f"rtde_watchdog_hz = {watchdog_hz}\n\n[control.arm]\n"
        f"a_comfort_rad_s2 = [{a}, {a}, {a}, {a}, {a}, {a}]\n"
        f"a_stop_rad_s2 = [{arm_a_stop}, {arm_a_stop}, {arm_a_stop}, {arm_a_stop}, "
        f"{arm_a_stop}, {arm_a_stop}]\n"
    )
    endpoint = free_endpoint()
    log = (tmp_path / "robot_io.log").open("w")
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.robot_io", "--cell", str(cell_file), "--listen", endpoint],
        cwd=ROOT,
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    client = Client(endpoint)
    try:
        states = client.record(RobotState, keys.robot_state("cell0", ROBOT))
        beats = client.record(Heartbeat, keys.health("cell0", "robot_io", ROBOT))
        wait_for(lambda: beats, 60.0)
        yield client, states, beats, proc, cell_file, endpoint
    finally:
        client.close()
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            proc.wait(30)
        log.close()


def cobotgear_robot(command: str, cell_file, endpoint: str, *extra: str):
    return subprocess.run(
        [
            sys.executable,
            "-m",
            "cobotgear.cli",
            "robot",
            command,
            ROBOT,
            "--cell",
            str(cell_file),
            "--connect",
            endpoint,
            "--timeout",
            "10",
            *extra,
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )


def status(beats) -> str:
    return beats[-1].msg.status


def test_robot_io_holds_a_safeguard_stop_with_states_flowing_and_moves_only_on_a_resume(
    emu, tmp_path
):
    with robot_io_cell(tmp_path, emu) as (client, states, beats, proc, cell_file, endpoint):
        sup = Supervisor(client)
        sup.start()
        try:
            wait_for(lambda: states and states[-1].msg.dq[0] == pytest.approx(0.2), 30.0)
            s = states[-1].msg
            assert (s.robot_mode, s.safety_mode) == ("running", "normal")
            kin = UR10Model().kinematics(np.array(s.q), np.zeros(6))
            q = Rotation.from_quat([*s.tcp_q[1:], s.tcp_q[0]])
            assert np.allclose(q.as_matrix(), kin.R_cell_tcp, atol=1e-6)  # the flange, cell frame
            emu.send("safeguard_stop")
            wait_for(lambda: status(beats) == "safeguard_stop", 5.0)
            # held, and everything keeps flowing: states (with the stop), heartbeats (naming it)
            n_states, n_beats = len(states), len(beats)
            with watching(emu.host) as rx:
                controller_time_passes(rx, 0.5)
            assert len(states) - n_states > 100 and len(beats) - n_beats > 10
            assert states[-1].msg.safety_mode == "safeguard_stop"
            # (a joint sample more than 50 ms late on this shared host is robot_io's own stop)
            held_beats = [b.msg.status for b in beats[n_beats:]]
            assert set(held_beats) <= {"safeguard_stop", "stale_observation"}
            assert held_beats.count("safeguard_stop") >= 0.9 * len(held_beats)
            emu.send("safeguard_reset")
            wait_for(lambda: status(beats) == "awaiting_resume", 5.0)
            with watching(emu.host) as rx:
                wait_for(lambda: at_rest(rx), 5.0)
                assert stays_still(rx, 0.5)  # normal again, commands flowing: still held
            # refused while the supervisor's mode allows no motion, and from an operator that
            # robot_io does not know; neither moves the arm
            sup.mode = "protective_stop"
            refused = cobotgear_robot("resume", cell_file, endpoint)
            assert refused.returncode == 1 and "which allows no motion" in refused.stderr
            sup.mode = "position"
            stranger = cobotgear_robot("resume", cell_file, endpoint, "--operator", "intruder")
            assert stranger.returncode == 1, stranger.stderr
            assert status(beats) == "awaiting_resume"
            done = cobotgear_robot("resume", cell_file, endpoint, "--reason", "curtain clear")
            assert done.returncode == 0, done.stderr
            wait_for(lambda: states[-1].msg.dq[0] == pytest.approx(0.2), 10.0)
            assert status(beats) == "running" and proc.poll() is None
        finally:
            sup.stop()
    text = (tmp_path / "robot_io.log").read_text()
    assert "resume by intruder refused: operator 'intruder' may not resume robot0" in text
    assert "resumed by operator (curtain clear)" in text
    assert "reconnecting" not in text


@pytest.mark.parametrize("emu", [{"start_mode": "power_off"}], indirect=True)
def test_the_dashboard_commands_are_refused_when_unsafe_and_done_otherwise(emu, tmp_path):
    with robot_io_cell(tmp_path, emu) as (client, states, beats, proc, cell_file, endpoint):
        sup = Supervisor(client)
        sup.start()
        try:
            # found powered off: robot_io runs, holds, and says so
            wait_for(lambda: states and status(beats) == "power_off", 30.0)
            assert states[-1].msg.robot_mode == "power_off" and proc.poll() is None
            sup.d_ro, sup.hand = 0.05, "hand0"  # a hand at the arm
            r = cobotgear_robot("brake-release", cell_file, endpoint)
            assert r.returncode == 1 and "hand0 is 0.05 m from robot0" in r.stderr
            r = cobotgear_robot("unlock-protective-stop", cell_file, endpoint)
            assert r.returncode == 1 and "not in a protective stop" in r.stderr
            r = cobotgear_robot("power-on", cell_file, endpoint)  # the brakes stay on
            assert r.returncode == 0, r.stderr
            wait_for(lambda: status(beats) == "idle", 10.0)
            r = cobotgear_robot("power-on", cell_file, endpoint)
            assert r.returncode == 1 and "already powered on (robot mode idle)" in r.stderr
            r = cobotgear_robot("brake-release", cell_file, endpoint)
            assert r.returncode == 1 and "hand0 is 0.05 m" in r.stderr
            assert states[-1].msg.robot_mode == "idle"
            sup.d_ro = 0.5
            r = cobotgear_robot("brake-release", cell_file, endpoint)
            assert r.returncode == 0, r.stderr
            wait_for(lambda: status(beats) == "awaiting_resume", 10.0)
            assert cobotgear_robot("resume", cell_file, endpoint).returncode == 0
            wait_for(lambda: states[-1].msg.dq[0] == pytest.approx(0.2), 10.0)
            # a protective stop: the robot itself refuses an unlock within 5 s (passed on)...
            emu.send("protective_stop")
            wait_for(lambda: status(beats) == "robot_protective_stop", 5.0)
            refused = robot_cli._dashboard(emu.host, "unlock-protective-stop")
            assert refused is not None and "Cannot unlock protective stop until 5s" in refused
            # ... and we refuse it while a hand is near, whatever the time
            sup.d_ro = 0.1
            with watching(emu.host) as rx:
                controller_time_passes(rx, 5.0)
            r = cobotgear_robot("unlock-protective-stop", cell_file, endpoint)
            assert r.returncode == 1 and "hand0 is 0.10 m" in r.stderr
            assert states[-1].msg.safety_mode == "protective_stop"
            sup.d_ro = None  # no hand known
            r = cobotgear_robot("unlock-protective-stop", cell_file, endpoint)
            assert r.returncode == 0, r.stderr
            wait_for(lambda: status(beats) == "awaiting_resume", 10.0)
        finally:
            sup.stop()


def test_a_killed_robot_io_trips_the_rtde_watchdog_and_the_arm_stops(emu, tmp_path):
    with (
        robot_io_cell(tmp_path, emu) as (client, _states, *_rest),
        watching(emu.host) as rx,
    ):
        proc = _rest[1]
        sup = Supervisor(client)
        sup.start()
        try:
            wait_for(lambda: rx.getActualQd()[0] > 0.1, 30.0)
            assert emu.state()["watchdog"] == WATCHDOG  # 5 Hz: room for this host's stalls
            proc.kill()  # no final word, no braking: only the controller's watchdog is left
            silent_s = float(emu.wait_line("watchdog expired").split()[-1])
            assert 0.2 < silent_s <= 0.2 + 0.0021
            wait_for(lambda: at_rest(rx), 5.0)
            assert emu.state()["runtime_state"] == "STOPPED"
        finally:
            sup.stop()


def test_robot_io_reports_free_drive_only_once_the_arm_is_in_teach_mode(emu, tmp_path):
    with robot_io_cell(tmp_path, emu, arm_a_stop=1.0) as (client, states, beats, *_):
        sup = Supervisor(client)
        sup.start()
        try:
            wait_for(lambda: states and states[-1].msg.dq[0] == pytest.approx(0.2), 30.0)
            n = len(states)
            sup.mode = "freedrive"
            wait_for(lambda: states[-1].msg.robot_mode == "freedrive", 10.0)
            assert emu.state()["freedrive"] == "true"
            wait_for(lambda: status(beats) == "freedrive", 5.0)
            after = [s.msg for s in states[n:]]
            first = next(i for i, m in enumerate(after) if m.robot_mode == "freedrive")
            # braking (0.2 rad/s at 1 rad/s²: 0.2 s) said so, then free-drive at a standstill
            assert any(abs(m.dq[0]) > 0.0 for m in after[:first])
            assert all(m.robot_mode == "running" for m in after[:first])
            assert all(m.dq == (0.0,) * 6 for m in after[first:])
            assert "entering_freedrive" in {b.msg.status for b in beats}
            sup.mode = "position"
            wait_for(lambda: states[-1].msg.dq[0] == pytest.approx(0.2), 10.0)
            assert states[-1].msg.robot_mode == "running"
            assert emu.count("cmd speed_stop") == 0 and emu.count("watchdog expired") == 0
        finally:
            sup.stop()
