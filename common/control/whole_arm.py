"""The whole-arm method: every link guarded, avoidance before the task, one small QP per step.

The paper's law measures the repulsion at the robot point nearest the hand and commands it as a
TCP translation. For a point on the forearm that translation is not the point's: about 5 % of
random forearm cases drove the forearm *toward* the hand (issue 7), and the upper arm and the
shoulder were not guarded at all. Here every (hand, link) pair (exact hull distances,
common/arm_geometry.py) acts at its own closest point x through x's point Jacobian P(x) (3×6,
the joints that move its link), and the joint velocities come from one QP:

    minimise    (1 − w̄)·‖J q̇ − [vPC; ω]‖²_W  +  Σ_pairs w·‖P(x) q̇ − v_rep‖²  +  λ²‖q̇‖²
    subject to  nᵀ P(x) q̇ ≤ u(d)           every pair with d < dAT + approach_range_m
                lo ≤ q̇ ≤ hi               joint velocity limits, position-limit braking ramp

* The TCP task is the paper's position controller, eqs. (1)–(3), and the held tool orientation;
  W weighs the orientation rows by `w_ori`, so orientation gives way before position.
* The pair tasks are the paper's avoidance, eqs. (4)–(12), at the pair's closest point: v_rep =
  (the point's velocity) + krep·F, F radial, eq. (4), for every pair of a hand in the avoidance
  zone and, for a type-1 hand, the rotational terms of eqs. (5)–(10) at its nearest pair (their
  directions as `apf.around_direction` gives them, not eq. (7)/(10)'s sign rule); the
  weights are eq. (13)'s, w = e^{−τ d}, faded in over the band's width inside dAT
  (`entry_fade`), w̄ their largest. With a single pair at the TCP and no constraint active
  this is eq. (13): v = (1 − w)·vPC + w·v_rep. Eq. (4)'s push is scaled by how fast the task
  drives the point at the hand, the rotational terms by how fast it drives the point at all (see
  `solve`); |F| is capped at vmax/w, so a pair's push adds at most the TCP speed limit, as the
  paper's clamp of the blended velocity does.
* The constraints put avoidance first: the closest point of any pair may approach the hand at
  most at u(d) — `approach_speed_m_s`, falling linearly to zero a band's width outside dACT
  (`stop_distance_m`) inside the zone, and a braking curve
  u = approach_speed + √(2·approach_decel·(d − dAT)) outside it, so the bound is
  continuous (no jump when a pair comes within range) and the arm is slowed before the zone, not
  stopped at its edge. u ≥ 0 and lo ≤ 0 ≤ hi, so q̇ = 0 satisfies everything: the QP is always
  feasible. The hands are taken as still: an arm held to "not toward" does not retreat from a
  hand that comes at it, it holds, and hands over in free-drive at dACT.
* Joint limits are bounds of the same QP (`UR10Model.joint_bounds`), so a saturated joint's share
  of the task goes to the others where the arm can, instead of being clipped after the fact.

Why a QP and not null-space projection or a prioritised equality scheme: "do not approach" is an
inequality — a point may move away or sideways freely. Null-space projection makes it an equality
(the point is held to one velocity), gives up the TCP task in those directions even when the task
already moves away, and switches the projector's rank, and so the command, as pairs come and go.
Joint limits are inequalities too. With six variables and ≤ ~40 rows, daqp (a dual active-set
solver for small dense QPs) takes ~15 µs (`cobotgear bench core`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from common.arm_geometry import Pair
from common.config import ControlConfig
from common.control import apf, qp
from common.control.apf import Obstacle, Repulsion
from common.control.bands import Band
from common.control.law import LawInput, LawOutput
from common.control.vec3 import ZERO, Vec3, add, clamp_norm, norm, scale, sub, unit, vec
from common.robot_model import Kinematics, UR10Model, singularity_terms

# [x]× = Σ_k x_k E_k: row k of _SKEW is E_k flattened, so X @ _SKEW is every point's [x]×
_SKEW = np.array(
    (
        (0.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0),
        (0.0, 0.0, 1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0),
        (0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    )
)
_JOINT_MASKS = np.array([[1.0 if j < k else 0.0 for j in range(6)] for k in range(7)])


class _OrientationWeights(dict):
    """w_ori -> the TCP task's row weights (1, 1, 1, w_ori, w_ori, w_ori), built once each."""

    def __missing__(self, w_ori: float) -> np.ndarray:
        rows = self[w_ori] = np.array((1.0, 1.0, 1.0, w_ori, w_ori, w_ori))
        return rows


