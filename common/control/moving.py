"""The whole-arm law for hands that move: each hand predicted forward, the approach bound on the
relative velocity.

The whole-arm law (whole_arm.py) takes the hands as still: no guarded point may approach a hand
faster than u(d). A reaching hand moves at up to 2 m/s (ISO 13855), and the cell reacts to a
hand sample only after the pipeline's latency (hand sample → arm acting, 39–45 ms by
common/latency_budget.py). So here

* every hand is predicted forward by `hands.latency_s` along its velocity before it is measured
  against the arm (the tree's dRO included): the reaction time is in every distance;
* the bound is on the closing speed, nᵀ(P q̇ − v_h) ≤ u(d): the hand's estimated speed toward
  the point (never less than zero) is taken off the point's budget, down to asking the point to
  back off at up to `retreat_m_s`. Where no command meets that (a joint at its limit, several
  hands), the QP is infeasible: the arm brakes to zero at the stop limits, and the law says why
  (`LawOutput.brake`);
* free-drive begins where a closing hand will be once the arm stands still
  (`entry_distance_m`): dRO less the hand's closing speed times the arm's stopping time;
* the estimate's uncertainty is a distance, not a speed: each pair's distance in u(d) is taken
  `sigma_factor` standard deviations of the predicted position nearer, σ = √(σ_p² + (σ_v·L)²)
  with L the latency (`margin_m`). Why not σ_v added to the closing speed, as an upper bound of
  it: a velocity filter's error does not last — within its time constant (tens of ms, about L)
  the samples show the motion it missed — so what an error in v costs is where the hand is
  when the arm acts, σ_v·L, not a speed for ever. Taken as a speed it never went away: the
  velocity filter's σ_v of a hand that does not move settles at 0.12 m/s (its process noise,
  common/hand_motion.py), more than u allows inside dAT (0.05 m/s), so the arm stopped short of
  the zone in front of a still hand on its path, never entered avoidance, and stalled there
  for good (tests/test_moving_ssm.py runs that hand). Taken as a distance it is 5–6 mm for a
  tracked hand and 9 cm for one just seen again (σ_v is then the 2 m/s prior).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

from common.arm_geometry import Pair
from common.config import ControlConfig
from common.control import qp, whole_arm
from common.control.apf import Obstacle
from common.control.law import LawInput, LawOutput
from common.control.vec3 import add, scale
from common.robot_model import Kinematics, UR10Model


def predicted(obstacles: Sequence[Obstacle], latency_s: float) -> list[Obstacle]:
    """Each obstacle where it will be after `latency_s` at its velocity."""
    return [
        ob if latency_s == 0.0 or not any(ob.v_cell_m_s)
        else dataclasses.replace(ob, p_cell_m=add(ob.p_cell_m, scale(latency_s, ob.v_cell_m_s)))
        for ob in obstacles
    ]  # fmt: skip


def closing_speed_m_s(pair: Pair, ob: Obstacle, sigma_factor: float) -> float:
    """How fast `ob` comes at the pair's closest point, m/s (≥ 0): −nᵀv_h, plus `sigma_factor`
    times its σ (the SSM layer's v_h; the approach bound takes the estimate alone)."""
    n, v = pair.n_cell, ob.v_cell_m_s
    toward = -(n[0] * v[0] + n[1] * v[1] + n[2] * v[2])
    return max(0.0, toward + sigma_factor * ob.v_sigma_m_s)


def margin_m(ob: Obstacle, cfg: ControlConfig) -> float:
    """How much nearer than predicted the approach bound takes `ob`, m: `sigma_factor` σ of its
    position after the latency, √(σ_p² + (σ_v·L)²) (see the module notes)."""
    h = cfg.hands
    return h.sigma_factor * math.hypot(ob.p_sigma_m, ob.v_sigma_m_s * h.latency_s)


def stop_time_s(kin: Kinematics, cfg: ControlConfig) -> float:
    """How long the arm takes to stand still from its joint velocities, s: the command-to-motion
    lag, then each joint braked at its stop limit, the jerk limit's ramp included (the
    shaper's stop, `[robot.arm]`); the slowest joint's."""
    arm = cfg.arm
    return arm.lag_s + max(
        abs(float(w)) / a + a / j
        for w, a, j in zip(kin.dq_rad_s, arm.a_stop_rad_s2, arm.j_stop_rad_s3)
    )


def entry_distance_m(
    d_m: float, ob: Obstacle, pair: Pair, kin: Kinematics, cfg: ControlConfig
) -> float:
    """Where a closing hand will be, as dRO, once the arm stands still: `d_m` less its closing
    speed (estimate) times the arm's `stop_time_s`.

    Free-drive begins only once the arm stands still (robot_io holds it under servo, braking,
    until then), and a contact with an arm still braking under servo is one the robot caused.
    Judged on dRO alone, a hand that reached dACT at 1.1–1.4 m/s found the arm 80–112 ms later
    still braking from 0.35–0.48 rad/s (three of the four robot-caused contacts in seed 2027's
    1000 scenarios, docs/campaign.md). Judged where the hand will be when the arm can give way,
    free-drive starts that much sooner for a hand that closes fast, and no sooner for one
    that does not (a still hand, or one moving away: `d_m` itself).
    """
    c = closing_speed_m_s(pair, ob, 0.0)
    return d_m if c == 0.0 else d_m - c * stop_time_s(kin, cfg)


def moving_hands(g: whole_arm.Guarded, x: LawInput, cfg: ControlConfig) -> qp.ApproachLimit:
    """nᵀP q̇ ≤ max(u(d − margin) − closing speed, −retreat) for every guarded pair."""
    if not g.pairs:
        return qp.NO_APPROACH_LIMIT
    h = cfg.hands
    margins = [margin_m(ob, cfg) for ob in x.obstacles]
    u = whole_arm.approach_bounds([p.d_m - margins[j] for p, j in zip(g.pairs, g.owner)], cfg)
    rhs = [
        max(b - closing_speed_m_s(pr, x.obstacles[j], 0.0), -h.retreat_m_s)
        for b, pr, j in zip(u, g.pairs, g.owner)
    ]
    return qp.ApproachLimit(g.rows(), np.array(rhs))


class MovingHandsLaw(whole_arm.WholeArmLaw):
    """The whole-arm law with the hands' velocities (see the module notes)."""

    name = "whole_arm_v"

    def pairs(
        self, model: UR10Model, kin: Kinematics, obstacles: Sequence[Obstacle], cfg: ControlConfig
    ) -> list[tuple[Pair, ...]]:
        return super().pairs(model, kin, predicted(obstacles, cfg.hands.latency_s), cfg)

    def entry_distance_m(
        self, d_m: float, ob: Obstacle, pair: Pair, kin: Kinematics, cfg: ControlConfig
    ) -> float:
        return entry_distance_m(d_m, ob, pair, kin, cfg)

    def solve(self, model: UR10Model, x: LawInput, cfg: ControlConfig) -> LawOutput:
        return whole_arm.solve(model, x, cfg, moving_hands)


__all__ = [
    "MovingHandsLaw",
    "closing_speed_m_s",
    "entry_distance_m",
    "margin_m",
    "moving_hands",
    "predicted",
    "stop_time_s",
]
