"""The paper's law: eqs. (1)–(16) at the TCP, the tool orientation held, damped least squares.

dRO is measured from the hand's centre to the nearest point xR of the polyline tool0 → wrist
joints → elbow (`Kinematics.body_cell`). The paper measures it from the TCP; with the tool held,
a hand level with or above the flange reaches the wrist links first (MuJoCo's ground truth shows
contacts at dRO ≈ 12 cm when only the TCP is guarded), so xR is that polyline's nearest point;
where the TCP is nearest this is the paper's dRO exactly. The law still acts through the TCP
velocity (eqs. 12–16 blend it), inverted by the damped least squares of common/robot_model.py.
The equations, and the choices where the paper is ambiguous, are in common/control/apf.py.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pinocchio as pin

from common.arm_geometry import Pair
from common.config import ControlConfig
from common.control import apf
from common.control.apf import Obstacle
from common.control.bands import OUTSIDE
from common.control.law import LawInput, LawOutput
from common.control.vec3 import ZERO, Vec3, add, clamp_norm, closest_on_polyline, sub, unit, vec
from common.robot_model import Kinematics, UR10Model

POLYLINE = "tool0-elbow"  # the guarded polyline, as a Pair's link name


def closest_points(kin: Kinematics, obstacles: Sequence[Obstacle]) -> list[tuple[Vec3, float]]:
    """For each obstacle, the nearest point xR of the guarded polyline and its distance dRO."""
    body = kin.body_cell
    return [closest_on_polyline(body, ob.p_cell_m) for ob in obstacles]


def polyline_pairs(kin: Kinematics, obstacles: Sequence[Obstacle]) -> list[tuple[Pair, ...]]:
    """Per hand, one Pair: the nearest point xR of the polyline and the centre distance dRO."""
    out: list[tuple[Pair, ...]] = []
    for ob, (x, d) in zip(obstacles, closest_points(kin, obstacles)):
        n = unit(sub(ob.p_cell_m, x)) or (0.0, 0.0, 1.0)
        out.append((Pair(POLYLINE, 6, d, x, n),))
    return out


class PaperLaw:
    """The TCP law of eqs. (1)–(16) (see the module notes)."""

    name = "paper"

    def pairs(
        self, model: UR10Model, kin: Kinematics, obstacles: Sequence[Obstacle], cfg: ControlConfig
    ) -> list[tuple[Pair, ...]]:
        return polyline_pairs(kin, obstacles)

    def angles(
        self,
        kin: Kinematics,
        v_pc: Vec3,
        obstacles: Sequence[Obstacle],
        pairs: Sequence[Sequence[Pair]],
        near: Sequence[int],
        cfg: ControlConfig,
    ) -> list[float]:
        """Fig. 3 at the TCP's heading (its velocity, the commanded one at rest) and xR → hand."""
        h = apf.heading(vec(kin.v_cell_tcp), v_pc, cfg)
        return [
            apf.obstacle_angle_rad(h, sub(obstacles[j].p_cell_m, pairs[j][0].p_cell)) for j in near
        ]

    def entry_distance_m(
        self, d_m: float, ob: Obstacle, pair: Pair, kin: Kinematics, cfg: ControlConfig
    ) -> float:
        return d_m

    def solve(self, model: UR10Model, x: LawInput, cfg: ControlConfig) -> LawOutput:
        kin = x.kin
        p_tcp, v_tcp = vec(kin.p_cell_tcp), vec(kin.v_cell_tcp)
        v_pc = apf.position_velocity(p_tcp, x.p_goal_m, x.v_goal_m_s, cfg)
        heading = apf.heading(v_tcp, v_pc, cfg)
        p_base = vec(kin.p_cell_base)
        repulsions = []
        for ob, prs in zip(x.obstacles, x.pairs):
            band = x.bands.get(ob.id, OUTSIDE)
            if band.avoiding:
                x_r = prs[0].p_cell
                repulsions.append(
                    apf.repulsion(x_r, heading, x.p_goal_m, p_base, ob, cfg, p_tcp, band.kind)
                )
        if repulsions:
            f_rep = ZERO
            for r in repulsions:
                f_rep = add(f_rep, r.f_rep)
            v, w = apf.avoidance_velocity(v_pc, v_tcp, f_rep, x.d_min_m, cfg)
        else:
            v, w, f_rep = v_pc, 0.0, ZERO
        v = clamp_norm(v, cfg.task.v_tcp_max_m_s * x.speed_scale)
        omega = cfg.task.k_ori_per_s * pin.log3(x.R_hold @ kin.R_cell_tcp.T)
        n_omega = float(math.hypot(*omega))
        w_max = cfg.task.w_tcp_max_rad_s * x.speed_scale
        if n_omega > w_max:
            omega = omega * (w_max / n_omega)
        twist = np.array((v[0], v[1], v[2], omega[0], omega[1], omega[2]))
        sol = model.solve(kin, twist, cfg)
        return LawOutput(
            sol.dq_rad_s, v, f_rep, w, tuple(repulsions), sol.cond, sol.scale, sol.limited
        )


__all__ = ["POLYLINE", "PaperLaw", "closest_points", "polyline_pairs"]
