"""The controller: the APF law for every robot of the cell, publishing joint velocity commands.

Computes a command on every new RobotState, on every new sample of a hand near the robot (dRO
below `react_radius_m` at its last step: such a hand reaches the robot without waiting for its
next state), and at least at `rate_hz` while no new input comes. It commands zero unless its
inputs are fresh by the limits of `[freshness]`: the robot state, the supervisor's mode and every
hand once seen.

Why not on every hand sample: a hand farther than the law's reach (dAT + approach_range_m,
0.3 m) has no part in the command, and one beyond `react_radius_m` (0.5 m) cannot come within
that reach before the robot's next state (2 ms; a person's hand moves at most 2 m/s). With
eight hands at 250 Hz and four robots, acting on every sample was four times the commands of
the states alone, each one a control step here and two more hops (robot_io, the simulator).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np

from common import keys
from common import messages as msg
from common.cell import CellConfig
from common.config import ControlConfig, FreshnessConfig, StreamRates, check_range
from common.control.core import (
    Command,
    Controller,
    Decision,
    Goal,
    bands_from_wire,
    pairs_of,
    warm_up,
)
from common.control.inputs import (
    HandFilter,
    InputFault,
    StateCheck,
    conflict_fault,
    fresh_hands,
    mode_fault,
    state_fault,
    step_faults,
)
from common.control.shaper import REST
from common.modes import Mode, family
from common.presets import preset_task
from common.task import Task, TaskSequencer, load_task
from services.node import Node
from services.runtime.inbox import Inbox
from services.runtime.publish import Output
from services.runtime.session import ZenohConfig

ZERO6 = (0.0,) * 6


@dataclass(frozen=True)
class ControllerConfig:
    cell: CellConfig = field(default_factory=CellConfig)
    control: ControlConfig = field(default_factory=ControlConfig)
    task: str = "triangle"  # triangle | pickplace | idle | path to a task TOML
    rate_hz: float = 100.0  # least command rate per robot while no new input arrives: keeps
    # robot_io (watchdog 20 ms) fed with braking commands when the states stop
    freshness: FreshnessConfig = field(default_factory=FreshnessConfig)  # from [freshness]
    telemetry_hz: float = 50.0  # ControlTelemetry rate per robot
    goal_hz: float = 10.0  # Goal republish rate (also sent on every change)
    react_radius_m: float = 0.5  # a new sample of a hand this close to the arm (its dRO at the
    # robot's last step) is acted on at once; farther hands wait for the robot's next state
    step_on_hands: bool = True  # False: near hands' samples wait for the next state too (one
    # arm period at most), so the controller steps once per state (`cobotgear bench levers`)
    zenoh: ZenohConfig = field(default_factory=ZenohConfig)
    id: str = "0"  # instance id, in the liveliness key
    rates: StreamRates = field(default_factory=StreamRates)  # flood limits, from [rates]

    def __post_init__(self) -> None:
        keys.check_id("instance", self.id)
        check_range(self, "rate_hz", 1.0, 5000.0, "Hz")
        if not isinstance(self.freshness, FreshnessConfig):
            raise ValueError(
                f"ControllerConfig.freshness = {self.freshness!r}: must be a FreshnessConfig"
            )
        check_range(self, "telemetry_hz", 0.0, 1000.0, "Hz")
        check_range(self, "goal_hz", 0.0, 1000.0, "Hz", lo_open=True)
        check_range(self, "react_radius_m", 0.0, 10.0, "m")
        if type(self.step_on_hands) is not bool:
            raise ValueError(
                f"ControllerConfig.step_on_hands = {self.step_on_hands!r}: must be true or false"
            )
        if self.task not in ("triangle", "pickplace", "idle") and not Path(self.task).is_file():
            raise ValueError(
                f"ControllerConfig.task = {self.task!r}: must be triangle, pickplace, "
                f"idle or an existing task file"
            )


def task_for(cfg: ControllerConfig, name: str) -> Task | None:
    """The robot's task in the cell frame (None: idle, hold the first TCP position)."""
    if cfg.task == "idle":
        return None
    if cfg.task in ("triangle", "pickplace"):
        task = preset_task(cfg.task)
    else:
        task = load_task(cfg.task)
    spec = cfg.cell.robot(name)
    return task.placed(spec.p_cell_base_m, spec.yaw_rad)


