"""The laws that see moving hands (common/control/moving.py), the speed and separation monitor
(common/control/ssm.py) and the comparison methods (common/control/baselines.py)."""

import dataclasses
import math

import numpy as np
import pytest

from cobotgear.experiments.runner import TrackedHand, Tracking, run
from common.config import METHODS, ControlConfig, SSMConfig
from common.control import ssm, whole_arm
from common.control.apf import Obstacle
from common.control.bands import Band
from common.control.core import ControlCore, Goal, Supervisor, pairs_of
from common.control.law import LawInput
from common.control.laws import LAWS
from common.control.moving import (
    closing_speed_m_s,
    margin_m,
    moving_hands,
    predicted,
    stop_time_s,
)
from common.human import Keyframe, KeyframeHand
from common.modes import Mode
from common.presets import TRI_A, TRI_B, Scenario, triangle_task
from common.robot_model import UR10Model
from tests.conftest import Q_MID

CFG = ControlConfig()
TOL_M_S = 1e-6
GJK_TOL_M_S = 1e-4  # two calls of the hull distances agree to this (GJK's warm start)


@pytest.fixture(scope="module")
def model():
    return UR10Model()


def _case(rng, model, speed_m_s=0.0):
    """A random arm pose, a hand near a random point of it moving at `speed_m_s` toward it
    (give or take 60°), a goal, a joint velocity state."""
    q = rng.uniform(-math.pi, math.pi, 6)
    q[1] = rng.uniform(-math.pi, 0.0)
    kin = model.kinematics(q, np.zeros(6))
    a, b = rng.integers(0, len(kin.body_cell), 2)
    s = rng.uniform()
    p = (1 - s) * np.array(kin.body_cell[a]) + s * np.array(kin.body_cell[b])
    out = rng.normal(size=3)
    out /= np.linalg.norm(out)
    hand = p + out * rng.uniform(0.1, 0.4)
    toward = -out + rng.normal(size=3) * 0.5
    v = toward / np.linalg.norm(toward) * speed_m_s
    ob = Obstacle("hand0", tuple(hand), v_cell_m_s=tuple(v), v_sigma_m_s=0.05)
    goal = Goal(tuple(kin.p_cell_tcp + rng.normal(size=3) * 0.3))
    return q, rng.normal(size=6) * 0.1, ob, goal


def _input(model, law, q, dq, hands, goal, cfg):
    kin = model.kinematics(q, dq)
    pairs = law.pairs(model, kin, hands, cfg)
    d_min = min((p[0].d_m for p in pairs), default=math.inf)
    bands = {h.id: Band(True, True) for h in hands}
    x = LawInput(
        kin, goal.p_cell_m, goal.v_cell_m_s, hands, pairs, bands, kin.R_cell_tcp, 1.0, d_min
    )
    return kin, x


# --- speed and separation monitoring --------------------------------------------------------


def test_the_speed_allowed_is_the_one_whose_separation_is_the_distance(rng):
    cfg = SSMConfig(stop_lag_s=0.01, intrusion_m=0.01)
    for _ in range(500):
        d, v_h = rng.uniform(0.0, 1.0), rng.uniform(0.0, 2.0)
        v = ssm.max_speed_m_s(d, v_h, cfg)
        floor = ssm.protective_separation_m(v_h, 0.0, cfg)
        if d <= floor:
            assert v == 0.0
        else:
            assert v > 0.0
            assert ssm.protective_separation_m(v_h, v, cfg) == pytest.approx(d, abs=1e-9)
        # nearer, or a faster person: never a higher speed
        assert ssm.max_speed_m_s(d * 0.9, v_h, cfg) <= v + 1e-12
        assert ssm.max_speed_m_s(d, v_h * 1.1 + 0.01, cfg) <= v + 1e-12


def test_the_separation_adds_the_standards_terms():
    cfg = SSMConfig(reaction_s=0.1, stop_decel_m_s2=2.0, stop_lag_s=0.0, intrusion_m=0.05,
                    human_uncertainty_m=0.02, robot_uncertainty_m=0.001)  # fmt: skip
    # v_h 1.6, v_r 0.2: S_h = 1.6·(0.1 + 0.1), S_r = 0.02, S_s = 0.01
    assert ssm.protective_separation_m(1.6, 0.2, cfg) == pytest.approx(0.32 + 0.02 + 0.01 + 0.071)


