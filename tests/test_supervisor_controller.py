"""Supervisor and controller services over real Zenoh sessions on loopback (threads, real main)."""

import dataclasses
import threading
import time

import numpy as np
import pytest

from common import keys
from common import messages as msg
from common.cell import CellConfig
from common.config import ControlConfig, FreshnessConfig
from common.robot_model import UR10Model
from services.controller.service import ControllerConfig
from services.controller.service import main as controller_main
from services.runtime.session import ZenohConfig, open_session
from services.supervisor.service import SupervisorConfig
from services.supervisor.service import main as supervisor_main
from tests.conftest import Q_MID
from tests.support.net import free_endpoint
from tests.support.waits import Collector, wait_alive

CELL = CellConfig()
CELL_CONTROL = ControlConfig()
CONTROL_PATH = (("controller", "0"), ("sim", "sim0"), ("robot_io", "robot0"))


@pytest.fixture
def hub():
    ep = free_endpoint()
    with open_session(ZenohConfig("peer", listen=(ep,))) as session:
        yield session, ep


def _run(target, cfg):
    stop = threading.Event()
    t = threading.Thread(target=target, args=(cfg, stop), daemon=True)
    t.start()
    return stop, t


def _state(seq, q=Q_MID):
    kin = UR10Model().kinematics(q, np.zeros(6))
    return msg.RobotState(
        "robot0",
        tuple(q),
        (0.0,) * 6,
        tuple(kin.p_cell_tcp),
        (0.0, 0.0, 0.0),
        seq=seq,
        t_ns=time.time_ns(),
    ), kin.p_cell_tcp


def test_supervisor_modes_follow_the_hand_and_stop_when_it_goes_silent(hub):
    session, ep = hub
    modes = Collector(session, keys.robot_mode("cell0", "robot0"), msg.RobotMode)
    stop, t = _run(supervisor_main, SupervisorConfig(CELL, zenoh=ZenohConfig(connect=(ep,))))
    try:
        wait_alive(session, "cell0", "supervisor", "0")  # subscribed: what follows is heard
        state_pub = session.declare_publisher(keys.robot_state("cell0", "robot0"))
        hand_pub = session.declare_publisher(keys.hand_pose("cell0", "hand0"))
        seq = 0

        def tick(hand_offset=None, n=10):
            nonlocal seq
            for _ in range(n):
                seq += 1
                state, p = _state(seq)
                state_pub.put(msg.encode(state))
                if hand_offset is not None:
                    hand_pub.put(
                        msg.encode(
                            msg.HandPose(
                                "hand0", tuple(p + hand_offset), None, True, "test", seq=seq
                            )
                        )
                    )
                time.sleep(0.005)

        tick()
        modes.wait_for(lambda m: m.mode == "position" and m.hand is None)
        tick(np.array([0.0, 0.15, 0.0]))
        modes.wait_for(lambda m: m.mode == "avoid" and m.hand == "hand0")
        tick(np.array([0.0, 0.05, 0.0]))
        modes.wait_for(lambda m: m.mode == "freedrive")
        # a hand cannot jump: it is followed away at a person's top speed (2 m/s), and free-drive
        # ends only after dRO > dDCT has held for freedrive_release_s (0.2 s)
        t_far = time.monotonic()
        tick(np.array([0.0, 0.5, 0.0]), n=120)
        modes.wait_for(lambda m: m.mode == "position" and m.d_ro is not None and m.d_ro > 0.2)
        assert time.monotonic() - t_far >= CELL_CONTROL.tree.freedrive_release_s
        t_silent = time.monotonic()
        tick(n=20)  # the hand goes silent, states go on
        stop_msg = modes.wait_for(lambda m: m.mode == "protective_stop")
        assert "hand0 silent" in stop_msg.reason
        assert stop_msg.hand == "hand0" and stop_msg.d_ro is None  # names the silent hand
        assert time.monotonic() - t_silent < 1.0
        tick(np.array([0.0, 0.5, 0.0]), n=40)  # heard again past resume_hold_s: the stop clears
        modes.wait_for(lambda m: m.mode == "position")
    finally:
        stop.set()
        t.join(5)
    assert not t.is_alive()


