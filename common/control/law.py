"""What a control law is: one protocol, one input, one output.

A law measures the hands against its guarded geometry (`pairs`), says how each near hand lies
against the heading its task would give (`angles`, for the type test of Fig. 3 and the bands),
and computes one step's joint velocities (`solve`). The controller (common/control/core.py)
owns everything around it that every law shares — the tree's decision, the held tool
orientation, the speed ramp after free-drive, the speed cap on every point of the arm and the
command shaper — and finds the law by one lookup (common/control/laws.py), never by
`if method == …`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from common.arm_geometry import Pair
from common.config import ControlConfig
from common.control.apf import Obstacle, Repulsion
from common.control.bands import Band
from common.control.qp import NO_APPROACH_LIMIT, ApproachLimit
from common.control.vec3 import Vec3
from common.robot_model import Kinematics, UR10Model


@dataclass(frozen=True, slots=True)
class LawInput:
    """One step's inputs: the arm, the task, the hands as the law measured them."""

    kin: Kinematics
    p_goal_m: Vec3  # cell frame
    v_goal_m_s: Vec3  # feed-forward ẋG of eq. (2)
    obstacles: Sequence[Obstacle]
    pairs: Sequence[Sequence[Pair]]  # per obstacle, the law's `pairs`, nearest first
    bands: Mapping[str, Band]  # every hand's hysteresis band (common/control/bands.py)
    R_hold: np.ndarray  # (3, 3) the tool orientation to hold, cell frame
    speed_scale: float  # ∈ [0, 1]: the task's speed limits scaled (the ramp after free-drive)
    d_min_m: float  # the nearest hand's dRO (inf: none)
    limits: ApproachLimit = NO_APPROACH_LIMIT  # rows every law must meet (the table, planes.py)


@dataclass(frozen=True, slots=True)
class LawOutput:
    """One step of a law: the joint velocities and what produced them (for telemetry)."""

    dq_rad_s: np.ndarray  # (6,) before the controller's point-speed cap and shaping
    v_cell_tcp_cmd: Vec3  # the TCP velocity the task asked for, m/s
    f_rep: Vec3  # the summed repulsion of the hands in the zone, m/s
    weight: float  # the null-space blend weight w of eqs. (13)/(16) (the largest, whole arm)
    repulsions: tuple[Repulsion, ...]  # per hand in the zone
    cond: float  # condition number of the TCP Jacobian
    scale: float  # the singularity slow-down factor ∈ [0, 1]
    limited: bool  # a bound or a constraint shaped the command (or the solver failed)
    approach: ApproachLimit = field(default=NO_APPROACH_LIMIT)  # the step's approach bounds
    solved: bool = True  # False: the law's solver failed and the command is zero
    brake: str = ""  # why the arm must brake to zero at the stop limits ("": it need not)

    def violated_by(self, dq_rad_s: Sequence[float]) -> bool:
        """Whether `dq_rad_s` (e.g. the shaper's command, which lags the law's) would carry a
        guarded point toward its hand faster than this step allows."""
        return self.approach.violated_by(dq_rad_s)


class Law(Protocol):
    """A control method (see the module notes)."""

    name: str

    def pairs(
        self, model: UR10Model, kin: Kinematics, obstacles: Sequence[Obstacle], cfg: ControlConfig
    ) -> list[tuple[Pair, ...]]:
        """Per obstacle, its pairs nearest first; the first pair's distance is its dRO."""
        ...

    def angles(
        self,
        kin: Kinematics,
        v_pc: Vec3,
        obstacles: Sequence[Obstacle],
        pairs: Sequence[Sequence[Pair]],
        near: Sequence[int],
        cfg: ControlConfig,
    ) -> list[float]:
        """angle(vR, xRO) of Fig. 3, rad, for each obstacle index in `near`; `v_pc` is the
        position controller's TCP velocity (eq. 2, clamped)."""
        ...

    def entry_distance_m(
        self, d_m: float, ob: Obstacle, pair: Pair, kin: Kinematics, cfg: ControlConfig
    ) -> float:
        """The distance the tree's free-drive entry (dRO < dACT) judges for the nearest hand
        `ob` at dRO `d_m` (its nearest pair `pair`): `d_m` itself for a law that takes the hands
        as still."""
        ...

    def solve(self, model: UR10Model, x: LawInput, cfg: ControlConfig) -> LawOutput:
        """The joint velocities of one step."""
        ...


__all__ = ["Law", "LawInput", "LawOutput"]
