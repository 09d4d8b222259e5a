"""The Fig. 2 behaviour tree walked through every transition, and the controller's reaction."""

import math

import numpy as np
import pytest

from common.config import ControlConfig
from common.control import bands
from common.control.apf import Obstacle, ObstacleType
from common.control.core import ControlCore, Decision, Goal, Supervisor, bands_from_wire
from common.control.tree import TreeInput, build_tree
from common.modes import Mode
from common.robot_model import UR10Model
from tests.conftest import Q_MID

CFG = ControlConfig()  # dAT 0.2, dACT 0.1, dDCT 0.2, θOBS 45°
SMALL, LARGE = math.radians(10), math.radians(80)


def test_tree_table_walks_every_branch():
    tree = build_tree(CFG)
    table = [  # (dRO m, fault, latched, avoiding, imminent, expected)
        (math.inf, None, False, False, False, Mode.POSITION),
        (0.25, None, False, False, False, Mode.POSITION),
        (0.19, None, False, True, True, Mode.AVOID_IMMINENT),  # type 1
        (0.15, None, False, True, False, Mode.AVOID),  # type 2
        (0.21, None, False, True, False, Mode.AVOID),  # inside the band: the band decides
        (0.10, None, False, True, False, Mode.AVOID),  # dACT itself is outside (strict <)
        (0.099, None, False, True, False, Mode.FREEDRIVE),  # enter free-drive below dACT
        (0.15, None, True, True, True, Mode.FREEDRIVE),  # the latch holds
        (0.5, None, True, False, False, Mode.FREEDRIVE),  # until the Supervisor releases it
        (0.05, "hand0 stale", True, True, True, Mode.PROTECTIVE_STOP),  # a fault wins
        (math.inf, "robot state stale", False, False, False, Mode.PROTECTIVE_STOP),
    ]
    for d, fault, latched, avoiding, imminent, expected in table:
        mode = tree.tick(TreeInput(d, fault, latched, avoiding, imminent))
        assert mode is expected, (d, fault, latched, avoiding, imminent)