def test_a_hand_jumping_between_its_place_and_far_away_stops_the_robot_and_never_hides(hub):
    # The hand's own tracker alternates between the real hand (15 cm from the TCP: avoid) and a
    # point 2 m away, every sample: the supervisor must not believe the far one.
    session, ep = hub
    modes = Collector(session, keys.robot_mode("cell0", "robot0"), msg.RobotMode)
    stop, t = _run(supervisor_main, SupervisorConfig(CELL, zenoh=ZenohConfig(connect=(ep,))))
    try:
        wait_alive(session, "cell0", "supervisor", "0")
        state_pub = session.declare_publisher(keys.robot_state("cell0", "robot0"))
        hand_pub = session.declare_publisher(keys.hand_pose("cell0", "hand0"))
        seq = 0

        def tick(offsets, n):
            nonlocal seq
            for k in range(n):
                seq += 1
                state, p = _state(seq)
                state_pub.put(msg.encode(state))
                hand = tuple(p + offsets[k % len(offsets)])
                hand_pub.put(msg.encode(msg.HandPose("hand0", hand, None, True, "test", seq=seq)))
                time.sleep(0.004)

        near, far = np.array([0.0, 0.15, 0.0]), np.array([0.0, 2.15, 0.0])
        tick([near], 30)
        modes.wait_for(lambda m: m.mode == "avoid" and m.hand == "hand0")
        n_before = len(modes.items)
        tick([near, far], 100)  # 0.4 s of jumps
        stop_msg = modes.wait_for(lambda m: m.cause == "implausible_hand")
        assert stop_msg.mode == "protective_stop" and stop_msg.hand == "hand0"
        assert "hand0 tracking implausible" in stop_msg.reason
        tick([near], 60)  # plausible again: back to avoiding, never in position meanwhile
        modes.wait_for(lambda m: m.mode == "avoid")
        assert "position" not in {m.mode for m in modes.items[n_before:]}
    finally:
        stop.set()
        t.join(5)
    assert not t.is_alive()


def test_a_service_never_heard_is_missed_after_the_grace_and_named():
    """Heartbeats that never reach the supervisor (access control dropping them) would leave the
    hung-service rule silently off: past `missed_after_s` a control-path service never heard
    stops the robots it serves, naming it; its first heartbeat clears the stop."""
    from services.supervisor.service import expected_services, missed_fault

    assert expected_services(CELL) == {"robot0": ("controller", "robot_io/robot0", "sim")}
    ur = CellConfig(robot_options={"robot0": {"backend": "ur"}})
    assert expected_services(ur) == {"robot0": ("controller", "robot_io/robot0")}
    expected = ("controller", "robot_io/robot0", "sim")
    heard = ["controller/0", "sim/sim0", "robot_io/robot1"]
    assert missed_fault(heard, expected, 2 * 10**9, 2 * 10**9) is None  # within the grace
    fault = missed_fault(heard, expected, 2 * 10**9 + 1, 2 * 10**9)
    assert fault is not None and fault.cause == "hung_service"
    assert fault.reason == "robot_io/robot0 never heard: no heartbeat in 2 s since start-up"
    assert missed_fault([*heard, "robot_io/robot0"], expected, 10**12, 2 * 10**9) is None
    assert missed_fault([], expected, 10**12, 2 * 10**9).reason.startswith(
        "controller, robot_io/robot0, sim never heard"
    )


