"""The UR controller emulator (cobotgear/urcontroller) driven by the REAL ur_rtde.

Each test starts the emulator as its own process on a loopback address 127.0.0.x of its own
(ur_rtde's constructors hold the GIL while they wait for the controller, and UR's ports are
fixed), and talks to it only through ur_rtde's RTDEControlInterface, RTDEReceiveInterface and
DashboardClient, and through the emulator's operator commands (a stop button, a cable). Every
wait is on something observed: an RTDE value, a reply, a line the emulator printed.
"""

from __future__ import annotations

import contextlib
import math
import signal
import subprocess
import sys
import textwrap
import time

import dashboard_client
import numpy as np
import pytest
import rtde_control
import rtde_receive

from common.robot_model import UR10Model
from tests.support.urcontroller import (
    Emulator,
    Recorder,
    controller_time_passes,
    moving_at,
)
from tests.support.zenoh_client import wait_for

HOME = [0.0, -1.57, 1.57, -1.57, -1.57, 0.0]
RUNNING, POWER_OFF, IDLE = 7, 3, 5  # robot_mode
NORMAL, PROTECTIVE_STOP, SAFEGUARD_STOP = 1, 3, 5  # safety_mode
STOPPED, PLAYING, PAUSED = 1, 2, 4  # runtime_state
SAFEGUARD_STOPPED_BIT = 1 << 4


@pytest.fixture
def emu(request):
    e = Emulator(**getattr(request, "param", {}))
    yield e
    e.close()


@contextlib.contextmanager
def interfaces(host: str):
    """ur_rtde's receive and control interfaces on `host`, disconnected at the end."""
    rx = rtde_receive.RTDEReceiveInterface(host)
    try:
        ctl = rtde_control.RTDEControlInterface(host)
        try:
            yield rx, ctl
        finally:
            with contextlib.suppress(RuntimeError):
                ctl.stopScript()
            ctl.disconnect()
    finally:
        rx.disconnect()


# --- connecting, and what RTDE reports ---


def test_ur_rtde_connects_and_the_receive_interface_reports_the_arm(emu):
    with interfaces(emu.host) as (rx, ctl):
        # the control interface asked the dashboard what ur_rtde asks, uploaded its script, and the
        # emulator recognised it and runs it
        emu.wait_line("program playing rtde_control")
        for q in ("PolyscopeVersion", "get serial number", "is in remote control"):
            assert any(line.startswith(f"dashboard '{q}'") for line in emu.lines)
        assert ctl.isProgramRunning()
        assert (rx.getRobotMode(), rx.getSafetyMode(), rx.getRuntimeState()) == (
            RUNNING,
            NORMAL,
            PLAYING,
        )
        assert rx.getSafetyStatusBits() == 1 and rx.getRobotStatus() == 0b11
        assert rx.getActualQ() == HOME and rx.getTargetQ() == HOME
        assert rx.getActualQd() == [0.0] * 6
        # the TCP pose is UR10e forward kinematics: 6 numbers, the flange above the base
        pose = rx.getActualTCPPose()
        assert len(pose) == 6 and all(math.isfinite(x) for x in pose)
        assert ctl.getForwardKinematics() == pytest.approx(pose, abs=1e-9)


def test_an_e_series_not_in_remote_control_is_refused_by_ur_rtde(emu):
    emu.send("remote off")
    with pytest.raises(RuntimeError, match="Please enable remote control on the robot"):
        rtde_control.RTDEControlInterface(emu.host)
    assert emu.count("connection script") == 0  # nothing was uploaded


@pytest.mark.parametrize("emu", [{"series": "cb3"}], indirect=True)
def test_the_tcp_pose_is_the_ur10s_forward_kinematics(emu):
    """A CB3 UR10's TCP pose equals the project's own UR10 model (its URDF), whose base_link is
    the controller's base frame turned by π about z."""
    with interfaces(emu.host) as (rx, ctl):
        assert ctl.setTcp([0.0, 0.0, 0.1, 0.0, 0.0, 0.0])
        assert ctl.speedJ([0.3, -0.2, 0.25, 0.1, 0.0, 0.2], 2.0, 0.008)
        wait_for(lambda: abs(rx.getActualQ()[0]) > 0.2, 10.0)
        assert ctl.speedStop(10.0)
        q = np.array(rx.getActualQ())
        pose = rx.getActualTCPPose()
    kin = UR10Model().kinematics(q, np.zeros(6))
    p_tcp_urdf = kin.p_cell_tcp + 0.1 * kin.R_cell_tcp[:, 2]  # the offset along the flange's z
    rz_pi = np.diag([-1.0, -1.0, 1.0])
    assert pose[:3] == pytest.approx((rz_pi @ p_tcp_urdf).tolist(), abs=1e-6)