_W_ROWS_ORI = _OrientationWeights()


def stop_distance_m(cfg: ControlConfig) -> float:
    """Where u(d) reaches zero: a band's width (`d_at_band_m`) outside dACT, but inside dAT. At
    dACT itself a point held to u → 0 settles on the threshold, and the shaper's lag behind a
    tightening bound carries it over often enough to latch free-drive with the hand still."""
    return min(cfg.tree.d_act_m + cfg.tree.d_at_band_m, 0.5 * (cfg.tree.d_act_m + cfg.tree.d_at_m))


def approach_bound(d_m: float, cfg: ControlConfig) -> float:
    """u(d): how fast (m/s) a guarded point may approach a hand at distance d (see the module)."""
    if d_m >= cfg.tree.d_at_m:
        return cfg.whole_arm.approach_speed_m_s + math.sqrt(
            2.0 * cfg.whole_arm.approach_decel_m_s2 * (d_m - cfg.tree.d_at_m)
        )
    d_stop = stop_distance_m(cfg)
    if d_m <= d_stop:
        return 0.0
    return cfg.whole_arm.approach_speed_m_s * (d_m - d_stop) / (cfg.tree.d_at_m - d_stop)


def approach_bounds(d_m: Sequence[float], cfg: ControlConfig) -> list[float]:
    """`approach_bound` for each distance (plain floats: a step has a few, where numpy's
    per-call cost is most of the work)."""
    d_at, speed = cfg.tree.d_at_m, cfg.whole_arm.approach_speed_m_s
    d_stop = stop_distance_m(cfg)
    two_a = 2.0 * cfg.whole_arm.approach_decel_m_s2
    span = d_at - d_stop
    out = []
    for d in d_m:
        if d >= d_at:
            out.append(speed + math.sqrt(two_a * (d - d_at)))
        elif d <= d_stop:
            out.append(0.0)
        else:
            out.append(speed * (d - d_stop) / span)
    return out


def entry_fades(d_m: Sequence[float], cfg: ControlConfig) -> list[float]:
    """`entry_fade` for each distance."""
    return [entry_fade(d, cfg) for d in d_m]


def entry_fade(d_m: float, cfg: ControlConfig) -> float:
    """The pair tasks' weight factor: 0 at dAT, 1 from dAT − `d_at_band_m` in (smoothstep).

    The paper's weight jumps from 0 to e^{−τ·dAT} as a hand enters the zone (0.135 at dAT
    0.1 m, where `dat/0.1` then cycled in and out of the zone); faded in over the band's width,
    the law is continuous at the zone's edge, on entry (d = dAT) and on exit (d = dAT + band).
    """
    if d_m >= cfg.tree.d_at_m:
        return 0.0
    if cfg.tree.d_at_band_m <= 0.0:
        return 1.0
    s = min(1.0, (cfg.tree.d_at_m - d_m) / cfg.tree.d_at_band_m)
    return s * s * (3.0 - 2.0 * s)


def point_jacobians(kin: Kinematics, pairs: Sequence[Pair]) -> np.ndarray:
    """(m, 3, 6): the linear velocity Jacobian of each pair's closest point, cell frame.

    Column j of P(x) is v_j + ω_j × x for the joints j that move the link (kin.J_spatial_cell),
    zero for the others. ω × x = −[x]× ω, and [x]× is linear in x, so all the points' Jacobians
    are two matrix products: the skew matrices of every point at once, then V − [x]× W.
    """
    Js = kin.J_spatial_cell
    m = len(pairs)
    X = np.array([p.p_cell for p in pairs], dtype=float).reshape(m, 3)
    skew = (X @ _SKEW).reshape(m, 3, 3)  # [x]× of every point
    P = Js[:3] - skew @ Js[3:]
    return P * _JOINT_MASKS[[p.joints for p in pairs]][:, None, :]