def test_a_supervisor_stops_a_robot_whose_robot_io_it_never_hears(hub):
    from services.runtime.liveliness import Heartbeat

    session, ep = hub
    freshness = FreshnessConfig(missed_after_s=1.0)
    cfg = SupervisorConfig(CELL, freshness=freshness, zenoh=ZenohConfig(connect=(ep,)))
    modes = Collector(session, keys.robot_mode("cell0", "robot0"), msg.RobotMode)
    beats = [Heartbeat(session, "cell0", kind, inst, 50.0) for kind, inst in CONTROL_PATH[:2]]
    done = threading.Event()

    def run_cell() -> None:  # states at 250 Hz, and every heartbeat in `beats`
        state_pub = session.declare_publisher(keys.robot_state("cell0", "robot0"))
        seq = 0
        while not done.is_set():
            seq += 1
            state_pub.put(msg.encode(_state(seq)[0]))
            for beat in list(beats):
                beat.beat(time.monotonic_ns())
            done.wait(0.004)

    t_start = time.monotonic()  # before the supervisor's own start: its grace ends later
    stop, t = _run(supervisor_main, cfg)
    cell = threading.Thread(target=run_cell, daemon=True)
    try:
        wait_alive(session, "cell0", "supervisor", "0")
        cell.start()
        modes.wait_for(lambda m: m.mode == "position")  # robot_io unheard, within the grace
        # (a stop of another cause may come first on a loaded host: states late, say)
        stopped = modes.wait_for(lambda m: "never heard" in m.reason, timeout=10.0)
        assert time.monotonic() - t_start >= 1.0
        assert (stopped.mode, stopped.cause) == ("protective_stop", "hung_service")
        assert stopped.reason == "robot_io/robot0 never heard: no heartbeat in 1 s since start-up"
        beats.append(Heartbeat(session, "cell0", *CONTROL_PATH[2], 50.0))  # robot_io heard
        modes.wait_for(lambda m: m.mode == "position")
    finally:
        done.set()
        stop.set()
        t.join(5)
        cell.join(5)
    assert not t.is_alive()


def test_controller_commands_zero_without_fresh_inputs_and_moves_with_them(hub):
    session, ep = hub
    cmds = Collector(session, keys.joint_velocity_cmd("cell0", "robot0"), msg.JointVelocityCommand)
    stop, t = _run(controller_main, ControllerConfig(CELL, zenoh=ZenohConfig(connect=(ep,))))
    try:
        wait_alive(session, "cell0", "controller", "0")  # subscribed: what follows is heard
        state_pub = session.declare_publisher(keys.robot_state("cell0", "robot0"))
        mode_pub = session.declare_publisher(keys.robot_mode("cell0", "robot0"))
        for seq in range(1, 30):  # states but no supervisor: zero
            state_pub.put(msg.encode(_state(seq)[0]))
            time.sleep(0.004)
        cmds.wait_for(lambda c: c.mode == "protective_stop" and not any(c.dq))
        for seq in range(30, 80):  # a supervisor says position: the arm moves
            state_pub.put(msg.encode(_state(seq)[0]))
            mode_pub.put(msg.encode(msg.RobotMode("robot0", "position", seq=seq)))
            time.sleep(0.004)
        cmds.wait_for(lambda c: c.mode == "position" and max(abs(x) for x in c.dq) > 0.01)
        for seq in range(80, 110):
            state_pub.put(msg.encode(_state(seq)[0]))
            mode_pub.put(msg.encode(msg.RobotMode("robot0", "freedrive", 0.05, "hand0", seq=seq)))
            time.sleep(0.004)
        cmds.wait_for(lambda c: c.mode == "freedrive" and not any(c.dq))
        # Bad samples are counted and ignored; the loop keeps running.
        state_pub.put(b"\x93garbage")
        state_pub.put(msg.encode(_state(200)[0])[:-3])
        state_pub.put(msg.encode(_state(201)[0]))  # and the next good one is acted on
        mode_pub.put(msg.encode(msg.RobotMode("robot0", "position", seq=201)))
        cmds.wait_for(lambda c: c.mode == "position")
        assert t.is_alive()
    finally:
        stop.set()
        t.join(5)
    assert not t.is_alive()
    last = cmds.items[-1]
    assert last.mode == "protective_stop" and not any(last.dq)  # left at zero on shutdown


