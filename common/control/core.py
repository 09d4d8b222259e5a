"""One control step: the behaviour tree picks the mode, the control law computes the command.

`Supervisor` and `Controller` are separate because the distributed cell runs them in separate
processes; `ControlCore` chains them for the lock-step simulator, the benchmarks and the tests.
Nothing here opens a session, reads a clock or logs: inputs (and the time step) in, decision and
command out. The law is the one `ControlConfig.method` names (common/control/laws.py: the
`Law` protocol of common/control/law.py); what every law shares is here.

State, and where it lives:

* the Supervisor: the free-drive latch (set below dACT; released only after dRO > dDCT on fresh
  data for `freedrive_release_s`; a protective stop does not clear it) and each hand's hysteresis
  band (common/control/bands.py);
* the Controller: the held tool orientation — re-latched whenever the controller is not driving
  the arm (free-drive, a stop), so after free-drive the orientation the person left is the one
  held, with no reset to call — the speed ramp after free-drive (`resume_ramp_s`), and the
  command shaper's state (common/control/shaper.py). It classifies every hand by the
  Supervisor's band when the Decision carries it, by the same rule on its own state otherwise.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from common.arm_geometry import Pair
from common.config import ControlConfig
from common.control import apf, bands
from common.control.apf import Obstacle, ObstacleType, Repulsion
from common.control.bands import OUTSIDE, Band
from common.control.law import LawInput
from common.control.laws import law_for
from common.control.paper import POLYLINE
from common.control.planes import table_limit
from common.control.shaper import REST, JointShaper, ShaperState
from common.control.tree import TreeInput, build_tree
from common.control.vec3 import (
    ZERO,
    Vec3,
    check_finite3,
    clamp_norm,
    norm,
    vec,
)
from common.modes import Mode
from common.robot_model import N_JOINTS, Q_SEED_RAD, Kinematics, UR10Model, finite_array


@dataclass(frozen=True, slots=True)
class Goal:
    """Where the TCP should be, cell frame."""

    p_cell_m: Vec3
    v_cell_m_s: Vec3 = ZERO  # feed-forward ẋG of eq. (2)

    def __post_init__(self) -> None:
        check_finite3("Goal.p_cell_m:", self.p_cell_m)
        check_finite3("Goal.v_cell_m_s:", self.v_cell_m_s, "m/s")


@dataclass(frozen=True, slots=True)
class Decision:
    """The supervisor's output for one robot."""

    mode: Mode
    d_ro_m: float  # robot → nearest hand (see ControlConfig for the method's distance), inf without
    hand: str | None  # nearest hand
    reason: str
    bands: Mapping[str, Band] = field(default_factory=dict)  # every hand's hysteresis band


@dataclass(frozen=True, slots=True)
class Command:
    """The controller's output: what to send, and the terms that produced it (for telemetry)."""

    dq_rad_s: np.ndarray  # (6,) joint velocities to send (shaped); zero in free-drive
    mode: Mode
    v_cell_tcp_cmd: Vec3  # Cartesian TCP velocity the law asked for (m/s)
    f_rep: Vec3  # summed repulsion of the obstacles in the zone (m/s, see apf)
    weight: float  # null-space blend weight w of eq. (13)/(16), 0 in position mode
    repulsions: tuple[Repulsion, ...]
    cond: float = 1.0
    scale: float = 1.0
    limited: bool = False
    dq_law_rad_s: np.ndarray | None = None  # (6,) the law's command before shaping; None: zero
    braking: bool = False  # shaped at the stop limits (a stop, or just out of one)
    note: str = ""  # why the law braked the arm (LawOutput.brake), for logs and telemetry


def pairs_of(
    model: UR10Model, kin: Kinematics, obstacles: Sequence[Obstacle], cfg: ControlConfig
) -> list[tuple[Pair, ...]]:
    """Per obstacle, its pairs nearest first, as the configured law measures them (the first
    pair's distance is its dRO)."""
    return law_for(cfg).pairs(model, kin, obstacles, cfg)


def warm_up(model: UR10Model, cfg: ControlConfig) -> None:
    """Build now what the configured law builds on its first use (the link hulls of the hand
    distances take a quarter of a second, more on a loaded machine), so that a service's first
    control step is as fast as every later one. A service calls it before it declares itself
    alive: its loop puts its heartbeat, and a first step that stalled the loop would read as a
    hung service and stop the robot."""
    kin = model.kinematics(Q_SEED_RAD, np.zeros(N_JOINTS))
    pairs_of(model, kin, [Obstacle("warm-up", (0.0, 0.0, 10.0))], cfg)