# --- speedJ and speedStop ---


def test_speedj_reaches_the_commanded_velocity_after_the_ramp_and_moves_at_it(emu):
    period = 0.002
    qd = [0.3, -0.15, 0.0, 0.0, 0.0, 0.1]
    a = 1.5
    with interfaces(emu.host) as (rx, ctl):
        rec = Recorder(rx)
        assert ctl.speedJ(qd, a, period)  # once: the script's speed thread holds the target
        wait_for(lambda: moving_at(rx, qd), 10.0)
        controller_time_passes(rx, 0.2)
        samples = rec.stop()
        assert ctl.speedStop(10.0)
    # the receive interface may skip packages: every figure comes from samples it did get
    ramp = [(t, v) for t, v, _ in samples if 0.0 < v[0] < qd[0]]
    (t0, v0), (t1, v1) = ramp[0], ramp[-1]
    assert t1 - t0 > 0.05
    # the leading joint (base, 0.3 rad/s) ramps at a; the others arrive with it (linear in joint
    # space), so the ramp takes 0.3 / 1.5 = 0.2 s
    assert (v1[0] - v0[0]) / (t1 - t0) == pytest.approx(a, rel=1e-6)
    for _, v in ramp:
        assert v == pytest.approx([v[0] / qd[0] * x for x in qd], abs=1e-9)
    t_start = t0 - v0[0] / a
    at_speed = [(t, q) for t, v, q in samples if v == pytest.approx(qd, abs=1e-12)]
    assert at_speed[0][0] >= t_start + qd[0] / a - 1e-9 > t1
    # after the ramp the joints move at the commanded velocity
    (ta, qa), (tb, qb) = at_speed[0], at_speed[-1]
    assert tb - ta > 0.1
    assert [(y - x) / (tb - ta) for x, y in zip(qa, qb)] == pytest.approx(qd, abs=1e-6)


def test_a_speedj_target_holds_for_its_time_argument(emu):
    """The control script's speed thread runs speedj(target, a, t): a new target is taken only
    when the call under way has returned, t after it began."""
    with interfaces(emu.host) as (rx, ctl):
        rec = Recorder(rx)
        assert ctl.speedJ([0.1, 0, 0, 0, 0, 0], 1.0, 0.5)
        # in a later period (within one, the registers keep only the last), the first call on
        wait_for(lambda: rx.getActualQd()[0] > 0.0, 10.0)
        assert ctl.speedJ([0.2, 0, 0, 0, 0, 0], 1.0, 0.5)
        wait_for(lambda: moving_at(rx, [0.2, 0, 0, 0, 0, 0]), 10.0)
        samples = rec.stop()
        assert ctl.speedStop(10.0)
    # each ramp's start, from any sample on it (1 rad/s²; the receive interface may skip some)
    t1, v1 = next((t, v[0]) for t, v, _ in samples if 0.0 < v[0] < 0.1)
    t2, v2 = next((t, v[0]) for t, v, _ in samples if 0.1 < v[0] < 0.2)
    assert (t2 - (v2 - 0.1) / 1.0) - (t1 - v1 / 1.0) == pytest.approx(0.5, abs=0.0021)