def reference_rates(kin: Kinematics, v_pc: Vec3, cfg: ControlConfig) -> np.ndarray:
    """Joint rates that realise vPC at the TCP with the orientation held (the same damped least
    squares as the paper method's inversion): where the position controller alone would take
    every point of the arm."""
    U, S, Vt = kin.svd
    _, _, lam2 = singularity_terms(S, cfg)
    twist = np.array((v_pc[0], v_pc[1], v_pc[2], 0.0, 0.0, 0.0))
    return Vt.T @ ((S / (S * S + lam2)) * (U.T @ twist))


def heading(P: np.ndarray, dq_ref: np.ndarray) -> Vec3:
    """A pair's heading for the type test (Fig. 3): the velocity the position controller alone
    would give its closest point, P(x)·q̇_ref.

    The paper takes the TCP's actual velocity, which under its law is also the commanded one.
    Under this law's constraints a blocked point's actual velocity is tangential by construction,
    so that test would call every blocked hand "not imminent" and drop the rotational terms that
    take the arm round it (`dat/0.1` would hold 15 s in front of the hand, the type flipping as
    the point starts and stops). The intended velocity does not depend on what the law does
    with it, so the type changes only as the geometry does.
    """
    return vec(P @ dq_ref)


def motion(v_point: Vec3, v_ref: Vec3, cfg: ControlConfig) -> Vec3:
    """vR of eq. (5) at a pair's closest point: its actual velocity, as the paper's, blended
    below `v_still_m_s` toward the intended one `v_ref` (all of it at rest) — blended, not
    switched, so that eq. (6)'s direction does not flip with a speed that hovers there.

    Not the intended velocity, as the type test takes: b1 = (vR × nRO) × nRO is −vR's component
    across nRO, which for the intended velocity of a point held in front of the hand is close to
    zero and turned by every millimetre (`theta/45` would creep 7 s beside the hand with F_rep2
    reversing step by step); the actual motion round the hand is well defined and keeps its way.
    """
    s = norm(v_point) / cfg.avoidance.v_still_m_s if cfg.avoidance.v_still_m_s > 0.0 else 1.0
    if s >= 1.0:
        return v_point
    return add(v_point, scale(1.0 - s, v_ref))


def intended_angle_rad(h: Vec3, n_cell: Vec3, cfg: ControlConfig) -> float:
    """angle(vR, xRO) of Fig. 3 for an intended heading `h`: π/2 (type 2) when the position
    controller would move the point slower than `v_still_m_s` — at its goal the arm is not
    heading anywhere, and type 1's rotational terms there only shook it round its goal."""
    if norm(h) < cfg.avoidance.v_still_m_s:
        return math.pi / 2
    return apf.obstacle_angle_rad(h, n_cell)


def pair_angle_rad(kin: Kinematics, pair: Pair, dq_ref: np.ndarray, cfg: ControlConfig) -> float:
    """angle(vR, xRO) of Fig. 3 at a pair's closest point (π/2 for a link no joint moves)."""
    if pair.joints == 0:
        return math.pi / 2
    P = point_jacobians(kin, (pair,))[0]
    return intended_angle_rad(heading(P, dq_ref), pair.n_cell, cfg)