class _RobotLoop:
    """One robot's controller state inside the service."""

    def __init__(self, cfg: ControllerConfig, name: str) -> None:
        spec = cfg.cell.robot(name)
        self.name = name
        self.model = spec.model()
        control = spec.control(cfg.control)
        self.controller = Controller(self.model, control)
        warm_up(self.model, control)  # before the node is alive: its first step builds nothing
        c = cfg.control
        self.state_check = StateCheck(
            c.plausibility.state_jump_tol_rad, max(c.joints.dq_limit_rad_s)
        )
        task = task_for(cfg, name)
        self.task_name = cfg.task if task is not None else "idle"
        self.sequencer = TaskSequencer(task) if task is not None else None
        self.events_told = 0  # the sequencer's events logged so far
        self.last_note = ""  # why the law last braked ("": it did not)
        self.hold: Goal | None = None
        self.state_seq = -1  # of the state last computed on
        self.hand_t_ns: dict[str, int] = {}  # hand -> stamp of its sample last computed on
        self.d_ro_m: dict[str, float] = {}  # hand -> its dRO at the last step (the method's)
        self.last_cmd_ns = 0
        self.last_step_ns: int | None = None  # when the shaper last stepped
        self.last_telemetry_ns = 0
        self.last_goal_ns = 0
        self.last_goal: tuple | None = None
        self.last_mode: str | None = None


@dataclass
class _Inputs:
    """What the loop reads, filled by the subscribers: the latest samples, the hand filter
    every hand sample goes through, and each hand's least dRO over the robots (replaced whole by
    the loop), which decides whether its next sample wakes the loop."""

    hands: Inbox[msg.HandPose]
    states: Inbox[msg.RobotState]
    modes: Inbox[msg.RobotMode]
    plausible: HandFilter
    nearest: list[dict[str, float]]


@dataclass
class _Outputs:
    """What the loop puts, per robot: commands, control telemetry, goals."""

    commands: dict[str, Output[msg.JointVelocityCommand]]
    telemetry: dict[str, Output[msg.ControlTelemetry]]
    goals: dict[str, Output[msg.RobotGoal]]


class Step(NamedTuple):
    """What one control step gives: the command's fields, the goal, the core's command."""

    dq: msg.Vec6
    mode: str
    hand_t_ns: int  # the newest stamp of a hand near the robot (0: none), for latency figures
    goal: Goal | None
    command: Command | None