def _v_pc(kin: Kinematics, goal: Goal | None, cfg: ControlConfig) -> Vec3:
    """vPC as the law will clamp it (the heading fallback and the whole-arm reference)."""
    if goal is None:
        return ZERO
    v = apf.position_velocity(vec(kin.p_cell_tcp), goal.p_cell_m, goal.v_cell_m_s, cfg)
    return clamp_norm(v, cfg.task.v_tcp_max_m_s)


def update_bands(
    prev: Mapping[str, Band],
    kin: Kinematics,
    goal: Goal | None,
    obstacles: Sequence[Obstacle],
    pairs: Sequence[Sequence[Pair]],
    cfg: ControlConfig,
) -> dict[str, Band]:
    """Every hand's band after this sample (hands not in `obstacles` are forgotten)."""
    reach = bands.reach_m(cfg)
    near = [j for j, prs in enumerate(pairs) if prs[0].d_m < reach]
    angles = [math.pi / 2] * len(obstacles)
    if near:
        v_pc = _v_pc(kin, goal, cfg)
        for j, angle in zip(near, law_for(cfg).angles(kin, v_pc, obstacles, pairs, near, cfg)):
            angles[j] = angle
    return {
        ob.id: bands.update(prev.get(ob.id, OUTSIDE), prs[0].d_m, angles[j], cfg)
        for j, (ob, prs) in enumerate(zip(obstacles, pairs))
    }


def nearest_of(
    obstacles: Sequence[Obstacle], pairs: Sequence[Sequence[Pair]]
) -> tuple[Obstacle | None, Pair | None]:
    best, best_pair = None, None
    for ob, prs in zip(obstacles, pairs):
        if best_pair is None or prs[0].d_m < best_pair.d_m:
            best, best_pair = ob, prs[0]
    return best, best_pair


class Supervisor:
    """The Fig. 2 tree for one robot, with its free-drive latch and the hands' bands."""

    def __init__(self, cfg: ControlConfig, model: UR10Model | None = None) -> None:
        self.cfg = cfg
        self.model = model
        self.tree = build_tree(cfg)
        self.mode = Mode.POSITION
        self.latched = False  # free-drive latch
        self.bands: dict[str, Band] = {}
        self._clear_s = 0.0  # how long dRO > dDCT has held on fresh data, while latched
        self.silent_s = 0.0  # how long a latched free-drive has been held through a hand fault

    def tick(
        self,
        kin: Kinematics,
        goal: Goal | None,
        obstacles: Sequence[Obstacle],
        fault: str | None = None,
        pairs: Sequence[Sequence[Pair]] | None = None,
        dt_s: float | None = None,
        hand_fault: str | None = None,
    ) -> Decision:
        """Mode from the nearest obstacle; `fault` (stale/invalid inputs) forces protective stop.

        `hand_fault` is a fault of the hands alone (one silent, or tracked implausibly): a
        protective stop like `fault`, except while free-drive is latched. A person gripping the
        arm is often hidden from the tracker, and a compliant arm does not move by itself, so
        the latch holds through it (the arm going stiff under the hand and back is the worse
        answer); it is told in the reason, and `silent_s` says for how long. Either fault keeps
        the latch and restarts its release, which needs fresh data.

        `pairs` may carry `pairs_of(...)` already computed for this step; `dt_s` is the time
        since the previous tick (default: the control period).
        """
        cfg = self.cfg
        dt = cfg.dt_s if dt_s is None else dt_s
        if pairs is None:
            if self.model is None:
                self.model = UR10Model()
            pairs = pairs_of(self.model, kin, obstacles, cfg)
        ob, pr = nearest_of(obstacles, pairs)
        d = pr.d_m if pr is not None else math.inf
        if fault is None and hand_fault is None:
            self.bands = update_bands(self.bands, kin, goal, obstacles, pairs, cfg)
            if self.latched:
                self._clear_s = self._clear_s + dt if d > cfg.tree.d_dct_m else 0.0
                if self._clear_s >= cfg.tree.freedrive_release_s and d > cfg.tree.d_dct_m:
                    self.latched = False
            if (
                not self.latched
                and ob is not None
                and pr is not None
                and law_for(cfg).entry_distance_m(d, ob, pr, kin, cfg) < cfg.tree.d_act_m
            ):
                self.latched, self._clear_s = True, 0.0
        else:
            # Stale or invalid data says nothing about the hand: the latch and the bands stay,
            # and the release must start again on fresh data.
            self._clear_s = 0.0
        held = fault is None and hand_fault is not None and self.latched
        self.silent_s = self.silent_s + dt if held else 0.0
        stop_for = fault or (None if held else hand_fault)
        band = self.bands.get(ob.id, OUTSIDE) if ob is not None else OUTSIDE
        mode = self.tree.tick(TreeInput(d, stop_for, self.latched, band.avoiding, band.imminent))
        assert mode is not None  # the last branch always answers
        if mode is Mode.PROTECTIVE_STOP:
            reason = stop_for or ""
        elif held:
            reason = f"free-drive held through {hand_fault} ({self.silent_s:.1f} s)"
        elif ob is None or pr is None:
            reason = "no hand"
        elif pr.link == POLYLINE:
            reason = f"{ob.id} at {d:.3f} m"
        else:
            reason = f"{ob.id} at {d:.3f} m from {pr.link}"
        self.mode = mode
        return Decision(mode, d, ob.id if ob is not None else None, reason, self.bands)