@dataclass(frozen=True, slots=True)
class Guarded:
    """The pairs the step guards: every (hand, link) pair within reach of a moving link, their
    point Jacobians, normals and distances, and which of them carry an avoidance task."""

    pairs: list[Pair]
    P: np.ndarray  # (m, 3, 6) point Jacobians
    task: list[tuple[int, int, bool]]  # (index into pairs, obstacle index, the hand's nearest)
    owner: list[int]  # per pair, the index of its obstacle

    @classmethod
    def of(
        cls,
        kin: Kinematics,
        obstacles: Sequence[Obstacle],
        pairs: Sequence[Sequence[Pair]],
        bands: Mapping[str, Band],
        cfg: ControlConfig,
    ) -> Guarded:
        reach_zone = cfg.tree.d_at_m + cfg.tree.d_at_band_m
        reach = cfg.tree.d_at_m + max(cfg.whole_arm.approach_range_m, cfg.tree.d_at_band_m)
        guarded: list[Pair] = []
        task: list[tuple[int, int, bool]] = []
        owner: list[int] = []
        for j, (ob, prs) in enumerate(zip(obstacles, pairs)):
            band = bands.get(ob.id)
            in_zone = band is not None and band.avoiding
            for k, pr in enumerate(prs):
                if pr.d_m >= reach or pr.joints == 0:
                    continue
                if in_zone and pr.d_m < reach_zone:
                    task.append((len(guarded), j, k == 0))
                guarded.append(pr)
                owner.append(j)
        P = point_jacobians(kin, guarded) if guarded else np.zeros((0, 3, 6))
        return cls(guarded, P, task, owner)

    def rows(self) -> np.ndarray:
        """(m, 6): each pair's nᵀP(x), its closest point's speed toward its hand per q̇."""
        N = np.array([p.n_cell for p in self.pairs], dtype=float).reshape(-1, 3)
        return np.einsum("mk,mkj->mj", N, self.P)

    def approach_limit(self, cfg: ControlConfig) -> qp.ApproachLimit:
        """nᵀP(x) q̇ ≤ u(d) for every guarded pair (the hands taken as still)."""
        if not self.pairs:
            return qp.NO_APPROACH_LIMIT
        return qp.ApproachLimit(
            self.rows(), np.array(approach_bounds([p.d_m for p in self.pairs], cfg))
        )


@dataclass(frozen=True, slots=True)
class Avoidance:
    """The avoidance terms of one step: the pair tasks, the repulsions, the largest weight."""

    tasks: qp.PointTasks | None
    repulsions: tuple[Repulsion, ...]
    w_bar: float