def test_the_monitor_caps_every_guarded_point_and_keeps_the_direction(rng, model):
    cfg = ControlConfig(method="ssm")
    law = LAWS["ssm"]
    capped = 0
    for _ in range(400):
        q, dq, hand, goal = _case(rng, model)
        kin, x = _input(model, law, q, dq, [hand], goal, cfg)
        out = law.solve(model, x, cfg)
        free = LAWS["ssm"].inner.solve(model, x, cfg)
        own = out.approach  # the caps the layer computed, with the inner law's rows (none)
        assert np.all(own.A @ out.dq_rad_s <= own.u + TOL_M_S)
        limit = ssm.caps(model, kin, [hand], cfg)  # again: GJK's own tolerance between calls
        assert np.all(limit.A @ out.dq_rad_s <= limit.u + GJK_TOL_M_S)
        if np.linalg.norm(free.dq_rad_s) > 1e-9 and np.linalg.norm(out.dq_rad_s) > 1e-9:
            c = (
                out.dq_rad_s
                @ free.dq_rad_s
                / np.linalg.norm(out.dq_rad_s)
                / np.linalg.norm(free.dq_rad_s)
            )
            assert c == pytest.approx(1.0, abs=1e-9)
        capped += out.scale < free.scale
    assert capped > 40  # the cases exercise it


def test_the_monitor_stops_a_point_a_walking_person_is_about_to_reach(model):
    cfg = ControlConfig(method="ssm")
    kin = model.kinematics(Q_MID, np.zeros(6))
    floor = ssm.protective_separation_m(cfg.ssm.human_speed_m_s, 0.0, cfg.ssm)
    # a hand just inside the standstill separation, straight in front of the TCP
    p = tuple(kin.p_cell_tcp + np.array([0.0, cfg.whole_arm.hand_radius_m + floor * 0.9, 0.0]))
    limit = ssm.caps(model, kin, [Obstacle("hand0", p)], cfg)
    assert len(limit.u) and limit.u.min() == 0.0


# --- moving hands ---------------------------------------------------------------------------


def test_a_still_hand_gives_the_whole_arm_law_exactly(rng, model):
    cfg = ControlConfig(method="whole_arm_v")
    for _ in range(100):
        q, dq, hand, goal = _case(rng, model)
        still = dataclasses.replace(hand, v_cell_m_s=(0.0, 0.0, 0.0), v_sigma_m_s=0.0)
        _, x = _input(model, LAWS["whole_arm_v"], q, dq, [still], goal, cfg)
        a = LAWS["whole_arm_v"].solve(model, x, cfg)
        b = LAWS["whole_arm"].solve(model, x, cfg)
        np.testing.assert_array_equal(a.dq_rad_s, b.dq_rad_s)


def test_a_hand_is_measured_where_it_will_be_after_the_latency(model):
    cfg = ControlConfig(method="whole_arm_v")
    ob = Obstacle("hand0", (0.3, 0.5, 0.5), v_cell_m_s=(0.0, -2.0, 0.0))
    (moved,) = predicted([ob], cfg.hands.latency_s)
    assert moved.p_cell_m == pytest.approx((0.3, 0.5 - 2.0 * cfg.hands.latency_s, 0.5))
    kin = model.kinematics(Q_MID, np.zeros(6))
    (now,) = pairs_of(model, kin, [ob], ControlConfig(method="whole_arm"))
    (later,) = pairs_of(model, kin, [ob], cfg)
    assert later[0].d_m != now[0].d_m