def bands_from_wire(mode: Mode, hand: str | None) -> dict[str, Band]:
    """What a mode received over the wire says about the band of the hand it names."""
    if hand is None or mode not in (Mode.AVOID, Mode.AVOID_IMMINENT):
        return {}
    return {hand: Band(True, mode is Mode.AVOID_IMMINENT)}


class Controller:
    """The control law for one robot, with the tool-orientation hold and the command shaper.

    The law acts on every obstacle in the zone, whatever mode the decision carries, so a
    controller that has a fresher hand than its supervisor still avoids it; and it brakes to zero
    at the stop limit while any obstacle is inside dACT, before the supervisor's free-drive
    arrives.
    """

    def __init__(self, model: UR10Model, cfg: ControlConfig) -> None:
        self.model = model
        self.cfg = cfg
        self.shaper = JointShaper(cfg)
        self.state: ShaperState = REST
        self.bands: dict[str, Band] = {}
        self._R_hold: np.ndarray | None = None
        self._resumed_s = math.inf  # time since the controller last began to drive again

    def _classify(
        self,
        kin: Kinematics,
        decision: Decision,
        goal: Goal | None,
        obstacles: Sequence[Obstacle],
        pairs: Sequence[Sequence[Pair]],
    ) -> dict[str, Band]:
        given = decision.bands
        missing = [j for j, ob in enumerate(obstacles) if ob.id not in given]
        own = {ob.id: given[ob.id] for ob in obstacles if ob.id in given}
        if missing:
            own.update(
                update_bands(
                    self.bands,
                    kin,
                    goal,
                    [obstacles[j] for j in missing],
                    [pairs[j] for j in missing],
                    self.cfg,
                )
            )
        self.bands = own
        return own

    def stop(self, dt_s: float | None = None) -> np.ndarray:
        """Brake the last command to zero at the stop limit (no usable inputs); the command."""
        dt = self.cfg.dt_s if dt_s is None else dt_s
        self.state = self.shaper.step(self.state, (), dt, stop=True)
        return np.array(self.state.dq_rad_s)

    def command(
        self,
        kin: Kinematics,
        decision: Decision,
        goal: Goal | None,
        obstacles: Sequence[Obstacle],
        pairs: Sequence[Sequence[Pair]] | None = None,
        dt_s: float | None = None,
    ) -> Command:
        """The command for this step; `dt_s` is the time since the previous one (default: the
        control period), which the shaper and the speed ramp advance by."""
        cfg = self.cfg
        dt = cfg.dt_s if dt_s is None else dt_s
        if pairs is None:
            pairs = pairs_of(self.model, kin, obstacles, cfg)
        d_min = min((prs[0].d_m for prs in pairs), default=math.inf)
        zone = self._classify(kin, decision, goal, obstacles, pairs)
        mode = decision.mode
        driving = mode not in (Mode.FREEDRIVE, Mode.PROTECTIVE_STOP) and goal is not None
        if not driving or d_min < cfg.tree.d_act_m:
            # Not driving: the pose the arm is in (pushed there by a person, or stopped) is the
            # one to hold when driving resumes; after free-drive at a ramped speed (after a stop
            # the shaper alone: on a loaded host a stop on late data is routine, and a ramp after
            # each would keep the arm at a crawl).
            self._R_hold = kin.R_cell_tcp.copy()
            if mode is Mode.FREEDRIVE:
                self._resumed_s = 0.0
                self.state = REST  # the servo is off; speed mode resumes from rest
                dq = np.zeros(6)
            else:
                dq = self.stop(dt)
            return Command(dq, mode, ZERO, ZERO, 0.0, (), braking=self.state.braking)
        assert goal is not None  # driving
        if self._R_hold is None:
            self._R_hold = kin.R_cell_tcp.copy()
        self._resumed_s += dt
        ramp = (
            1.0
            if cfg.task.resume_ramp_s <= 0.0
            else min(1.0, self._resumed_s / cfg.task.resume_ramp_s)
        )
        table = table_limit(self.model, kin, cfg)
        law = law_for(cfg).solve(
            self.model,
            LawInput(
                kin,
                goal.p_cell_m,
                goal.v_cell_m_s,
                obstacles,
                pairs,
                zone,
                self._R_hold,
                ramp,
                d_min,
                table,
            ),
            cfg,
        )
        # The shaped command lags the law's; where the lag itself would carry a link toward a
        # hand faster than this step allows (the law's command changed: a new waypoint, a hand
        # come closer), it catches up at the stop limits.
        if law.brake:  # no command the law can give keeps the arm safe: brake to zero
            dq = self.stop(dt)
            return Command(
                dq, mode, law.v_cell_tcp_cmd, law.f_rep, law.weight, law.repulsions,
                law.cond, law.scale, True, None, self.state.braking, law.brake,
            )  # fmt: skip
        hard = law.violated_by(self.state.dq_rad_s) or table.violated_by(self.state.dq_rad_s)
        dq_law, limited = law.dq_rad_s, law.limited
        s = table.scale_to(dq_law)  # a law that does not hold the table's rows itself
        if s < 1.0 - 1e-9:
            dq_law, limited = dq_law * s, True
        # No point of the arm moves faster than the TCP may: robot_io's gate stops a command
        # that would (common/control/gate.py), and the whole-arm law, bending links round a
        # hand, can ask an elbow for more than its TCP. A uniform scale keeps the direction and
        # every approach bound the law met (they are upper bounds of at least zero).
        fastest = self.model.max_point_speed_m_s(kin.q_rad, dq_law)
        if fastest > cfg.task.v_tcp_max_m_s:
            dq_law = dq_law * (cfg.task.v_tcp_max_m_s / fastest)
            limited = True
        self.state = self.shaper.step(self.state, dq_law.tolist(), dt, hard=hard)
        return Command(
            np.array(self.state.dq_rad_s),
            mode,
            law.v_cell_tcp_cmd,
            law.f_rep,
            law.weight,
            law.repulsions,
            law.cond,
            law.scale,
            limited,
            dq_law,
            self.state.braking,
        )