def test_supervisor_latch_survives_a_stop_and_needs_a_sustained_release():
    """The issue's case: hand at 0.05 m → free-drive; 0.15 m → free-drive; one tick with the hand
    late → protective stop; the next fresh tick → free-drive again (the latch survived), never
    avoid_imminent; leaving needs dRO > dDCT held for freedrive_release_s on fresh data."""
    cfg = ControlConfig(method="paper")
    model = UR10Model()
    sup = Supervisor(cfg, model)
    kin = model.kinematics(Q_MID, np.zeros(6))
    p = kin.p_cell_tcp
    goal = Goal(tuple(p + [0.3, 0, 0]))

    def tick(dx, fault=None):
        hand = [Obstacle("hand0", tuple(p + [dx, 0.0, 0.0]))]
        return sup.tick(kin, goal, hand, fault, None, cfg.dt_s)

    assert tick(0.05).mode is Mode.FREEDRIVE
    assert tick(0.15).mode is Mode.FREEDRIVE
    stop = tick(0.15, fault="hand0 silent for 50 ms")
    assert stop.mode is Mode.PROTECTIVE_STOP and sup.latched
    assert tick(0.15).mode is Mode.FREEDRIVE
    # beyond dDCT: still free-drive until the release time has passed on fresh data
    n = round(cfg.tree.freedrive_release_s / cfg.dt_s)
    modes = [tick(0.30).mode for _ in range(n)]
    assert set(modes[:-1]) == {Mode.FREEDRIVE} and modes[-1] is Mode.POSITION, modes[-3:]
    # a stop interrupts a release: it starts again on fresh data
    tick(0.05)
    for _ in range(n // 2):
        tick(0.30)
    assert tick(0.30, fault="hand0 silent").mode is Mode.PROTECTIVE_STOP
    assert [tick(0.30).mode for _ in range(n // 2 + 2)][-1] is Mode.FREEDRIVE


@pytest.mark.parametrize("method", ["paper", "whole_arm"])
def test_controller_holds_still_through_the_issue_sequence(method):
    """After the stop, the next fresh tick must not drive toward the hand (was: avoid_imminent
    at 0.2 m/s, 0.084 m/s toward it)."""
    cfg = ControlConfig(method=method)
    core = ControlCore(cfg)
    p = core.model.kinematics(Q_MID, np.zeros(6)).p_cell_tcp
    goal = Goal(tuple(p + [0.3, 0, 0]))
    for dx, fault in ((0.05, None), (0.15, None), (0.15, "hand0 late"), (0.15, None)):
        hand = [Obstacle("hand0", tuple(p + [dx, 0.0, 0.0]))]
        _, decision, cmd = core.step(Q_MID, np.zeros(6), goal, hand, fault)
    assert decision.mode is Mode.FREEDRIVE
    assert not cmd.dq_rad_s.any()


def test_mode_changes_near_the_thresholds_are_bounded(rng):
    """A hand hovering at dAT, and at θOBS inside the zone, with tracker-like noise (±1 cm, ±2°,
    a sample every step for 4 s): with the bands at most the one entry, without them the state
    flips every few steps."""
    for d_mid, a_mid in ((CFG.tree.d_at_m, 10.0), (0.15, CFG.tree.theta_obs_deg)):
        changes = {}
        for band in (True, False):
            cfg = CFG if band else ControlConfig.of(d_at_band_m=0.0, theta_band_deg=0.0)
            state, n = bands.OUTSIDE, 0
            for _ in range(2000):
                d = d_mid + rng.uniform(-0.01, 0.01)
                a = math.radians(a_mid + rng.uniform(-2.0, 2.0))
                new = bands.update(state, d, a, cfg)
                n += new != state
                state = new
            changes[band] = n
        assert changes[True] <= 2, changes  # entering the zone, and type 1 with it
        assert changes[False] > 100, changes


def test_tree_renders_for_the_docs():
    text = build_tree(CFG).render()
    for mode in Mode:
        assert mode.value in text
    assert "dDCT (0.2 m)" in text and "thetaOBS (45 deg), left at 50 deg" in text


PAPER = ControlConfig(method="paper")


def _core_at(q=Q_MID, cfg=CFG):
    core = ControlCore(cfg)
    return core, core.model.kinematics(q, np.zeros(6)).p_cell_tcp


@pytest.mark.parametrize("cfg", [PAPER, CFG], ids=["paper", "default"])
def test_supervisor_uses_the_nearest_of_many_hands(cfg):
    core, p = _core_at(cfg=cfg)
    hands = [
        Obstacle("hand0", tuple(p + [0.5, 0, 0])),
        Obstacle("hand1", tuple(p + [0, 0.15, 0])),
        Obstacle("hand2", tuple(p + [0, 0, 0.3])),
    ]
    _, decision, _ = core.step(Q_MID, np.zeros(6), Goal(tuple(p + [0.3, 0, 0])), hands)
    assert decision.hand == "hand1"
    if cfg.method == "paper":  # to the polyline: from the TCP here
        assert decision.d_ro_m == pytest.approx(0.15)
    else:  # to the nearest hull, which is nearer than the TCP
        d = core.model.geometry(cfg.whole_arm.hand_radius_m).pairs(
            Q_MID, [h.p_cell_m for h in hands], 0.0
        )
        assert decision.d_ro_m == pytest.approx(d[1][0].d_m) and d[1][0].d_m < 0.15
    assert decision.mode is Mode.AVOID  # at rest the heading is +x, the hand is at 90°


def test_paper_controller_bends_away_from_a_hand_on_the_path():
    core, p = _core_at(cfg=PAPER)
    goal = Goal(tuple(p + [0.3, 0, 0]))
    _, _, free = core.step(Q_MID, np.zeros(6), goal, [])
    hand = Obstacle("hand0", tuple(p + [0.15, -0.01, 0]))
    _, decision, cmd = core.step(Q_MID, np.zeros(6), goal, [hand])
    assert decision.mode is Mode.AVOID_IMMINENT
    n_ro = (np.array(hand.p_cell_m) - p) / np.linalg.norm(np.array(hand.p_cell_m) - p)
    v, v_free = np.array(cmd.v_cell_tcp_cmd), np.array(free.v_cell_tcp_cmd)
    assert v @ n_ro < v_free @ n_ro  # slower toward the hand
    lateral = v - (v @ n_ro) * n_ro
    assert np.linalg.norm(lateral) > 0.02  # and turned aside,
    assert lateral @ (-p) > 0  # toward the robot base (the c1/c2 rule)
    assert 0.0 < cmd.weight < 1.0


def test_whole_arm_controller_bends_away_from_a_hand_on_the_path():
    """The TCP's velocity under the law's command (J q̇): slower toward the hand than without
    it, and turned aside, round the hand on the side away from it (apf.around_direction)."""
    core, p = _core_at(cfg=CFG)
    kin = core.model.kinematics(Q_MID, np.zeros(6))
    goal = Goal(tuple(p + [0.3, 0, 0]))
    _, _, free = core.step(Q_MID, np.zeros(6), goal, [])
    hand = Obstacle("hand0", tuple(p + [0.15, -0.01, -0.02]))
    _, decision, cmd = core.step(Q_MID, np.zeros(6), goal, [hand])
    assert decision.mode is Mode.AVOID_IMMINENT
    n_ro = (np.array(hand.p_cell_m) - p) / np.linalg.norm(np.array(hand.p_cell_m) - p)
    v = kin.J_cell[:3] @ cmd.dq_law_rad_s
    v_free = kin.J_cell[:3] @ free.dq_law_rad_s
    assert v @ n_ro < v_free @ n_ro - 0.02  # slower toward the hand
    lateral = v - (v @ n_ro) * n_ro
    assert np.linalg.norm(lateral) > 0.02  # and turned aside,
    offset = np.array(hand.p_cell_m) - p
    offset[0] = 0.0  # the hand's offset across the path (+x)
    assert lateral @ offset < 0  # away from the side the hand is on
    assert 0.0 < cmd.weight < 1.0


@pytest.mark.parametrize(
    "fault, hand_dx, expected",
    [(None, 0.05, Mode.FREEDRIVE), ("hand0 stale", 0.5, Mode.PROTECTIVE_STOP)],
)
@pytest.mark.parametrize("cfg", [PAPER, CFG], ids=["paper", "default"])
def test_freedrive_and_protective_stop_command_zero(fault, hand_dx, expected, cfg):
    core, p = _core_at(cfg=cfg)
    hand = Obstacle("hand0", tuple(p + [hand_dx, 0, 0]))
    _, decision, cmd = core.step(
        Q_MID, np.full(6, 0.1), Goal(tuple(p + [0.3, 0, 0])), [hand], fault
    )
    assert decision.mode is expected
    assert not cmd.dq_rad_s.any()


@pytest.mark.parametrize("cfg", [PAPER, CFG], ids=["paper", "default"])
def test_controller_stops_on_a_hand_inside_dact_before_the_supervisor_says_so(cfg):
    model = UR10Model()
    core = ControlCore(cfg, model)
    kin = model.kinematics(Q_MID, np.zeros(6))
    p = kin.p_cell_tcp
    far = Supervisor(cfg, model).tick(kin, None, [])  # a stale decision: no hand seen yet
    hand = Obstacle("hand0", tuple(p + [0.05, 0, 0]))
    cmd = core.controller.command(kin, far, Goal(tuple(p + [0.3, 0, 0])), [hand])
    assert far.mode is Mode.POSITION and not cmd.dq_rad_s.any() and cmd.braking


def test_every_tcp_command_respects_the_speed_limit(rng):
    core, p = _core_at(cfg=PAPER)
    for _ in range(100):
        hand = Obstacle("hand0", tuple(p + rng.normal(size=3) * 0.1))
        goal = Goal(tuple(p + rng.normal(size=3) * 0.5))
        _, _, cmd = core.step(Q_MID, rng.normal(size=6) * 0.2, goal, [hand])
        assert math.hypot(*cmd.v_cell_tcp_cmd) <= CFG.task.v_tcp_max_m_s + 1e-12


@pytest.mark.parametrize("method", ["paper", "whole_arm"])
def test_after_free_drive_the_orientation_left_is_held_and_the_speed_ramps_up(method):
    """The person turns the wrist by 0.4/0.3 rad in free-drive and lets go: the controller holds
    the orientation it was left in (it used to rotate back at the 1 rad/s limit), and the return
    to the task starts slowly: the TCP speed limit ramps up over resume_ramp_s."""
    cfg = ControlConfig(method=method)
    core = ControlCore(cfg)
    p = core.model.kinematics(Q_MID, np.zeros(6)).p_cell_tcp
    goal = Goal(tuple(p))  # hold where the TCP is
    near = [Obstacle("hand0", tuple(p + [0.0, 0.0, -0.05]))]
    for _ in range(10):
        core.step(Q_MID, np.zeros(6), goal, [])
    q_pushed = Q_MID + np.array([0.0, 0.0, 0.0, 0.0, 0.4, 0.3])
    for q in np.linspace(Q_MID, q_pushed, 50):  # pushed round in free-drive
        _, decision, cmd = core.step(q, np.zeros(6), goal, near)
        assert decision.mode is Mode.FREEDRIVE and not cmd.dq_rad_s.any()
    kin = core.model.kinematics(q_pushed, np.zeros(6))
    far = [Obstacle("hand0", tuple(kin.p_cell_tcp + [0.0, 0.6, 0.0]))]
    t, speeds = 0.0, []
    for _ in range(round((cfg.tree.freedrive_release_s + cfg.task.resume_ramp_s) / cfg.dt_s)):
        _, decision, cmd = core.step(q_pushed, np.zeros(6), goal, far)
        if decision.mode is Mode.FREEDRIVE:
            continue
        t += cfg.dt_s
        assert decision.mode is Mode.POSITION
        omega = kin.J_cell[3:] @ cmd.dq_law_rad_s
        assert np.linalg.norm(omega) < 0.05, np.linalg.norm(omega)  # no turning back
        v = kin.J_cell[:3] @ cmd.dq_law_rad_s
        assert (
            np.linalg.norm(v)
            <= cfg.task.v_tcp_max_m_s * min(1.0, t / cfg.task.resume_ramp_s) + 1e-3
        )
        speeds.append(np.linalg.norm(v))
    assert speeds and speeds[-1] > 10 * speeds[0]  # and it does get going


def test_the_controller_classifies_a_hand_by_the_supervisors_band():
    """A hand the geometry would call type 1, which the supervisor's band holds at type 2 (the
    hysteresis): the law's repulsion is type 2's; a hand the decision does not mention is
    classified by the same rule on the controller's own state; a mode over the wire names one."""
    cfg = PAPER
    core, p = _core_at(cfg=cfg)
    kin = core.model.kinematics(Q_MID, np.zeros(6))
    goal = Goal(tuple(p + [0.3, 0, 0]))
    hands = [
        Obstacle("hand0", tuple(p + [0.15, -0.01, 0])),
        Obstacle("hand1", tuple(p + [0.15, 0.01, 0.0])),
    ]
    held = Decision(Mode.AVOID, 0.15, "hand0", "", {"hand0": bands.Band(True, False)})
    cmd = core.controller.command(kin, held, goal, hands)
    kinds = {r.obstacle: r.kind for r in cmd.repulsions}
    assert kinds == {"hand0": ObstacleType.NOT_IMMINENT, "hand1": ObstacleType.IMMINENT}
    assert bands_from_wire(Mode.AVOID_IMMINENT, "hand0") == {"hand0": bands.Band(True, True)}
    assert bands_from_wire(Mode.AVOID, "hand0") == {"hand0": bands.Band(True, False)}
    assert bands_from_wire(Mode.FREEDRIVE, "hand0") == {}
    assert bands_from_wire(Mode.POSITION, None) == {}