def test_speedstop_returns_only_once_stopped_and_brakes_at_its_deceleration(emu):
    v, a = 0.2, 4.0
    with interfaces(emu.host) as (rx, ctl):
        assert ctl.speedJ([v, 0, 0, 0, 0, 0], 2.0, 0.002)
        wait_for(lambda: moving_at(rx, [v, 0, 0, 0, 0, 0]), 10.0)
        rec = Recorder(rx)
        assert ctl.speedStop(a)
        assert emu.state()["qd"] == ",".join(["0.000000"] * 6)  # at rest as it returns
        wait_for(lambda: rx.getActualQd() == [0.0] * 6, 5.0)
        samples = rec.stop()
    # in controller time, speedStop took the whole stop: v / a, and the joints' lag (2 periods)
    t_cmd = float(emu.wait_line("cmd speed_stop t=").split("=")[1])
    t_done = float(emu.wait_line("cmd speed_stop done").split("=")[1])
    assert t_done - t_cmd == pytest.approx(v / a + 2 * 0.002, abs=0.0021)
    braking = [(t, qd[0]) for t, qd, _ in samples if 0.0 < qd[0] < v]
    # the base decelerated at 4 rad/s² (from any two samples: the receive interface may skip some)
    (t0, v0), (t1, v1) = braking[0], braking[-1]
    assert t1 - t0 > 0.02
    assert (v0 - v1) / (t1 - t0) == pytest.approx(a, rel=1e-6)
    # and took v / a = 50 ms of controller time, from the last sample at speed to the first at rest
    t_fast = max(t for t, qd, _ in samples if qd[0] == v and t < t0)
    t_still = min(t for t, qd, _ in samples if qd[0] == 0.0 and t > t1)
    assert t_fast < t_still - v / a + 1e-9


# --- the watchdog ---


def test_the_watchdog_ends_the_script_when_the_client_stalls(emu):
    with interfaces(emu.host) as (rx, ctl):
        assert ctl.setWatchdog(20.0)
        emu.wait_line("watchdog set input_int_register_0 20 stop")
        assert ctl.speedJ([0.1, 0, 0, 0, 0, 0], 1.0, 0.002)
        for _ in range(10):  # a client that keeps the watchdog fed…
            assert ctl.kickWatchdog()
            time.sleep(0.004)
        assert rx.getRuntimeState() == PLAYING
        # …then stalls: no RTDE input for more than 1/20 s ends the control script
        wait_for(lambda: rx.getRuntimeState() == STOPPED, 5.0)
        silent_s = float(emu.wait_line("watchdog expired").split()[-1])
        assert 0.05 < silent_s <= 0.05 + 0.0021
        wait_for(lambda: rx.getActualQd() == [0.0] * 6, 5.0)  # and the arm is stopped
        assert not ctl.speedJ([0.1, 0, 0, 0, 0, 0], 1.0, 0.002)
        assert not ctl.isProgramRunning()


def test_a_speedstop_longer_than_the_watchdog_period_ends_the_script_and_teachmode_is_refused(emu):
    """speedStop blocks until the arm is still; from 0.2 rad/s at 4 rad/s² that is 50 ms plus the
    lag, during which the client writes nothing, so a 20 Hz watchdog ends the script mid-stop."""
    with interfaces(emu.host) as (rx, ctl):
        assert ctl.speedJ([0.2, 0, 0, 0, 0, 0], 2.0, 0.002)
        wait_for(lambda: moving_at(rx, [0.2, 0, 0, 0, 0, 0]), 10.0)
        assert ctl.setWatchdog(20.0)  # armed at speed, then the stop at once
        assert not ctl.speedStop(4.0)  # the script ended before the stop did
        emu.wait_line("watchdog expired")
        wait_for(lambda: rx.getRuntimeState() == STOPPED, 5.0)
        assert not ctl.teachMode()
        assert emu.state()["freedrive"] == "false"


# --- free-drive ---


def test_teachmode_is_refused_while_moving_and_accepted_at_standstill(emu):
    with interfaces(emu.host) as (rx, ctl):
        assert ctl.speedJ([0.2, 0, 0, 0, 0, 0], 2.0, 0.002)
        wait_for(lambda: rx.getActualQd()[0] > 0.1, 10.0)
        assert not ctl.teachMode()  # a runtime error stops the script
        assert "the arm is moving" in emu.wait_line("runtime error")
        wait_for(lambda: rx.getActualQd() == [0.0] * 6, 5.0)
        assert ctl.reuploadScript()
        wait_for(ctl.isProgramRunning, 5.0)
        assert ctl.speedJ([0.2, 0, 0, 0, 0, 0], 2.0, 0.002)
        wait_for(lambda: rx.getActualQd()[0] > 0.1, 10.0)
        assert ctl.speedStop(10.0)
        assert ctl.teachMode()
        assert emu.state()["freedrive"] == "true"
        assert ctl.endTeachMode()
        assert emu.state()["freedrive"] == "false"
        assert ctl.isProgramRunning()


# --- safety stops ---