class ControlCore:
    """Supervisor + controller for one robot, as the lock-step simulator runs them."""

    def __init__(self, cfg: ControlConfig, model: UR10Model | None = None) -> None:
        self.cfg = cfg
        self.model = model or UR10Model()
        self.supervisor = Supervisor(cfg, self.model)
        self.controller = Controller(self.model, cfg)

    def step(
        self,
        q_rad: np.ndarray,
        dq_rad_s: np.ndarray,
        goal: Goal | None,
        obstacles: Sequence[Obstacle],
        fault: str | None = None,
        dt_s: float | None = None,
    ) -> tuple[Kinematics, Decision, Command]:
        """One full control step. Non-finite q or dq raise ValueError (refused, nothing sent)."""
        kin = self.model.kinematics(q_rad, dq_rad_s)
        pairs = pairs_of(self.model, kin, obstacles, self.cfg)
        decision = self.supervisor.tick(kin, goal, obstacles, fault, pairs, dt_s)
        return kin, decision, self.controller.command(kin, decision, goal, obstacles, pairs, dt_s)


__all__ = [
    "Command",
    "ControlCore",
    "Controller",
    "Decision",
    "Goal",
    "Mode",
    "Obstacle",
    "ObstacleType",
    "Supervisor",
    "bands_from_wire",
    "finite_array",
    "norm",
    "pairs_of",
    "warm_up",
]