def step_robot(
    r: _RobotLoop,
    cfg: ControllerConfig,
    state: msg.Stamped | None,
    mode: msg.Stamped | None,
    hands: dict[str, msg.Stamped],
    now_ns: int,
    plausible: HandFilter | None = None,
    dependencies: Sequence[InputFault | None] = (),
) -> Step:
    """One control step for one robot from the latest samples.

    The command is shaped by the time since the previous step; without fresh, trusted inputs it
    brakes to zero at the stop limit. `dependencies`: a stream this robot depends on with two
    publishers (a fault, see `step_faults`). Each fresh hand's dRO is kept in `r.d_ro_m`.
    """
    dt_s = cfg.control.dt_s if r.last_step_ns is None else (now_ns - r.last_step_ns) / 1e9
    r.last_step_ns = now_ns
    fresh_limits = cfg.freshness
    fresh = fresh_hands(hands, now_ns, int(fresh_limits.hand_stale_s * 1e9), plausible)
    inconsistent = (
        None
        if state is None
        else r.state_check.update(r.name, state.msg.q, state.msg.dq, state.arrival_ns)
    )
    fault = step_faults(
        state_fault(
            r.name,
            None if state is None else state.arrival_ns,
            now_ns,
            int(fresh_limits.controller_state_stale_s * 1e9),
        ),
        dependencies,
        inconsistent,
        (fresh.fault,),
        mode_fault(
            None if mode is None else mode.arrival_ns, now_ns, int(fresh_limits.mode_stale_s * 1e9)
        ),
    ).first
    if fault is not None or state is None or mode is None:
        dq = tuple(r.controller.stop(dt_s).tolist())
        return Step(dq, Mode.PROTECTIVE_STOP.value, _near_t_ns(r, hands, cfg), None, None)
    obstacles = fresh.obstacles
    kin = r.model.kinematics(np.asarray(state.msg.q), np.asarray(state.msg.dq))
    if r.sequencer is not None:
        goal = r.sequencer.update(kin.p_cell_tcp, now_ns / 1e9)
    else:
        r.hold = r.hold or Goal(tuple(kin.p_cell_tcp.tolist()))
        goal = r.hold
    m = mode.msg
    wire_mode = Mode(m.mode)
    decision = Decision(
        wire_mode,
        math.inf if m.d_ro is None else m.d_ro,
        m.hand,
        m.reason,
        bands_from_wire(wire_mode, m.hand),
    )
    pairs = pairs_of(r.model, kin, obstacles, cfg.control)
    r.d_ro_m = {ob.id: prs[0].d_m for ob, prs in zip(obstacles, pairs)}
    cmd = r.controller.command(kin, decision, goal, obstacles, pairs, dt_s=dt_s)
    return Step(tuple(cmd.dq_rad_s.tolist()), cmd.mode.value, _near_t_ns(r, hands, cfg), goal, cmd)


def _near_t_ns(r: _RobotLoop, hands: dict[str, msg.Stamped], cfg: ControllerConfig) -> int:
    """The newest stamp of a hand within `react_radius_m` of the robot at its last step (0:
    none): what a command carries for the latency figures."""
    return max(
        (hands[h].msg.t_ns for h, d in r.d_ro_m.items() if d < cfg.react_radius_m and h in hands),
        default=0,
    )


def main(cfg: ControllerConfig, stop: threading.Event | None = None) -> None:
    cell, rates, fresh = cfg.cell.cell, cfg.rates, cfg.freshness
    robots = {r.name: _RobotLoop(cfg, r.name) for r in cfg.cell.robots}
    names = tuple(robots)
    plausible = HandFilter.of(cfg.control.plausibility)
    nearest: list[dict[str, float]] = [{}]  # hand -> its least dRO over the robots' last steps
    with Node("controller", cfg.id, cell, cfg.zenoh, rates.heartbeat_hz, stop) as node:

        def on_hand(stamped: msg.Stamped) -> None:  # subscriber thread: never blocks
            plausible.feed(stamped)  # every sample through the filter (see HandFilter)
            if cfg.step_on_hands and nearest[0].get(stamped.msg.hand, 0.0) < cfg.react_radius_m:
                node.wake.set()  # a hand near some robot (or not seen yet) is acted on at once

        inputs = _Inputs(
            node.input(
                "controller.hands",
                keys.all_hand_poses(cell),
                msg.HandPose,
                ids=cfg.cell.hands,
                max_rate_hz=rates.limit("hand"),
                stale_s=fresh.hand_stale_s,
                on_sample=on_hand,
            ),
            node.input(
                "controller.states",
                tuple(keys.robot_state(cell, n) for n in names),
                msg.RobotState,
                ids=names,
                max_rate_hz=rates.limit("state"),
                stale_s=fresh.controller_state_stale_s,
                wake=True,
            ),
            node.input(
                "controller.modes",
                tuple(keys.robot_mode(cell, n) for n in names),
                msg.RobotMode,
                ids=names,
                max_rate_hz=rates.limit("mode"),
                stale_s=fresh.mode_stale_s,
            ),
            plausible,
            nearest,
        )
        out = _outputs(node, cell, names)
        node.alive()
        node.at_exit(lambda: _command_zero(robots, out))  # every exit leaves every robot at zero
        node.log.info("controlling %s, task %s", ", ".join(names), cfg.task)
        _loop(cfg, node, robots, inputs, out)
    node.log.info("stopped")