def test_a_safeguard_stop_refuses_speedj_and_motion_resumes_only_on_play(emu):
    qd = [0.2, 0, 0, 0, 0, 0]
    with interfaces(emu.host) as (rx, ctl):
        db = dashboard_client.DashboardClient(emu.host)
        db.connect()
        assert ctl.speedJ(qd, 2.0, 0.002)
        wait_for(lambda: moving_at(rx, qd), 10.0)
        emu.send("safeguard_stop")
        wait_for(lambda: rx.getSafetyMode() == SAFEGUARD_STOP, 5.0)
        assert rx.getRobotMode() == RUNNING  # a category 2 stop: the power stays on
        assert rx.getSafetyStatusBits() & SAFEGUARD_STOPPED_BIT
        assert rx.getRuntimeState() == PAUSED
        wait_for(lambda: rx.getActualQd() == [0.0] * 6, 5.0)
        assert not ctl.speedJ(qd, 2.0, 0.002)
        assert db.safetystatus() == "Safetystatus: SAFEGUARD_STOP"
        # the stop is reset: the safety mode is normal again, but the program stays paused and
        # the arm still (checked over 0.3 s of controller time, every sample)
        emu.send("safeguard_reset")
        wait_for(lambda: rx.getSafetyMode() == NORMAL, 5.0)
        rec = Recorder(rx)
        controller_time_passes(rx, 0.3)
        assert all(v == [0.0] * 6 for _, v, _ in rec.stop())
        assert rx.getRuntimeState() == PAUSED
        assert not ctl.speedJ(qd, 2.0, 0.002)
        assert "PAUSED" in db.programState()
        # play resumes the program, and with it the motion it was making
        db.play()
        wait_for(lambda: rx.getRuntimeState() == PLAYING, 5.0)
        wait_for(lambda: moving_at(rx, qd), 10.0)
        assert ctl.speedStop(10.0)
        db.disconnect()


def test_a_protective_stop_is_unlocked_through_the_dashboard_not_before_5_s(emu):
    with interfaces(emu.host) as (rx, ctl):
        db = dashboard_client.DashboardClient(emu.host)
        db.connect()
        emu.send("protective_stop")
        # the controller's own time of the stop and of the unlock, from its reports
        t_stop = float(emu.wait_line("safety PROTECTIVE_STOP").split("t=")[-1])
        wait_for(rx.isProtectiveStopped, 5.0)
        assert rx.getSafetyMode() == PROTECTIVE_STOP and rx.getRuntimeState() == PAUSED
        # ur_rtde's control interface refuses a command from its own stream's view of the
        # program, which can lag the receive interface's on a loaded host (it accepted one
        # there): once it too sees the program paused, it refuses
        wait_for(lambda: not ctl.isProgramRunning(), 5.0)
        assert not ctl.speedJ([0.1, 0, 0, 0, 0, 0], 1.0, 0.002)
        refused = 0
        while True:
            try:
                db.unlockProtectiveStop()
                break
            except RuntimeError as exc:  # ur_rtde raises on any other reply
                assert "Cannot unlock protective stop until 5s after occurrence" in str(exc)
                refused += 1
                time.sleep(0.05)
        t_unlock = float(emu.wait_line("safety NORMAL").split("t=")[-1])
        assert refused > 0 and 5.0 <= round(t_unlock - t_stop, 6) <= 6.0
        wait_for(lambda: rx.getSafetyMode() == NORMAL, 5.0)
        assert rx.getTimestamp() >= t_stop + 5.0  # the stream says so no sooner
        assert not rx.isProtectiveStopped()
        assert rx.getRuntimeState() == PAUSED  # unlocked, not resumed
        db.play()
        wait_for(ctl.isProgramRunning, 5.0)
        assert ctl.speedJ([0.1, 0, 0, 0, 0, 0], 1.0, 0.002)
        wait_for(lambda: rx.getActualQd()[0] > 0.05, 10.0)
        assert ctl.speedStop(10.0)
        db.disconnect()