@pytest.mark.parametrize(
    "argv, message",
    [
        (
            ["services.controller", "--task", "nowhere"],
            "cobotgear controller: error: ControllerConfig.task = 'nowhere': must be triangle, pickplace, "
            "idle or an existing task file",
        ),
        (
            ["services.supervisor", "--hand-stale", "0"],
            "cobotgear supervisor: error: FreshnessConfig.hand_stale_s = 0.0: must be in (0, 10] s",
        ),
    ],
)
def test_a_bad_option_exits_2_with_the_config_message(argv, message):
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-m", *argv], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and done.stderr.strip() == message


def test_a_step_on_hands_that_is_not_a_boolean_exits_2_naming_it(tmp_path):
    import subprocess
    import sys

    cell = tmp_path / "cell.toml"
    cell.write_text('[controller]\nstep_on_hands = "false"\n')  # a string: truthy
    argv = [sys.executable, "-m", "services.controller", "--cell", str(cell)]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert done.stderr.strip() == (
        "cobotgear controller: error: ControllerConfig.step_on_hands = 'false': "
        "must be true or false"
    )


def test_a_flood_is_dropped_before_it_is_decoded_and_counted():
    from services.runtime.ratelimit import RateLimit

    limit = RateLimit(1000.0, 50.0)
    allowed = sum(limit.allow("k", t * 100_000) for t in range(20_000))  # 10 kHz for 2 s
    assert 2000 <= allowed <= 2000 + 50 + 1  # the rate, plus one burst
    assert all(limit.allow("other", t * 1_000_000) for t in range(100))  # per key


@pytest.mark.parametrize("step_on_hands", [True, False])
def test_a_near_hands_sample_is_stepped_on_at_once_or_waits_for_the_next_state(hub, step_on_hands):
    """`step_on_hands` (bench levers: steps): a new sample of a hand near the arm gives a
    command at once, carrying its stamp; or, with False, no command until the next state, whose
    command carries it. The least rate is 1 Hz here, so no idle step falls inside the test."""
    session, ep = hub
    cmds = Collector(session, keys.joint_velocity_cmd("cell0", "robot0"), msg.JointVelocityCommand)
    cfg = ControllerConfig(
        CELL, zenoh=ZenohConfig(connect=(ep,)), rate_hz=1.0, step_on_hands=step_on_hands
    )
    stop, t = _run(controller_main, cfg)
    try:
        wait_alive(session, "cell0", "controller", "0")
        state_pub = session.declare_publisher(keys.robot_state("cell0", "robot0"))
        mode_pub = session.declare_publisher(keys.robot_mode("cell0", "robot0"))
        hand_pub = session.declare_publisher(keys.hand_pose("cell0", "hand0"))

        def hand(seq: int, p) -> int:
            t_ns = time.time_ns()
            pose = msg.HandPose("hand0", tuple(p + [0.0, 0.3, 0.0]), None, True, "test", seq=seq)
            hand_pub.put(msg.encode(dataclasses.replace(pose, t_ns=t_ns)))
            return t_ns

        seq = 0
        for seq in range(1, 20):  # states, a mode and the hand 0.3 m off the tool: near
            state, p = _state(seq)
            state_pub.put(msg.encode(state))
            mode_pub.put(msg.encode(msg.RobotMode("robot0", "position", seq=seq)))
            stamp = hand(seq, p)
            time.sleep(0.004)
        cmds.wait_for(lambda c: c.hand_t_ns == stamp)  # the hand is near at the robot's step
        time.sleep(0.2)  # every command of those states has arrived
        before = len(cmds.items)
        stamp = hand(20, p)  # a new sample of the near hand, no state
        if step_on_hands:
            cmds.wait_for(lambda c: c.hand_t_ns == stamp, 0.5)
        else:
            time.sleep(0.3)
            assert len(cmds.items) == before, cmds.items[before:]  # it waits for the state
            state_pub.put(msg.encode(_state(20)[0]))
            cmds.wait_for(lambda c: c.hand_t_ns == stamp, 0.5)  # whose command carries it
    finally:
        stop.set()
        t.join(5)
    assert not t.is_alive()