def avoidance(
    kin: Kinematics,
    g: Guarded,
    v_pc: Vec3,
    p_goal: Vec3,
    obstacles: Sequence[Obstacle],
    bands: Mapping[str, Band],
    cfg: ControlConfig,
) -> Avoidance:
    """Eq. (4) at every task pair, eqs. (5)–(10) at each hand's nearest pair, each pair's
    target eq. (12) weighted by eq. (13)'s w (see the module notes)."""
    if not g.task:
        return Avoidance(None, (), 0.0)
    U, S, Vt = kin.svd
    _, _, lam2 = singularity_terms(S, cfg)
    twist_pc = np.array((v_pc[0], v_pc[1], v_pc[2], 0.0, 0.0, 0.0))
    dq_ref = Vt.T @ ((S / (S * S + lam2)) * (U.T @ twist_pc))  # = reference_rates(kin, v_pc)
    rows = [i for i, _, _ in g.task]
    Pt = g.P[rows]
    D = [g.pairs[i].d_m for i in rows]
    rho = [max(d, 0.0) for d in D]
    w = [math.exp(-cfg.avoidance.tau_per_m * r) * e for r, e in zip(rho, entry_fades(D, cfg))]
    v_point = (Pt @ kin.dq_rad_s).tolist()  # (k, 3): each point's velocity
    # Eq. (4) pushes a point back from a hand the task drives it at, in proportion to how fast
    # (all of it from the TCP speed limit on): with the constraints holding the arm off the hand,
    # the paper's push at any speed held an arm whose goal lies near a hand off that goal. A hand
    # that comes at an arm the task does not drive at it meets no push: the arm holds, and hands
    # over in free-drive at dACT.
    intended = (Pt @ dq_ref).tolist()  # (k, 3): each point's velocity under the task alone
    p_tcp = vec(kin.p_cell_tcp)
    n_rg = unit(sub(p_goal, p_tcp)) or ZERO
    p_base = vec(kin.p_cell_base)
    blend = math.radians(cfg.avoidance.straight_at_deg)
    v_lim, k_ca1, k_rep = cfg.task.v_tcp_max_m_s, cfg.avoidance.k_ca1_m3_s, cfg.avoidance.k_rep
    targets = []
    repulsions: list[Repulsion] = []
    for r, (i, j, first) in enumerate(g.task):
        n = g.pairs[i].n_cell
        vi = intended[r]
        toward = (vi[0] * n[0] + vi[1] * n[1] + vi[2] * n[2]) / v_lim
        push = -k_ca1 / max(rho[r], apf.D_FLOOR_M) ** 2 * min(1.0, max(0.0, toward))
        F = scale(push, n)
        if first and w[r] > 0.0:
            pr, ob = g.pairs[i], obstacles[j]
            h = motion(vec(v_point[r]), vec(vi), cfg)
            rep = apf.repulsion_terms(
                ob.id, bands[ob.id].kind, pr.n_cell, rho[r], h, n_rg, sub(p_base, pr.p_cell),
                cfg, True, blend,
            )  # fmt: skip
            # The rotational terms take the arm round a hand it is driven at: they fade with
            # the speed the task drives the point at (all of them from the TCP speed limit on),
            # so an arm at its goal beside a hand is not shaken round it.
            drive = min(1.0, norm(vec(vi)) / v_lim)
            F = add(F, scale(drive, add(rep.f_rep2, rep.f_rep3)))
            repulsions.append(rep)
        # a pair's push adds at most the TCP speed limit (never the ramped one: avoidance first)
        nF = norm(F)
        if w[r] > 0.0 and nF * w[r] > v_lim:
            F = scale(v_lim / (w[r] * nF), F)
        vp = v_point[r]
        targets.append((vp[0] + k_rep * F[0], vp[1] + k_rep * F[1], vp[2] + k_rep * F[2]))
    tasks = qp.PointTasks(Pt, np.array(targets), np.array(w))
    return Avoidance(tasks, tuple(repulsions), max(w))


def tcp_twist(
    kin: Kinematics, v_pc: Vec3, R_hold: np.ndarray, slow: float, w_max: float, cfg
) -> np.ndarray:
    """The TCP task's twist: vPC (eqs. 1–3, clamped) and the held tool orientation, both slowed
    by the singularity factor `slow`."""
    omega = cfg.task.k_ori_per_s * pin.log3(R_hold @ kin.R_cell_tcp.T)
    n_omega = math.hypot(*omega)
    if n_omega > w_max:
        omega = omega * (w_max / n_omega)
    o0, o1, o2 = (omega * slow).tolist()
    return np.array((slow * v_pc[0], slow * v_pc[1], slow * v_pc[2], o0, o1, o2))


ApproachRule = Callable[[Guarded, LawInput, ControlConfig], qp.ApproachLimit]


def still_hands(g: Guarded, x: LawInput, cfg: ControlConfig) -> qp.ApproachLimit:
    """The approach limit for hands taken as still: u(d) for every guarded pair."""
    return g.approach_limit(cfg)


