"""ISO/TS 15066 speed and separation monitoring, as an outer layer of any law.

The protective separation distance between a guarded point of the arm and a hand,

    S_p = S_h + S_r + S_s + C + Z_d + Z_r

with S_h = v_h·(T_r + T_s) (the person's travel while the arm reacts and stops), S_r = v_r·T_r
(the arm's travel before it reacts), S_s = v_r·T_lag + v_r²/(2a) (its stopping distance at
deceleration a after a delay T_lag), T_s = T_lag + v_r/a its stopping time, C the intrusion
distance and Z_d, Z_r the position uncertainties of the person and the arm (`SSMConfig`). For a
separation d (the hand sphere's surface to the link's hull) the largest speed toward the hand
that keeps d ≥ S_p solves that quadratic in v_r (`max_speed_m_s`); a point at a separation
below S_p(v_r = 0) must be still.

`SSMLayer` caps the inner law's command by one uniform factor, so that every guarded point of
every moving link approaches every hand no faster than its separation allows, and marks the
caps as approach bounds so that the shaper brakes at the stop limits to meet them. Distances
come from the hulls of every link whatever the inner law guards. This is a speed monitor in the
manner of the standard, not a certified safety function.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from common.arm_geometry import Pair
from common.config import ControlConfig, SSMConfig
from common.control import qp, whole_arm
from common.control.apf import Obstacle
from common.control.law import Law, LawInput, LawOutput
from common.control.moving import closing_speed_m_s
from common.control.vec3 import Vec3
from common.robot_model import Kinematics, UR10Model


def protective_separation_m(v_h_m_s: float, v_r_m_s: float, cfg: SSMConfig) -> float:
    """S_p for a person closing at `v_h_m_s` and a point of the arm approaching at `v_r_m_s`."""
    a, lag, t_r = cfg.stop_decel_m_s2, cfg.stop_lag_s, cfg.reaction_s
    t_s = lag + v_r_m_s / a
    s_h = v_h_m_s * (t_r + t_s)
    s_r = v_r_m_s * t_r
    s_s = v_r_m_s * lag + v_r_m_s * v_r_m_s / (2.0 * a)
    return s_h + s_r + s_s + cfg.intrusion_m + cfg.human_uncertainty_m + cfg.robot_uncertainty_m


def max_speed_m_s(d_m: float, v_h_m_s: float, cfg: SSMConfig) -> float:
    """The largest v_r ≥ 0 with S_p(v_h, v_r) ≤ d (0: none, the point must be still).

    S_p = v_r²/(2a) + β·v_r + γ with β = v_h/a + T_r + T_lag, γ = v_h·(T_r + T_lag) + C + Z_d
    + Z_r, so v_r = a·(−β + √(β² + 2(d − γ)/a))."""
    a, lag, t_r = cfg.stop_decel_m_s2, cfg.stop_lag_s, cfg.reaction_s
    beta = v_h_m_s / a + t_r + lag
    gamma = (
        v_h_m_s * (t_r + lag) + cfg.intrusion_m + cfg.human_uncertainty_m + cfg.robot_uncertainty_m
    )
    room = d_m - gamma
    if not room > 0.0:
        return 0.0
    return a * (-beta + math.sqrt(beta * beta + 2.0 * room / a))


def human_speed_m_s(pair: Pair, ob: Obstacle, cfg: ControlConfig) -> float:
    """v_h for one pair: the standard's figure, or the hand's own closing speed (+ σ)."""
    s = cfg.ssm
    if not s.measured:
        return s.human_speed_m_s
    return max(s.human_speed_floor_m_s, closing_speed_m_s(pair, ob, cfg.hands.sigma_factor))


def reach_m(cfg: ControlConfig) -> float:
    """Beyond this centre distance no point of the arm is slowed (the separation S_p needs at
    the fastest the arm moves, for the fastest person, plus the hand's radius)."""
    s = cfg.ssm
    v_h = max(s.human_speed_m_s, s.human_speed_floor_m_s, 2.0 if s.measured else 0.0)
    return (
        protective_separation_m(v_h, 2.0 * cfg.task.v_tcp_max_m_s, s) + cfg.whole_arm.hand_radius_m
    )


def caps(
    model: UR10Model, kin: Kinematics, obstacles: Sequence[Obstacle], cfg: ControlConfig
) -> qp.ApproachLimit:
    """nᵀP q̇ ≤ max_speed(separation, v_h) for every moving link within `reach_m` of a hand."""
    if not obstacles:
        return qp.NO_APPROACH_LIMIT
    reach = reach_m(cfg)
    geometry = model.geometry(cfg.whole_arm.hand_radius_m)
    pairs = geometry.pairs(kin.q_rad, [ob.p_cell_m for ob in obstacles], reach, moving_only=True)
    near: list[Pair] = []
    u: list[float] = []
    for ob, prs in zip(obstacles, pairs):
        for pr in prs:
            if pr.joints == 0 or pr.d_m >= reach:
                continue
            near.append(pr)
            u.append(max_speed_m_s(pr.clearance_m, human_speed_m_s(pr, ob, cfg), cfg.ssm))
    if not near:
        return qp.NO_APPROACH_LIMIT
    P = whole_arm.point_jacobians(kin, near)
    N = np.array([p.n_cell for p in near], dtype=float)
    return qp.ApproachLimit(np.einsum("mk,mkj->mj", N, P), np.array(u))


class SSMLayer:
    """An inner law with its command capped by speed and separation monitoring."""

    def __init__(self, inner: Law, name: str) -> None:
        self.inner = inner
        self.name = name

    def pairs(
        self, model: UR10Model, kin: Kinematics, obstacles: Sequence[Obstacle], cfg: ControlConfig
    ) -> list[tuple[Pair, ...]]:
        return self.inner.pairs(model, kin, obstacles, cfg)

    def angles(
        self,
        kin: Kinematics,
        v_pc: Vec3,
        obstacles: Sequence[Obstacle],
        pairs: Sequence[Sequence[Pair]],
        near: Sequence[int],
        cfg: ControlConfig,
    ) -> list[float]:
        return self.inner.angles(kin, v_pc, obstacles, pairs, near, cfg)

    def entry_distance_m(
        self, d_m: float, ob: Obstacle, pair: Pair, kin: Kinematics, cfg: ControlConfig
    ) -> float:
        return self.inner.entry_distance_m(d_m, ob, pair, kin, cfg)

    def solve(self, model: UR10Model, x: LawInput, cfg: ControlConfig) -> LawOutput:
        out = self.inner.solve(model, x, cfg)
        limit = caps(model, x.kin, x.obstacles, cfg)
        s = limit.scale_to(out.dq_rad_s)
        both = out.approach.stacked(limit)
        return LawOutput(
            out.dq_rad_s * s if s < 1.0 else out.dq_rad_s,
            out.v_cell_tcp_cmd,
            out.f_rep,
            out.weight,
            out.repulsions,
            out.cond,
            out.scale * s,
            out.limited or s < 1.0,
            both,
            out.solved,
            out.brake,
        )


__all__ = [
    "SSMLayer",
    "caps",
    "human_speed_m_s",
    "max_speed_m_s",
    "protective_separation_m",
    "reach_m",
]