def test_no_point_closes_on_a_moving_hand_faster_than_the_bound(rng, model):
    """Hands at 0.5–2 m/s: the command's approach of every guarded point is at most its bound
    less the hand's closing speed (or it backs off); where no command can, the law brakes."""
    cfg = ControlConfig(method="whole_arm_v")
    law = LAWS["whole_arm_v"]
    braked = held = 0
    for _ in range(600):
        q, dq, hand, goal = _case(rng, model, rng.uniform(0.5, 2.0))
        kin, x = _input(model, law, q, dq, [hand], goal, cfg)
        out = law.solve(model, x, cfg)
        g = whole_arm.Guarded.of(kin, [hand], x.pairs, x.bands, cfg)
        if out.brake:
            braked += 1
            assert not out.solved and "back off" in out.brake
            continue
        limit = moving_hands(g, x, cfg)
        assert np.all(limit.A @ out.dq_rad_s <= limit.u + TOL_M_S)
        for pr, u in zip(g.pairs, limit.u):
            c = closing_speed_m_s(pr, hand, 0.0)  # the estimate: σ is in the distance
            bound = whole_arm.approach_bound(pr.d_m - margin_m(hand, cfg), cfg)
            assert u == pytest.approx(max(bound - c, -cfg.hands.retreat_m_s))
            held += u < 0.0
    assert held > 50 and braked < 600  # cases that ask for backing off, and some solved


def test_a_still_hand_is_taken_nearer_by_its_uncertainty_never_as_closing(rng, model):
    """A hand that does not move, with the σ the velocity filter settles at (0.12 m/s): the
    bound is the whole-arm law's at the distance less √(σ_p² + (σ_v·L)²), never a demand to
    back off (as a closing speed of 0.12 m/s it was, everywhere inside dAT)."""
    cfg = ControlConfig(method="whole_arm_v")
    margin = math.hypot(0.0015, 0.12 * cfg.hands.latency_s)
    inside = 0
    for _ in range(200):
        q, dq, hand, goal = _case(rng, model)
        hand = dataclasses.replace(hand, p_sigma_m=0.0015, v_sigma_m_s=0.12)
        assert margin_m(hand, cfg) == pytest.approx(margin)
        kin, x = _input(model, LAWS["whole_arm_v"], q, dq, [hand], goal, cfg)
        g = whole_arm.Guarded.of(kin, [hand], x.pairs, x.bands, cfg)
        limit = moving_hands(g, x, cfg)
        assert np.all(limit.u >= 0.0)
        for pr, u in zip(g.pairs, limit.u):
            assert u == pytest.approx(whole_arm.approach_bound(pr.d_m - margin, cfg))
            inside += pr.d_m < cfg.tree.d_at_m
    assert inside > 20  # pairs inside dAT, where u(d) < 0.12 m/s


def test_the_arm_goes_round_a_hand_held_still_on_its_path():
    """Lock-step, through the tracker and the hand filter as the cell has them: a hand held
    2 cm above the triangle's A–B side. The arm goes round it in avoidance and past it, with
    no contact (with σ_v taken as a closing speed it stopped short of dAT and stayed)."""
    hand = tuple((a + b) / 2 for a, b in zip(TRI_A, TRI_B))
    hand = (hand[0], hand[1], hand[2] + 0.02)
    still = KeyframeHand((Keyframe(0.0, hand), Keyframe(60.0, hand)))
    scn = Scenario("held", triangle_task(), ControlConfig(method="whole_arm_v"), TRI_A, None, 8.0)
    tr = run(scn, tracking=Tracking((TrackedHand(lambda: still),))).trace
    past = [t for t, p in zip(tr.t_s, tr.p_tcp) if p[0] < hand[0] - 0.25]
    assert past, f"the TCP got no further than x = {min(p[0] for p in tr.p_tcp):.3f} m"
    before = tr.mode[: tr.t_s.index(past[0])]
    assert {"avoid", "avoid_imminent"} & set(before), set(before)
    assert not any(tr.in_contact)
    assert min(tr.gt_distance_m) > 0.05


def _hand_below(model, kin, cfg, gap_m, v_up_m_s):
    """A hand straight below the TCP, closing at `v_up_m_s`, placed so that its dRO, as `cfg`'s
    law measures it (predicted forward), is dACT + `gap_m`."""
    tcp = np.array(kin.p_cell_tcp)
    lo, hi = 0.0, 0.6
    for _ in range(40):  # bisect the depth below the TCP
        depth = 0.5 * (lo + hi)
        ob = Obstacle("hand0", tuple(tcp - (0.0, 0.0, depth)), v_cell_m_s=(0.0, 0.0, v_up_m_s))
        d = pairs_of(model, kin, [ob], cfg)[0][0].d_m
        lo, hi = (depth, hi) if d < cfg.tree.d_act_m + gap_m else (lo, depth)
    return ob, d