def solve(
    model: UR10Model, x: LawInput, cfg: ControlConfig, rule: ApproachRule = still_hands
) -> LawOutput:
    """The whole-arm law for one step (see the module notes): the TCP task, the avoidance
    tasks, the damping, the approach limit (`rule`'s) and the joint bounds, stacked into one QP.
    `x.speed_scale` scales the task's speed limits; the avoidance is never scaled."""
    kin = x.kin
    v_pc = clamp_norm(
        apf.position_velocity(vec(kin.p_cell_tcp), x.p_goal_m, x.v_goal_m_s, cfg),
        cfg.task.v_tcp_max_m_s * x.speed_scale,
    )
    g = Guarded.of(kin, x.obstacles, x.pairs, x.bands, cfg)
    _, S, _ = kin.svd
    cond, slow, lam2 = singularity_terms(S, cfg)
    t = tcp_twist(kin, v_pc, x.R_hold, slow, cfg.task.w_tcp_max_rad_s * x.speed_scale, cfg)
    avoid = avoidance(kin, g, v_pc, x.p_goal_m, x.obstacles, x.bands, cfg)
    w_task = 1.0 - avoid.w_bar
    tasks: list[qp.Task] = [] if avoid.tasks is None else [avoid.tasks]
    tasks.append(qp.TwistTask(kin.J_cell, t, _W_ROWS_ORI[cfg.whole_arm.w_ori], w_task))
    tasks.append(qp.Regularisation(w_task * lam2 + cfg.whole_arm.w_damping))
    approach = rule(g, x, cfg)
    lo, hi = model.joint_bounds(kin.q_rad, cfg)
    sol = qp.solve(tasks, [approach, x.limits], qp.Bounds(lo, hi))
    brake = ""
    if not sol.solved and len(approach.u) and float(approach.u.min()) < 0.0:
        i = int(np.argmin(approach.u))
        brake = (
            f"no command keeps the arm from {x.obstacles[g.owner[i]].id}: "
            f"{g.pairs[i].link} asked to back off at {-float(approach.u[i]):.2f} m/s"
        )
    f_rep = ZERO
    for rep in avoid.repulsions:
        f_rep = add(f_rep, rep.f_rep)
    return LawOutput(
        sol.dq_rad_s,
        v_pc,
        f_rep,
        avoid.w_bar,
        avoid.repulsions,
        cond,
        slow,
        sol.active or not sol.solved,
        approach.stacked(x.limits),
        sol.solved,
        brake,
    )


class WholeArmLaw:
    """Every link guarded through its own point Jacobian, avoidance before the task."""

    name = "whole_arm"

    def pairs(
        self, model: UR10Model, kin: Kinematics, obstacles: Sequence[Obstacle], cfg: ControlConfig
    ) -> list[tuple[Pair, ...]]:
        """Exact hand-sphere to link-hull distances of every moving link (arm_geometry)."""
        reach = cfg.tree.d_at_m + max(cfg.whole_arm.approach_range_m, cfg.tree.d_at_band_m)
        geometry = model.geometry(cfg.whole_arm.hand_radius_m)
        return geometry.pairs(kin.q_rad, [ob.p_cell_m for ob in obstacles], reach, moving_only=True)

    def angles(
        self,
        kin: Kinematics,
        v_pc: Vec3,
        obstacles: Sequence[Obstacle],
        pairs: Sequence[Sequence[Pair]],
        near: Sequence[int],
        cfg: ControlConfig,
    ) -> list[float]:
        """At each hand's nearest point, heading where the position controller would take it
        (`heading`), every point at once."""
        dq_ref = reference_rates(kin, v_pc, cfg)
        first = [pairs[j][0] for j in near]
        P = point_jacobians(kin, first)
        return [
            intended_angle_rad((h[0], h[1], h[2]), pr.n_cell, cfg) if pr.joints else math.pi / 2
            for pr, h in zip(first, (P @ dq_ref).tolist())
        ]

    def entry_distance_m(
        self, d_m: float, ob: Obstacle, pair: Pair, kin: Kinematics, cfg: ControlConfig
    ) -> float:
        return d_m

    def solve(self, model: UR10Model, x: LawInput, cfg: ControlConfig) -> LawOutput:
        return solve(model, x, cfg)


__all__ = [
    "ApproachRule",
    "Avoidance",
    "Guarded",
    "WholeArmLaw",
    "approach_bound",
    "avoidance",
    "entry_fade",
    "heading",
    "intended_angle_rad",
    "motion",
    "pair_angle_rad",
    "point_jacobians",
    "reference_rates",
    "solve",
    "still_hands",
    "tcp_twist",
]
