"""Typed, validated configuration.

Every config is a frozen dataclass whose `__post_init__` checks each field; a bad value fails at
construction with a message naming the field, the value and the allowed range, e.g.
``ControlConfig.d_at_m = -1.0: must be in (0, 2] m``. Defaults are the paper's values where the
paper gives them (§III–IV); the rest are ours and say so in their comments.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

from common.arm_dynamics import ArmDynamics

T = TypeVar("T")


def _fmt(x: float) -> str:
    return "inf" if x == math.inf else f"{x:g}"


def check_range(
    obj: object,
    name: str,
    lo: float,
    hi: float,
    unit: str = "",
    *,
    lo_open: bool = False,
    hi_open: bool = False,
) -> None:
    """Raise ValueError unless `obj.name` is a finite number in the interval [lo, hi] (or open)."""
    value = getattr(obj, name)
    where = f"{type(obj).__name__}.{name} = {value!r}"
    interval = f"{'(' if lo_open else '['}{_fmt(lo)}, {_fmt(hi)}{')' if hi_open else ']'}"
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{where}: must be a number in {interval} {unit}".rstrip())
    ok = (
        math.isfinite(value)
        and (value > lo if lo_open else value >= lo)
        and (value < hi if hi_open else value <= hi)
    )
    if not ok:
        raise ValueError(f"{where}: must be in {interval} {unit}".rstrip())


def check_vector(
    obj: object, name: str, n: int, lo: float, hi: float, unit: str = "", *, lo_open: bool = False
) -> None:
    """Raise ValueError unless `obj.name` is a length-n sequence of numbers in [lo, hi] (or (lo, hi])."""
    value = getattr(obj, name)
    where = f"{type(obj).__name__}.{name} = {value!r}"
    interval = f"{'(' if lo_open else '['}{_fmt(lo)}, {_fmt(hi)}]"
    if not isinstance(value, tuple) or len(value) != n:
        raise ValueError(f"{where}: must be a tuple of {n} numbers in {interval} {unit}".rstrip())
    for x in value:
        if (
            isinstance(x, bool)
            or not isinstance(x, (int, float))
            or not math.isfinite(x)
            or not ((x > lo if lo_open else x >= lo) and x <= hi)
        ):
            raise ValueError(f"{where}: every element must be in {interval} {unit}".rstrip())


# The UR10 URDF's joint velocity limits (rad/s), joint order shoulder_pan … wrist_3.
UR10_DQ_LIMIT_RAD_S = (2.16, 2.16, 3.15, 3.2, 3.2, 3.2)
# Every control law (common/control/laws.py has one of each, in this order).
METHODS = (
    "whole_arm",
    "paper",
    "apf_radial",
    "stop_at_dat",
    "ssm",
    "whole_arm_v",
    "whole_arm_v_ssm",
)


@dataclass(frozen=True)
class MovingHandsConfig:
    """How the laws that see hand velocity use it (common/control/moving.py)."""

    # Hand sample → arm acting: every hand is predicted forward by this before it is measured
    # against the arm. 45 ms is common/latency_budget.py's CB3 figure (39 ms on an e-Series).
    latency_s: float = 0.045
    # The approach bound takes a hand this many σ of its predicted position nearer; the SSM
    # layer (`measured`) takes its closing speed this many σ above its estimate.
    sigma_factor: float = 1.0
    retreat_m_s: float = 0.05  # a point may be asked to back away from a closing hand this fast

    def __post_init__(self) -> None:
        check_range(self, "latency_s", 0.0, 1.0, "s")
        check_range(self, "sigma_factor", 0.0, 10.0)
        check_range(self, "retreat_m_s", 0.0, 1.0, "m/s")


@dataclass(frozen=True)
class SSMConfig:
    """ISO/TS 15066 speed and separation monitoring (common/control/ssm.py): the figures of
    S_p = S_h + S_r + S_s + C + Z_d + Z_r. Not a certified safety function."""

    # v_h: the person's speed toward the arm. ISO 13855 takes 1.6 m/s for a person walking up to
    # a machine (2.0 m/s for a hand or arm reaching in); `measured` uses each hand's own closing
    # speed (+ sigma_factor · σ) instead, never less than `human_speed_floor_m_s`.
    human_speed_m_s: float = 1.6
    measured: bool = False
    human_speed_floor_m_s: float = 0.0
    reaction_s: float = 0.045  # T_r: hand sample → the arm braking (common/latency_budget.py)
    # S_s = v·T_lag + v²/(2a): the simulated UR arm's stops, braked by the controller's shaper
    # at the arm's stop limits, fitted on the safe side at every speed measured (`cobotgear bench
    # stopping`, results/bench-stopping.json: a ≥ 1.74 m/s², T_lag ≤ 28 ms, CB3 and e-Series)
    stop_decel_m_s2: float = 1.7  # a guarded point's deceleration in a stop
    stop_lag_s: float = 0.03  # the delay before that deceleration takes hold
    intrusion_m: float = 0.0  # C: how far a hand reaches past its tracked sphere (its radius
    # is already in the distance)
    human_uncertainty_m: float = 0.02  # Z_d: the tracker's and the calibration's error
    robot_uncertainty_m: float = 0.001  # Z_r: the arm's position error

    def __post_init__(self) -> None:
        check_range(self, "human_speed_m_s", 0.0, 5.0, "m/s")
        check_range(self, "human_speed_floor_m_s", 0.0, 5.0, "m/s")
        check_range(self, "reaction_s", 0.0, 1.0, "s")
        check_range(self, "stop_decel_m_s2", 0.0, 100.0, "m/s^2", lo_open=True)
        check_range(self, "stop_lag_s", 0.0, 1.0, "s")
        for name in ("intrusion_m", "human_uncertainty_m", "robot_uncertainty_m"):
            check_range(self, name, 0.0, 1.0, "m")


@dataclass(frozen=True)
class TreeConfig:
    """The behaviour tree's thresholds (Fig. 2, paper §III–IV) and their hysteresis (ours: the
    paper's thresholds chatter, see common/control/bands.py). Distances are dRO, see
    `ControlConfig`."""

    d_at_m: float = 0.2  # avoidance threshold dAT
    theta_obs_deg: float = 45.0  # obstacle threshold angle θOBS (type 1 below, type 2 above)
    d_act_m: float = 0.10  # free-drive activation dACT (0.05 in calibration §III, 0.10 in §IV–V)
    d_dct_m: float = 0.2  # free-drive deactivation dDCT; must exceed dACT (hysteresis)
    d_at_band_m: float = 0.02  # avoidance is entered below dAT and left at dAT + this
    theta_band_deg: float = 5.0  # type 1 is entered below θOBS and left at θOBS + this
    freedrive_release_s: float = 0.2  # free-drive ends after dRO > dDCT on fresh data this long
    freedrive_silence_report_s: float = 1.0  # a latched free-drive holds through a hand's
    # silence (a gripping hand is often hidden from the tracker); past this long it is reported

    def __post_init__(self) -> None:
        check_range(self, "d_at_m", 0.0, 2.0, "m", lo_open=True)
        check_range(self, "theta_obs_deg", 0.0, 90.0, "deg", lo_open=True, hi_open=True)
        check_range(self, "d_act_m", 0.0, 1.0, "m", lo_open=True)
        check_range(self, "d_dct_m", 0.0, 2.0, "m", lo_open=True)
        if not self.d_dct_m > self.d_act_m:
            raise ValueError(
                f"TreeConfig.d_dct_m = {self.d_dct_m!r}: must be greater than d_act_m = "
                f"{self.d_act_m!r} m (free-drive hysteresis, dDCT > dACT)"
            )
        check_range(self, "d_at_band_m", 0.0, 0.5, "m")
        check_range(self, "theta_band_deg", 0.0, 45.0, "deg")
        if self.theta_obs_deg + self.theta_band_deg >= 90.0:
            raise ValueError(
                f"TreeConfig.theta_band_deg = {self.theta_band_deg!r}: theta_obs_deg + "
                f"theta_band_deg must be below 90 deg (got {self.theta_obs_deg!r} + "
                f"{self.theta_band_deg!r})"
            )
        check_range(self, "freedrive_release_s", 0.0, 10.0, "s")
        check_range(self, "freedrive_silence_report_s", 0.0, 3600.0, "s")

    @property
    def theta_obs_rad(self) -> float:
        return math.radians(self.theta_obs_deg)


@dataclass(frozen=True)
class TaskConfig:
    """The position controller of eqs. (1)–(3) (its gains are ours: the paper gives none) and
    the held tool orientation (the paper controls the TCP's position only)."""

    v_tcp_max_m_s: float = 0.2  # TCP speed limit, paper §III: 20 cm/s
    k_pc1_m_s: float = 0.2  # kPC1: saturation speed of the tanh law per axis
    k_pc2_per_m: float = 10.0  # kPC2: slope; 1/kPC2 = 10 cm is where the law starts to saturate
    k_ori_per_s: float = 2.0  # the tool orientation's gain
    w_tcp_max_rad_s: float = 1.0  # ... and its angular speed limit
    resume_ramp_s: float = 1.0  # after free-drive the task's speed limits ramp up over this

    def __post_init__(self) -> None:
        check_range(self, "v_tcp_max_m_s", 0.0, 2.0, "m/s", lo_open=True)
        check_range(self, "k_pc1_m_s", 0.0, 2.0, "m/s", lo_open=True)
        check_range(self, "k_pc2_per_m", 0.0, 1000.0, "1/m", lo_open=True)
        check_range(self, "k_ori_per_s", 0.0, 100.0, "1/s")
        check_range(self, "w_tcp_max_rad_s", 0.0, 10.0, "rad/s", lo_open=True)
        check_range(self, "resume_ramp_s", 0.0, 10.0, "s")


@dataclass(frozen=True)
class AvoidanceConfig:
    """The APF's repulsion, eqs. (4)–(16); kCAi include krep (the note under eq. 12), m³/s."""

    k_ca1_m3_s: float = 0.03  # radial repulsion F_rep1, eq. (4)
    k_ca2_m3_s: float = 0.06  # rotational, around the TCP velocity, eq. (7)
    k_ca3_m3_s: float = 0.06  # rotational, around the goal direction, eq. (10)
    k_rep: float = 1.0  # krep = T/m of eq. (12), dimensionless here since kCAi carry the units
    tau_per_m: float = 20.0  # null-space attenuation τ of eqs. (13)/(16), see apf.blend_weight
    v_still_m_s: float = 0.01  # below this TCP speed the type test uses the commanded direction
    straight_at_deg: float = 20.0  # a heading this close to the hand direction blends the
    # rotational terms' direction into the base-side one (apf.around_direction)

    def __post_init__(self) -> None:
        for name in ("k_ca1_m3_s", "k_ca2_m3_s", "k_ca3_m3_s"):
            check_range(self, name, 0.0, 10.0, "m^3/s")
        check_range(self, "k_rep", 0.0, 100.0)
        check_range(self, "tau_per_m", 0.0, 1000.0, "1/m", lo_open=True)
        check_range(self, "v_still_m_s", 0.0, 1.0, "m/s")
        check_range(self, "straight_at_deg", 0.0, 90.0, "deg", hi_open=True)


@dataclass(frozen=True)
class InversionConfig:
    """Damped least squares and the slow-down near singularities (ours)."""

    dls_sigma_min: float = 0.05  # below this smallest singular value the damping ramps in
    dls_lambda_max: float = 0.05  # damping at a singular value of zero
    cond_slow: float = 60.0  # condition number where the command starts to slow down
    cond_stop: float = 200.0  # condition number where the command reaches zero

    def __post_init__(self) -> None:
        check_range(self, "dls_sigma_min", 0.0, 10.0, lo_open=True)
        check_range(self, "dls_lambda_max", 0.0, 10.0)
        check_range(self, "cond_slow", 1.0, 1e9)
        check_range(self, "cond_stop", 1.0, 1e9)
        if not self.cond_stop > self.cond_slow:
            raise ValueError(
                f"InversionConfig.cond_stop = {self.cond_stop!r}: must be greater than "
                f"cond_slow = {self.cond_slow!r}"
            )


@dataclass(frozen=True)
class JointLimitsConfig:
    """The joint limits every command is held to (the arm's own motion: `ControlConfig.arm`)."""

    dq_limit_rad_s: tuple[float, ...] = UR10_DQ_LIMIT_RAD_S
    q_margin_rad: float = 0.05  # stay this far inside the URDF position limits
    command_hold_s: float = 0.020  # a command may be held this long (robot_io's watchdog): no
    # joint may pass its position limit within it

    def __post_init__(self) -> None:
        check_vector(
            self, "dq_limit_rad_s", 6, 0.0, max(UR10_DQ_LIMIT_RAD_S), "rad/s", lo_open=True
        )
        for i, (x, hw) in enumerate(zip(self.dq_limit_rad_s, UR10_DQ_LIMIT_RAD_S)):
            if x > hw:
                raise ValueError(
                    f"JointLimitsConfig.dq_limit_rad_s[{i}] = {x!r}: must be in (0, {hw}] "
                    f"rad/s (the UR10's own limit)"
                )
        check_range(self, "q_margin_rad", 0.0, 0.5, "rad")
        check_range(self, "command_hold_s", 0.0, 1.0, "s", lo_open=True)


@dataclass(frozen=True)
class WholeArmConfig:
    """The whole-arm method (ours, see common/control/whole_arm.py)."""

    hand_radius_m: float = 0.04  # a hand is a sphere of this radius (the simulator's too)
    approach_speed_m_s: float = 0.05  # inside dAT no guarded point approaches a hand faster;
    # the bound falls linearly to zero at dACT + d_at_band_m
    approach_decel_m_s2: float = 0.5  # outside dAT the approach speed follows a braking curve
    # at this deceleration down to `approach_speed_m_s` at dAT
    approach_range_m: float = 0.10  # the braking curve holds for distances below dAT + this
    # (0.37 m/s there with the defaults: faster than any point of the arm moves at 0.2 m/s TCP)
    w_ori: float = 0.1  # weight of the tool-orientation rows against the TCP position rows
    w_damping: float = 1e-4  # joint-velocity regularisation of the whole-arm QP, (m/s)²/(rad/s)²

    def __post_init__(self) -> None:
        check_range(self, "hand_radius_m", 0.0, 0.5, "m")
        check_range(self, "approach_speed_m_s", 0.0, 1.0, "m/s")
        check_range(self, "approach_decel_m_s2", 0.0, 100.0, "m/s^2", lo_open=True)
        check_range(self, "approach_range_m", 0.0, 2.0, "m")
        check_range(self, "w_ori", 0.0, 100.0)
        check_range(self, "w_damping", 0.0, 1.0, lo_open=True)


@dataclass(frozen=True)
class TableConfig:
    """The surface the arm stands over (common/control/planes.py)."""

    margin_m: float = 0.02  # no link comes nearer the table than this
    reach_m: float = 0.30  # links higher than this over the table are not limited

    def __post_init__(self) -> None:
        check_range(self, "margin_m", 0.0, 0.5, "m")
        check_range(self, "reach_m", self.margin_m, 2.0, "m")


@dataclass(frozen=True)
class PlausibilityConfig:
    """What a person and an arm can do (common/control/inputs.py); ours."""

    hand_speed_max_m_s: float = 2.0  # ISO 13855's hand/arm approach speed: faster is a glitch
    hand_jump_tol_m: float = 0.05  # tracker noise and samples bunched by scheduling
    state_jump_tol_rad: float = 0.05  # a robot state this far from its predecessor is not its own

    def __post_init__(self) -> None:
        check_range(self, "hand_speed_max_m_s", 0.0, 10.0, "m/s", lo_open=True)
        check_range(self, "hand_jump_tol_m", 0.0, 1.0, "m")
        check_range(self, "state_jump_tol_rad", 0.0, 1.0, "rad", lo_open=True)


@dataclass(frozen=True)
class ControlConfig:
    """The control method and its parameters, grouped by concern (the cell file's `[control]`
    and its sub-tables `[control.tree]`, `[control.task]`, ...).

    Distances (m) are hand–robot distances dRO: with `method = "paper"` from the hand's centre to
    the guarded polyline TCP → wrist → elbow (the paper's TCP distance where the TCP is nearest);
    with the whole-arm methods from the hand's centre to the nearest moving link's collision hull.
    """

    method: str = "whole_arm_v"  # one of METHODS (common/control/laws.py)
    dt_s: float = 0.002  # control period of the lock-step runner (and the default step)
    tree: TreeConfig = field(default_factory=TreeConfig)
    task: TaskConfig = field(default_factory=TaskConfig)
    avoidance: AvoidanceConfig = field(default_factory=AvoidanceConfig)
    inversion: InversionConfig = field(default_factory=InversionConfig)
    joints: JointLimitsConfig = field(default_factory=JointLimitsConfig)
    arm: ArmDynamics = field(default_factory=ArmDynamics.ur10e)  # the robot's own (per robot)
    whole_arm: WholeArmConfig = field(default_factory=WholeArmConfig)
    table: TableConfig = field(default_factory=TableConfig)
    plausibility: PlausibilityConfig = field(default_factory=PlausibilityConfig)
    hands: MovingHandsConfig = field(default_factory=MovingHandsConfig)
    ssm: SSMConfig = field(default_factory=SSMConfig)

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(
                f"ControlConfig.method = {self.method!r}: must be one of {', '.join(METHODS)}"
            )
        check_range(self, "dt_s", 0.0, 0.2, "s", lo_open=True)
        for name, cls in _GROUPS.items():
            if not isinstance(getattr(self, name), cls):
                raise ValueError(
                    f"ControlConfig.{name} = {getattr(self, name)!r}: must be a {cls.__name__}"
                )

    @classmethod
    def of(cls, **values: Any) -> ControlConfig:
        """A config from field names, each a top-level field, a group's field by its own name
        (`d_at_m=0.3`: every name is in one group only) or `group.field`."""
        return cls().with_values(**values)

    def with_values(self, **values: Any) -> ControlConfig:
        """This config with the fields named as `of` names them replaced."""
        top: dict[str, Any] = {}
        groups: dict[str, dict[str, Any]] = {}
        for key, value in values.items():
            group, _, name = key.rpartition(".")
            if not group:
                if key in _TOP or key in _GROUPS:  # a top-level field, or a whole group
                    top[key] = value
                    continue
                group = _GROUP_OF.get(key, "")
                if not group:
                    raise ValueError(
                        f"ControlConfig: unknown field {key!r} (known: "
                        f"{', '.join(sorted(_TOP | set(_GROUPS) | set(_GROUP_OF)))})"
                    )
            elif group not in _GROUPS:
                raise ValueError(f"ControlConfig: unknown group {group!r} in {key!r}")
            groups.setdefault(group, {})[name] = value
        for group, changes in groups.items():
            top[group] = dataclasses.replace(getattr(self, group), **changes)
        return dataclasses.replace(self, **top)

    @classmethod
    def from_table(cls, values: Mapping[str, Any]) -> ControlConfig:
        """The `[control]` table: top-level fields, a group's fields by their own names, and
        sub-tables (`[control.tree]`) of a group's fields; lists become tuples."""
        flat: dict[str, Any] = {}
        for key, value in values.items():
            if key in _GROUPS and isinstance(value, Mapping):
                for name in value:
                    if name not in {f.name for f in dataclasses.fields(_GROUPS[key])}:
                        fields_ = ", ".join(f.name for f in dataclasses.fields(_GROUPS[key]))
                        raise ValueError(
                            f"{_GROUPS[key].__name__}: unknown field {name!r} (known: {fields_})"
                        )
                    v = value[name]
                    flat[f"{key}.{name}"] = tuple(v) if isinstance(v, list) else v
            else:
                flat[key] = tuple(value) if isinstance(value, list) else value
        return cls.of(**flat)

    @classmethod
    def calibration(cls, **overrides: Any) -> ControlConfig:
        """The paper's calibration experiments (§III): dACT 5 cm."""
        return cls.of(**{"d_act_m": 0.05, **overrides})

    @classmethod
    def evaluation(cls, **overrides: Any) -> ControlConfig:
        """The paper's evaluation and collaborative task (§IV–V): dACT 10 cm."""
        return cls.of(**{"d_act_m": 0.10, **overrides})


_GROUPS: dict[str, type] = {
    "tree": TreeConfig,
    "task": TaskConfig,
    "avoidance": AvoidanceConfig,
    "inversion": InversionConfig,
    "joints": JointLimitsConfig,
    "arm": ArmDynamics,
    "whole_arm": WholeArmConfig,
    "table": TableConfig,
    "plausibility": PlausibilityConfig,
    "hands": MovingHandsConfig,
    "ssm": SSMConfig,
}
_TOP = {"method", "dt_s"}
_GROUP_OF: dict[str, str] = {}  # a field's name -> its group, for the names in one group only
for _g, _cls in _GROUPS.items():
    for _f in dataclasses.fields(_cls):
        _GROUP_OF[_f.name] = "" if _f.name in _GROUP_OF else _g
_GROUP_OF = {k: v for k, v in _GROUP_OF.items() if v}
del _g, _cls, _f


@dataclass(frozen=True)
class StreamRates:
    """The rate each stream of a cell is expected at, and the flood limit derived from it.

    A receiver drops, counts and logs samples of one key beyond `flood_factor` times its
    expected rate, before decoding them, so a flood cannot starve the loop it feeds.
    """

    hand_hz: float = 250.0  # a tracker's HandPose rate per hand
    state_hz: float = 500.0  # robot_io's RobotState rate per robot (the UR e-Series' RTDE rate)
    command_hz: float = 1000.0  # the controller's commands per robot: per state and per hand sample
    mode_hz: float = 500.0  # the supervisor's RobotMode per robot: at most one per state
    heartbeat_hz: float = 50.0  # every service's Heartbeat, from its loop
    flood_factor: float = 4.0

    def __post_init__(self) -> None:
        for name in ("hand_hz", "state_hz", "command_hz", "mode_hz", "heartbeat_hz"):
            check_range(self, name, 0.0, 100_000.0, "Hz", lo_open=True)
        check_range(self, "flood_factor", 1.0, 100.0)

    def limit(self, name: str) -> float:
        """The flood limit of a stream, Hz (`name`: hand, state, command or mode)."""
        return float(getattr(self, f"{name}_hz")) * self.flood_factor


@dataclass(frozen=True)
class FreshnessConfig:
    """Every staleness limit of the cell, each declared once: the cell file's `[freshness]`.

    Every service that judges an input reads its limit here, so no two can disagree about when
    it is stale. An age is the time since the sample's local arrival on the reader's monotonic
    clock, never the sender's stamp (common/control/inputs.py, common/control/gate.py).
    """

    hand_stale_s: float = 0.050  # a seen hand silent this long: the supervisor and the
    # controller stop the robots (a hand never seen is not a fault)
    state_stale_s: float = 0.050  # a robot state this old: the supervisor stops the robot
    controller_state_stale_s: float = 0.020  # a robot state this old: the controller brakes.
    # At most state_stale_s: the controller's command is computed from the state itself
    mode_stale_s: float = 0.050  # a supervisor mode this old: the controller and robot_io stop
    watchdog_s: float = 0.020  # robot_io: no fresh command this long, zero velocity
    observation_stale_s: float = 0.050  # robot_io: no joint sample this long, zero velocity
    # and no RobotState
    hung_after_s: float = 0.250  # a control-path service once heard, without a heartbeat this
    # long: the supervisor stops the robots it serves
    launcher_hung_after_s: float = 0.080  # ... this long: `cobotgear up` reports it hung (it
    # looks every 20 ms, so within 100 ms; a report, not a stop)
    missed_after_s: float = 10.0  # a control-path service never heard this long after the
    # supervisor's start (its heartbeats do not reach it): it stops the robots the service serves

    def __post_init__(self) -> None:
        for name in ("hand_stale_s", "state_stale_s", "controller_state_stale_s", "hung_after_s"):
            check_range(self, name, 0.0, 10.0, "s", lo_open=True)
        for name in ("mode_stale_s", "watchdog_s", "observation_stale_s"):
            check_range(self, name, 0.0, 1.0, "s", lo_open=True)
        check_range(self, "launcher_hung_after_s", 0.0, 60.0, "s", lo_open=True)
        check_range(self, "missed_after_s", 0.0, 600.0, "s", lo_open=True)
        if self.controller_state_stale_s > self.state_stale_s:
            raise ValueError(
                f"FreshnessConfig.controller_state_stale_s = {self.controller_state_stale_s!r}: "
                f"must be at most state_stale_s = {self.state_stale_s!r} s (the controller's "
                f"limit is the tighter)"
            )

    def with_flags(self, **values: float | None) -> FreshnessConfig:
        """These limits with the fields given set (None leaves one as it is).

        `state_stale_s` moves `controller_state_stale_s` with it by their ratio here (0.4 by
        default: 50 → 20 ms), unless that is given too: raising the state limit on a loaded
        host reaches the controller as well, whose limit stays the tighter.
        """
        given = {k: v for k, v in values.items() if v is not None}
        state = given.get("state_stale_s")
        if isinstance(state, (int, float)) and "controller_state_stale_s" not in given:
            ratio = self.controller_state_stale_s / self.state_stale_s
            given["controller_state_stale_s"] = round(state * ratio, 9)
        return dataclasses.replace(self, **given)


# The services that stand between a hand and the arm, on one PC: the control path (robot_io, the
# supervisor, the controller) and, in a cell without hardware, the simulator standing for the arm
# and the trackers for the sensors. Telemetry only watches, and is never among them.
REALTIME_SERVICES = ("sim", "robot_io", "supervisor", "controller", "tracker")
REALTIME_MAX_PRIORITY = 98  # 99 is left to the kernel's own real-time threads (watchdogs)


@dataclass(frozen=True)
class SchedulingConfig:
    """The cell file's `[scheduling]`: real-time scheduling for the services that must not be late.

    Under Linux's ordinary scheduler a busy process shares the cores with the control path
    fairly, so a loop that should run every 2 ms waits behind it for a time slice, and the cell
    stops for late data (docs/performance.md, Availability). With `realtime_priority` from 1 to
    98 every service of a kind in `realtime_services` runs under SCHED_FIFO at that priority: a
    runnable thread of it runs before every ordinary process, and the ordinary ones get what it
    leaves. Every loop of ours waits for its input or its period, and the kernel keeps 5 % of
    each second for ordinary processes however busy real-time ones are
    (`sched_rt_runtime_us`), so a service that spun could not lock the host.

    0 (the default) asks for nothing. Where the host does not grant it (no CAP_SYS_NICE, no
    `ulimit -r`, a container without `cap_add: SYS_NICE`) each service logs so and runs at
    ordinary priority (services/runtime/scheduling.py): it is a lever, never a condition to run.
    """

    realtime_priority: int = 0
    realtime_services: tuple[str, ...] = REALTIME_SERVICES

    def __post_init__(self) -> None:
        p = self.realtime_priority
        if type(p) is not int or not 0 <= p <= REALTIME_MAX_PRIORITY:
            raise ValueError(
                f"SchedulingConfig.realtime_priority = {p!r}: must be an integer in "
                f"[0, {REALTIME_MAX_PRIORITY}] (0: ordinary scheduling)"
            )
        unknown = [s for s in self.realtime_services if s not in REALTIME_SERVICES]
        if unknown:
            raise ValueError(
                f"SchedulingConfig.realtime_services = {list(self.realtime_services)!r}: "
                f"{', '.join(map(repr, unknown))} not among {', '.join(REALTIME_SERVICES)}"
            )

    def priority(self, service: str) -> int:
        """The real-time priority a process of kind `service` asks for (0: none)."""
        return self.realtime_priority if service in self.realtime_services else 0


def from_mapping(cls: type[T], values: Mapping[str, Any]) -> T:
    """Build a config dataclass from a TOML table; unknown keys are an error naming the key.

    Lists become tuples; a table given for a field whose type is itself a config dataclass is
    built into one the same way.
    """
    from_table = getattr(cls, "from_table", None)
    if from_table is not None:  # a config with its own table rule (ControlConfig's groups)
        return from_table(values)
    names = [f.name for f in dataclasses.fields(cls)]  # type: ignore[arg-type]
    for key in values:
        if key not in names:
            raise ValueError(f"{cls.__name__}: unknown field {key!r} (known: {', '.join(names)})")
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for k, v in values.items():
        if isinstance(v, Mapping) and dataclasses.is_dataclass(hints[k]):
            v = from_mapping(hints[k], v)
        elif isinstance(v, list):
            v = tuple(v)
        kwargs[k] = v
    return cls(**kwargs)


def load_toml(path: str | Path, cls: type[T], table: str) -> T:
    """Read `[table]` of a TOML deployment file into `cls` (missing table → defaults)."""
    with open(path, "rb") as fh:
        doc = tomllib.load(fh)
    return from_mapping(cls, doc.get(table, {}))


__all__ = [
    "METHODS",
    "REALTIME_SERVICES",
    "UR10_DQ_LIMIT_RAD_S",
    "AvoidanceConfig",
    "ControlConfig",
    "FreshnessConfig",
    "InversionConfig",
    "JointLimitsConfig",
    "MovingHandsConfig",
    "PlausibilityConfig",
    "SSMConfig",
    "SchedulingConfig",
    "StreamRates",
    "TableConfig",
    "TaskConfig",
    "TreeConfig",
    "WholeArmConfig",
    "check_range",
    "check_vector",
    "field",
    "from_mapping",
    "load_toml",
]