def test_an_emergency_stop_brakes_then_powers_off_and_a_fault_needs_restart_safety(emu):
    qd = [0.3, 0, 0, 0, 0, 0]
    with interfaces(emu.host) as (rx, ctl):
        db = dashboard_client.DashboardClient(emu.host)
        db.connect()
        # reduced mode is reported and motion goes on
        emu.send("reduced on")
        wait_for(lambda: rx.getSafetyMode() == 2, 5.0)
        assert rx.getSafetyStatusBits() == 1 << 1
        assert ctl.speedJ(qd, 3.0, 0.002)
        wait_for(lambda: moving_at(rx, qd), 10.0)
        emu.send("reduced off")
        # an emergency stop: a category 1 stop, braked, then the power cut; the program stopped
        emu.send("emergency_stop")
        wait_for(lambda: rx.getSafetyMode() == 7, 5.0)  # ROBOT_EMERGENCY_STOP
        assert rx.isEmergencyStopped() and rx.getRuntimeState() == STOPPED
        wait_for(lambda: rx.getRobotMode() == POWER_OFF, 5.0)
        assert rx.getActualQd() == [0.0] * 6
        assert not ctl.speedJ(qd, 3.0, 0.002)
        emu.send("emergency_release")  # the button pulled out: the arm stays powered off
        wait_for(lambda: rx.getSafetyMode() == NORMAL, 5.0)
        assert rx.getRobotMode() == POWER_OFF
        db.brakeRelease()  # powers on and releases the brakes
        wait_for(lambda: rx.getRobotMode() == RUNNING, 5.0)
        # a fault: a category 0 stop, the power off at once; only "restart safety" clears it
        emu.send("fault")
        wait_for(lambda: rx.getSafetyMode() == 9, 5.0)
        assert rx.getRobotMode() == POWER_OFF and rx.getSafetyStatusBits() & (1 << 9)
        db.brakeRelease()
        assert db.robotmode() == "Robotmode: POWER_OFF"  # refused while faulted
        db.restartSafety()
        wait_for(lambda: rx.getSafetyMode() == NORMAL, 5.0)
        assert rx.getRobotMode() == POWER_OFF
        db.disconnect()


@pytest.mark.parametrize("emu", [{"start_mode": "power_off"}], indirect=True)
def test_dashboard_power_on_and_brake_release_change_the_reported_modes(emu):
    rx = rtde_receive.RTDEReceiveInterface(emu.host)
    db = dashboard_client.DashboardClient(emu.host)
    try:
        db.connect()
        assert rx.getRobotMode() == POWER_OFF and db.robotmode() == "Robotmode: POWER_OFF"
        assert db.isInRemoteControl()
        assert db.polyscopeVersion() == "5.11.1.108318"
        db.powerOn()
        wait_for(lambda: rx.getRobotMode() == IDLE, 5.0)  # powered, brakes engaged
        assert rx.getRobotStatus() & 1
        db.brakeRelease()
        wait_for(lambda: rx.getRobotMode() == RUNNING, 5.0)
        assert db.robotmode() == "Robotmode: RUNNING"
        assert db.safetymode() == "Safetymode: NORMAL"
        ctl = rtde_control.RTDEControlInterface(emu.host)
        try:
            assert ctl.speedJ([0.1, 0, 0, 0, 0, 0], 1.0, 0.002)
            wait_for(lambda: rx.getActualQd()[0] > 0.05, 10.0)
            db.powerOff()  # category 0: the brakes, the program stopped
            wait_for(lambda: rx.getRobotMode() == POWER_OFF, 5.0)
            assert rx.getRuntimeState() == STOPPED
            wait_for(lambda: rx.getActualQd() == [0.0] * 6, 0.1)  # the joints, after the lag
            assert not ctl.speedJ([0.1, 0, 0, 0, 0, 0], 1.0, 0.002)
        finally:
            ctl.disconnect()
    finally:
        db.disconnect()
        rx.disconnect()


# --- losing the connection, and ur_rtde's reconnect ---

USER_SCRIPT = textwrap.dedent(
    """
    import sys, time
    import rtde_control
    ctl = rtde_control.RTDEControlInterface(sys.argv[1])
    ctl.setWatchdog(20.0)
    print("streaming", flush=True)
    while True:
        ctl.speedJ([0.1, 0, 0, 0, 0, 0], 1.0, 0.002)
        ctl.kickWatchdog()
        time.sleep(0.002)
    """
)