def _outputs(node: Node, cell: str, names: tuple[str, ...]) -> _Outputs:
    return _Outputs(
        {
            n: node.output(
                keys.joint_velocity_cmd(cell, n),
                msg.JointVelocityCommand,
                express=True,
                label=f"{n} command",
            )
            for n in names
        },
        {
            n: node.output(
                keys.control_telemetry(cell, n), msg.ControlTelemetry, label=f"{n} telemetry"
            )
            for n in names
        },
        {n: node.output(keys.robot_goal(cell, n), msg.RobotGoal, label=f"{n} goal") for n in names},
    )


def _brake(r: _RobotLoop) -> msg.Vec6:
    """The robot's command braked toward zero at the stop limit; zero, with the shaper reset to
    rest, if its own state is not a number."""
    dq = r.controller.stop()
    if not np.all(np.isfinite(dq)):
        r.controller.state = REST
        return ZERO6
    return tuple(dq.tolist())


def _put_command(r: _RobotLoop, out: Output[msg.JointVelocityCommand], step: Step) -> None:
    """The command of `step`. One the wire contract refuses (a value the law computed out of
    range) is the controller's own fault, reported by the output: the robot is commanded to
    zero instead, and the shaper's state, which was refused, reset to rest."""
    if out.put(r.name, step.dq, step.mode, step.hand_t_ns) is None:
        r.controller.state = REST
        out.put(r.name, ZERO6, Mode.PROTECTIVE_STOP.value, step.hand_t_ns)


def _command_zero(robots: dict[str, _RobotLoop], out: _Outputs) -> None:
    """Every robot commanded to zero, in protective stop: the controller's final word, put so
    that no congestion drops it (`Publisher.put(last=True)`)."""
    for name in robots:
        out.commands[name].put(name, ZERO6, Mode.PROTECTIVE_STOP.value, last=True)


def input_status(cfg: ControllerConfig, robots, states: Inbox, modes: Inbox, now_ns: int) -> str:
    """The Heartbeat's status: `running`, or the first robot's missing or stale input (a
    cause of common.control.inputs: no_state, stale_state, stale_mode); common/health.py."""
    for name in robots:
        state, mode = states.get(name), modes.get(name)
        fault = step_faults(
            state_fault(
                name,
                None if state is None else state.arrival_ns,
                now_ns,
                int(cfg.freshness.controller_state_stale_s * 1e9),
            ),
            mode=mode_fault(
                None if mode is None else mode.arrival_ns,
                now_ns,
                int(cfg.freshness.mode_stale_s * 1e9),
            ),
        ).first
        if fault is not None:
            return fault.cause
    return "running"


def _loop(
    cfg: ControllerConfig,
    node: Node,
    robots: dict[str, _RobotLoop],
    inputs: _Inputs,
    out: _Outputs,
) -> None:
    idle_ns = int(1e9 / cfg.rate_hz)
    beat_ns = int(1e9 / cfg.rates.heartbeat_hz)
    while node.running:
        # Woken by a state, a near hand's sample (see main) or when a robot's least rate is due.
        due = min(r.last_cmd_ns + idle_ns for r in robots.values())
        now = node.wait(min(max(due - time.monotonic_ns(), 0), beat_ns) / 1e9)
        node.beat(now, input_status(cfg, robots, inputs.states, inputs.modes, now))
        hands = inputs.hands.all()
        hand_conflict = conflict_fault("hand", inputs.hands.conflicts(now))
        for name, r in robots.items():
            state = inputs.states.get(name)
            if not _due(cfg, r, state, hands, now, idle_ns):
                continue
            r.state_seq = state.msg.seq if state is not None else -1
            r.last_cmd_ns = now
            r.hand_t_ns = {h: s.msg.t_ns for h, s in hands.items()}
            step = _step(cfg, node, r, inputs, state, hands, hand_conflict, now)
            _put(cfg, node, r, out, step, now)
        near: dict[str, float] = {}
        for r in robots.values():
            for h, d in r.d_ro_m.items():
                near[h] = min(d, near.get(h, d))
        inputs.nearest[0] = near  # whether each hand's next sample wakes this loop