def test_free_drive_begins_where_a_closing_hand_will_be_once_the_arm_stands_still(model):
    """dRO 3 cm outside dACT, the hand closing at 1 m/s, the arm's base joint at 0.4 rad/s: it
    needs 0.11 s to stand still, in which the hand closes 11 cm, so free-drive begins now. Not
    for an arm at rest (0.014 s: 1.4 cm), a still hand, or the still-hands law."""
    moving, still = np.array([0.4, 0, 0, 0, 0, 0.0]), np.zeros(6)
    cfg = ControlConfig()
    assert cfg.method == "whole_arm_v"
    t = (
        cfg.arm.lag_s
        + 0.4 / cfg.arm.a_stop_rad_s2[0]
        + cfg.arm.a_stop_rad_s2[0] / cfg.arm.j_stop_rad_s3[0]
    )
    assert stop_time_s(model.kinematics(Q_MID, moving), cfg) == pytest.approx(t)
    cases = (
        ("whole_arm_v", moving, 1.0, True),
        ("whole_arm_v", still, 1.0, False),
        ("whole_arm_v", moving, 0.0, False),
        ("whole_arm_v", moving, -1.0, False),  # moving away
        ("whole_arm_v_ssm", moving, 1.0, True),
        ("whole_arm", moving, 1.0, False),
    )
    for method, dq, v, freedrive in cases:
        c = ControlConfig(method=method)
        kin = model.kinematics(Q_MID, dq)
        hand, d = _hand_below(model, kin, c, 0.03, v)
        assert d == pytest.approx(c.tree.d_act_m + 0.03, abs=1e-4)
        decision = Supervisor(c, model).tick(kin, None, [hand])
        assert (decision.mode is Mode.FREEDRIVE) is freedrive, (method, dq[0], v, decision)


# --- the comparison methods -----------------------------------------------------------------


def test_stop_at_dat_brakes_for_a_hand_inside_dat_only(model):
    kin = model.kinematics(Q_MID, np.zeros(6))
    goal = Goal(tuple(kin.p_cell_tcp + np.array([0.1, 0.0, 0.0])))
    for gap, brakes in ((0.15, True), (0.4, False)):
        core = ControlCore(ControlConfig(method="stop_at_dat"))
        hand = Obstacle("hand0", tuple(kin.p_cell_tcp + np.array([0.0, gap, 0.0])))
        _, d, cmd = core.step(Q_MID, np.zeros(6), goal, [hand])
        assert bool(cmd.note) == brakes, (gap, cmd.note, d)


def test_radial_apf_never_calls_a_hand_imminent(rng, model):
    core = ControlCore(ControlConfig(method="apf_radial"))
    kin = model.kinematics(Q_MID, np.zeros(6))
    goal = Goal(tuple(kin.p_cell_tcp + np.array([0.3, 0.0, 0.0])))
    hand = Obstacle("hand0", tuple(kin.p_cell_tcp + np.array([0.12, 0.0, 0.0])))  # dead ahead
    modes = {core.step(Q_MID, np.zeros(6), goal, [hand])[1].mode.value for _ in range(5)}
    assert modes == {"avoid"}
    paper = ControlCore(ControlConfig(method="paper"))
    assert paper.step(Q_MID, np.zeros(6), goal, [hand])[1].mode.value == "avoid_imminent"


def test_every_method_steps_a_core(model):
    kin = model.kinematics(Q_MID, np.zeros(6))
    goal = Goal(tuple(kin.p_cell_tcp + np.array([0.1, 0.0, 0.0])))
    hand = Obstacle(
        "hand0", tuple(kin.p_cell_tcp + np.array([0.0, 0.25, 0.0])), v_cell_m_s=(0.0, -1.0, 0.0)
    )
    for method in METHODS:
        core = ControlCore(ControlConfig(method=method), model)
        for _ in range(3):
            _, d, cmd = core.step(Q_MID, np.zeros(6), goal, [hand])
        assert np.all(np.isfinite(cmd.dq_rad_s)), method
        assert d.mode.value in ("position", "avoid", "avoid_imminent"), (method, d)