def test_after_a_dropped_connection_the_watched_script_ends_and_any_new_one_is_unwatched(emu):
    """A user's own script streams speedJ with a 20 Hz watchdog; the connection drops. The watched
    script ends (the watchdog expires, or ur_rtde stops it on reconnecting). What ur_rtde 1.6.5
    does next is a race between its receive thread and the caller's, both reconnecting: it either
    uploads its script again, without the watchdog, and the arm moves on unwatched once the client
    is gone, or the client process dies first (or hangs, uploading nothing) and the arm stays
    stopped."""
    client = subprocess.Popen(
        [sys.executable, "-c", USER_SCRIPT, emu.host],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        assert client.stdout is not None
        assert client.stdout.readline().strip() == "streaming"
        emu.wait_line("watchdog set input_int_register_0 20 stop")
        scripts = emu.count("program playing")
        dropped = len(emu.lines)
        emu.send("drop")
        deadline, reuploaded = time.monotonic() + 20.0, ""
        while not reuploaded:
            if emu.count("program playing") > scripts:
                reuploaded = "reuploaded"
            elif client.poll() is not None:
                reuploaded = "client died"
            elif time.monotonic() > deadline:
                # the third way, seen once in CI: neither thread gets through its reconnect, and
                # the client lives on, streaming nothing and uploading nothing
                reuploaded = "client hung"
            time.sleep(0.002)
        print(f"after the drop: {reuploaded}")
    finally:
        client.kill()
        client.wait(10)
    # the watched script ends: at once on a reupload (the old one stops first), else once the
    # watchdog has gone 50 ms of controller time unfed, which a starved emulator reaches later
    # than the client's death (seen once under the suite's load)
    wait_for(
        lambda: any(
            line.startswith("watchdog expired") or line.startswith("program stopped rtde_control")
            for line in emu.lines[dropped:]
        ),
        10.0,
    )
    t0 = float(emu.state()["t"])
    wait_for(lambda: float(emu.state()["t"]) > t0 + 0.2, 10.0)  # nothing writes RTDE inputs
    state = emu.state()
    assert state["watchdog"] == "none" and emu.count("watchdog set") == 1  # only the user's
    if reuploaded == "reuploaded":
        assert state["runtime_state"] == "PLAYING"  # running on, with nobody connected
    else:
        assert state["runtime_state"] == "STOPPED"
        assert state["qd"] == ",".join(["0.000000"] * 6)


def test_reconnect_reuploads_the_control_script_without_the_watchdog(emu):
    rx = rtde_receive.RTDEReceiveInterface(emu.host)
    ctl = rtde_control.RTDEControlInterface(emu.host)
    try:
        assert ctl.setWatchdog(20.0)
        ctl.disconnect()  # nothing writes the registers any more: the watchdog ends the script
        emu.wait_line("watchdog expired")
        wait_for(lambda: rx.getRuntimeState() == STOPPED, 5.0)
        assert ctl.reconnect()
        assert ctl.isProgramRunning()
        emu.wait_line("program playing rtde_control", 2)
        controller_time_passes(rx, 0.2)  # silent for four watchdog periods
        assert rx.getRuntimeState() == PLAYING
        assert emu.state()["watchdog"] == "none" and emu.count("watchdog set") == 1
    finally:
        ctl.stopScript()
        ctl.disconnect()
        rx.disconnect()


# --- the controller's rate ---


@pytest.mark.parametrize(
    ("emu", "period"),
    [({"series": "cb3", "cli": True}, 0.008), ({"series": "e-series"}, 0.002)],
    indirect=["emu"],
)
def test_cb3_runs_at_125_hz_and_e_series_at_500_hz(emu, period):
    with interfaces(emu.host) as (rx, ctl):
        # both interfaces asked for the controller's own rate
        assert emu.wait_line("rtde 1 outputs").split()[3] == f"{round(1 / period)}"
        assert emu.wait_line("rtde 2 outputs").split()[3] == f"{round(1 / period)}"
        rec = Recorder(rx)
        before = emu.state()
        wall0 = time.monotonic()
        controller_time_passes(rx, 1.0)
        wall1 = time.monotonic()
        after = emu.state()
        samples = rec.stop()
        if period == 0.008:  # CB3: freedriveMode is an e-Series 5.10 function, removed from the
            assert ctl.freedriveMode()  # script for a CB3 (ur_rtde's own version filter)
            assert emu.state()["freedrive"] == "false"
    stamps = [t for t, _, _ in samples]
    steps = np.diff(stamps)
    # every controller tick is one period; the receive interface may miss some, never splits one
    assert np.allclose(steps / period, np.round(steps / period), atol=1e-6)
    assert np.median(steps) == pytest.approx(period, abs=1e-9)
    # and the controller's clock keeps up with the wall clock, but for the time it says it lost
    # (a loop starved for more than 1 s drops its backlog) or is still behind
    dropped = sum(float(after[k]) - float(before[k]) for k in ("lost_s", "behind_s"))
    assert (stamps[-1] - stamps[0] + dropped) / (wall1 - wall0) == pytest.approx(1.0, abs=0.1)


def test_a_starved_controller_says_what_its_clock_lost(emu):
    """The emulator stopped for 1.5 s (SIGSTOP, as a machine that starves it): its clock drops the
    backlog, says so, and runs on at the wall clock's rate."""
    rx = rtde_receive.RTDEReceiveInterface(emu.host)
    try:
        controller_time_passes(rx, 0.2)
        before = emu.state()
        t0, wall0 = float(before["t"]), time.monotonic()
        emu.proc.send_signal(signal.SIGSTOP)
        time.sleep(1.5)
        emu.proc.send_signal(signal.SIGCONT)
        line = emu.wait_line("overrun")
        controller_time_passes(rx, 0.5)
        after = emu.state()
        wall1 = time.monotonic()
    finally:
        rx.disconnect()
    behind = float(line.split()[1])
    assert 1.4 <= behind <= 3.0, line
    assert int(after["overruns"]) == int(before["overruns"]) + 1
    lost = float(after["lost_s"]) - float(before["lost_s"])
    assert lost == pytest.approx(behind, abs=1e-3)
    ran = float(after["t"]) - t0
    late = float(after["behind_s"]) - float(before["behind_s"])
    assert (ran + lost + late) / (wall1 - wall0) == pytest.approx(1.0, abs=0.1)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_stop_signal_ends_the_emulator_cleanly_and_frees_its_ports(emu, sig):
    rx = rtde_receive.RTDEReceiveInterface(emu.host)
    try:
        controller_time_passes(rx, 0.1)
        emu.proc.send_signal(sig)
        assert emu.proc.wait(15) == 0
    finally:
        rx.disconnect()
    assert not any(x.startswith("stdin closed") for x in emu.lines), emu.lines[-5:]
    again = Emulator(host=emu.host)  # its own address again: the ports are free
    try:
        assert again.state()["robot_mode"] == "RUNNING"
    finally:
        again.close()


# --- the pure parts: programs on a script port, the dashboard's replies ---


def test_programs_are_split_where_their_top_level_def_ends():
    from cobotgear.urcontroller.script import recognise, split_programs

    script = (
        "def rtde_control():\n    global reg_offset_float = # float register offset\n24"
        "    global reg_offset_int = # int register offset\n24\n"
        '    textmsg("RTDE Control Script Loaded (14.02.2024-12:23)")\n    if x:\n    end\nend\n'
    )
    done, rest = split_programs(script[:-5])  # not yet complete: nothing taken
    assert done == [] and rest == script[:-5].lstrip("\n")
    done, rest = split_programs("textmsg(1)\n" + script + "def ot")
    assert done == ["textmsg(1)", script] and rest == "def ot"
    program = recognise(script)
    assert (program.kind, program.name, program.banner) == (
        "rtde_control",
        "rtde_control",
        "14.02.2024-12:23",
    )
    assert (program.reg_offset_int, program.reg_offset_float) == (24, 24)
    assert recognise("def mine():\n  movej([0,0,0,0,0,0])\nend\n").kind == "unknown"


def test_dashboard_replies():
    from cobotgear.urcontroller import dashboard

    class Host:
        def db_status(self, what):
            return f"status {what}"

        def db_power(self, what):
            return f"power {what}"

        def db_program(self, what):
            return f"program {what}"

        def db_unlock_protective_stop(self):
            return "unlocked"

        def db_restart_safety(self):
            return "restarted"

    h = Host()
    assert dashboard.reply(h, "PolyscopeVersion\n") == "status polyscopeversion"
    assert dashboard.reply(h, "brake release") == "power brake release"
    assert dashboard.reply(h, "unlock protective stop") == "unlocked"
    assert dashboard.reply(h, "load /programs/x.urp") == "File not found: /programs/x.urp"
    assert dashboard.reply(h, "close safety popup") == "closing safety popup"
    assert dashboard.reply(h, "fly") == "could not understand: 'fly'"