def _due(
    cfg: ControllerConfig,
    r: _RobotLoop,
    state: msg.Stamped | None,
    hands: dict[str, msg.Stamped],
    now: int,
    idle_ns: int,
) -> bool:
    """A step is due on a new state, a new sample of a hand near the robot (unless it waits
    for the next state: `step_on_hands`), or its least rate."""
    return (
        (state.msg.seq if state is not None else -1) != r.state_seq
        or now - r.last_cmd_ns >= idle_ns
        or (
            cfg.step_on_hands
            and any(
                s.msg.t_ns != r.hand_t_ns.get(h) and r.d_ro_m.get(h, 0.0) < cfg.react_radius_m
                for h, s in hands.items()
            )
        )
    )


def _step(
    cfg: ControllerConfig,
    node: Node,
    r: _RobotLoop,
    inputs: _Inputs,
    state: msg.Stamped | None,
    hands: dict[str, msg.Stamped],
    hand_conflict: InputFault | None,
    now: int,
) -> Step:
    """`step_robot` on the latest samples; a refused input or its own error brakes the robot."""
    dependencies = (
        conflict_fault("robot state", [r.name] if inputs.states.conflict(r.name, now) else []),
        conflict_fault("robot mode", [r.name] if inputs.modes.conflict(r.name, now) else []),
        hand_conflict,
    )
    try:
        mode = inputs.modes.get(r.name)
        return step_robot(r, cfg, state, mode, hands, now, inputs.plausible, dependencies)
    except ValueError as exc:  # refused input: brake to zero, say why, keep running
        node.log.warning("%s: refused input (%s), braking to zero", r.name, exc)
    except Exception as exc:  # noqa: BLE001 - its own error brakes the robot, not the cell
        node.own.report(f"{r.name} step", exc)
    return Step(_brake(r), Mode.PROTECTIVE_STOP.value, 0, None, None)


def _tell(node: Node, r: _RobotLoop, step: Step) -> None:
    """Log the task's events (a waypoint blocked, skipped, ...) and why the law braked."""
    seq = r.sequencer
    if seq is not None and len(seq.events) > r.events_told:
        for t_s, what in seq.events[r.events_told :]:
            node.log.warning("%s: waypoint %d %s (t %.1f s)", r.name, seq.index, what, t_s)
        r.events_told = len(seq.events)
    note = step.command.note if step.command is not None else ""
    if note and note != r.last_note:
        node.log.warning("%s: braking: %s", r.name, note)
    r.last_note = note


def _put(
    cfg: ControllerConfig, node: Node, r: _RobotLoop, out: _Outputs, step: Step, now: int
) -> None:
    """Put the step's command, and its goal and control telemetry when they are due."""
    name = r.name
    _put_command(r, out.commands[name], step)
    if r.last_mode is None or family(step.mode) != family(r.last_mode):
        node.log.info("%s: commanding in %s", name, step.mode)
    r.last_mode = step.mode
    goal, core = step.goal, step.command
    if goal is not None and (
        (goal.p_cell_m, goal.v_cell_m_s) != r.last_goal or now - r.last_goal_ns >= 1e9 / cfg.goal_hz
    ):
        r.last_goal, r.last_goal_ns = (goal.p_cell_m, goal.v_cell_m_s), now
        seq = r.sequencer
        index, blocked = (0, False) if seq is None else (seq.index, seq.blocked)
        out.goals[name].put(
            name, goal.p_cell_m, goal.v_cell_m_s, r.task_name, index, blocked=blocked
        )
    _tell(node, r, step)
    if (
        core is not None
        and cfg.telemetry_hz > 0
        and now - r.last_telemetry_ns >= 1e9 / cfg.telemetry_hz
    ):
        r.last_telemetry_ns = now
        cond = min(core.cond, 1e12)
        out.telemetry[name].put(
            name, core.mode.value, core.v_cell_tcp_cmd, core.f_rep, core.weight, cond
        )
