"""How fast a hand moves: a per-hand velocity filter, with the 1-σ of what it estimates.

A constant-velocity Kalman filter, the same on each axis of the cell frame. Why this one: the
samples come at irregular intervals (a tracker's loop under load, arrival times, dropouts), and
the Kalman filter's gains follow the interval and the time unseen by themselves, where an
alpha-beta filter's fixed gains hold only at a fixed rate; it also gives the uncertainty the law
needs, and its innovation's covariance is the gate that tells a glitch from motion. Its state
per axis is (p, v) with the white-acceleration model

    p ← p + v·dt,   P ← F P Fᵀ + q·[[dt³/3, dt²/2], [dt²/2, dt]],   F = [[1, dt], [0, 1]]

and a tracked position is a measurement of p with variance `noise_m`². Every axis has the same
model and is measured at the same instants, so one 2×2 covariance serves all three: σ is the
same along any direction.

The rules:

* an untracked sample (the tracker's own prediction, or a glitch `HandFilter` replaced) measures
  nothing: the estimate is predicted to its time and its uncertainty grows;
* the same position again within `hold_s` of its first sighting is a sample-and-hold repeat (a
  source slower than its reader), not a new measurement; after `hold_s` every sample of it is
  one: the hand is still and the source noiseless, and each sample says so again (one
  measurement per `hold_s` would settle such a hand's σ as if it were sampled at 20 Hz, 0.24 m/s
  against 0.12 at 250 Hz, and `whole_arm_v`, which takes a hand's closing speed as its estimate
  plus σ, would back away from a hand that does not move);
* a tracked sample farther from the prediction than `gate_sigma` standard deviations of the
  innovation is a glitch and is not fused: one bad sample cannot make a velocity;
  `gate_restart_n` of them in a row mean the hand is elsewhere, and the filter restarts there;
* the first tracked sample, and one after more than `restart_gap_s` unseen, restarts the
  filter: p at the sample, v = 0 with σ `speed_prior_m_s`.

Pure: time is an argument (`t_s`, seconds on any one clock, which the velocity is relative to),
nothing reads a clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from common.config import check_range
from common.control.vec3 import ZERO, Vec3, check_finite3


@dataclass(frozen=True)
class HandMotionConfig:
    """The filter's parameters.

    With the defaults, for samples at 250 Hz with 2 mm of noise (tests/test_hand_motion.py
    holds these figures; `python -m cobotgear.bench_hand_motion` measures the synthetic human):
    from a start, or after a step of up to 3 m/s, the velocity is within 10 % in 40 ms; a
    constant acceleration is followed 15 ms late; a still hand's velocity is 0.07 m/s rms along
    any direction; a glitch within the gate (13 mm) moves it by at most 0.35 m/s.
    """

    noise_m: float = 0.002  # 1-σ per axis of a tracked position, m
    # Spectral density of the acceleration the constant-velocity model leaves out: larger
    # follows a change of velocity sooner and passes more noise (0.5: 18 ms late, 0.05 m/s rms
    # still; 2: 12 ms, 0.08 m/s).
    accel_psd_m2_s3: float = 1.0
    gate_sigma: float = 5.0  # innovations beyond this many σ (3-D) are glitches
    gate_restart_n: int = 5  # this many glitches in a row: the hand is elsewhere, restart there
    hold_s: float = 0.05  # a repeated position within this of its first sighting is a repeat
    # (longer held, each sample of it is a measurement: a still hand)
    restart_gap_s: float = 0.25  # unseen longer than this: the next sighting restarts the filter
    # 1-σ of the velocity of a hand just (re)started and of one unseen beyond restart_gap_s:
    # ISO 13855's approach speed of a hand.
    speed_prior_m_s: float = 2.0

    def __post_init__(self) -> None:
        check_range(self, "noise_m", 0.0, 1.0, "m", lo_open=True)
        check_range(self, "accel_psd_m2_s3", 0.0, 1e4, "m²/s³", lo_open=True)
        check_range(self, "gate_sigma", 1.0, 100.0)
        n = self.gate_restart_n
        if type(n) is not int or not 1 <= n <= 1000:
            raise ValueError(
                f"HandMotionConfig.gate_restart_n = {n!r}: must be an int in [1, 1000]"
            )
        check_range(self, "hold_s", 0.0, 1.0, "s")
        check_range(self, "restart_gap_s", 0.0, 60.0, "s", lo_open=True)
        check_range(self, "speed_prior_m_s", 0.0, 10.0, "m/s", lo_open=True)


class MotionEstimate(NamedTuple):
    """Where a hand is and how fast it moves at `t_s`, with 1-σ along any direction."""

    t_s: float  # the time it is for, s
    p_cell_m: Vec3  # position, cell frame, m
    v_cell_m_s: Vec3  # velocity, cell frame, m/s
    p_sigma_m: float  # 1-σ of p along any direction, m
    v_sigma_m_s: float  # 1-σ of v along any direction, m/s
    unseen_s: float  # time since the last position fused, s (0 at a fused sample)


class HandMotion:
    """One hand's velocity filter (see the module's rules). Not thread-safe.

    Counters: `gated` (glitches not fused), `repeats` (sample-and-hold repeats skipped),
    `restarts` (after the first start: long gaps and runs of glitches).
    """

    def __init__(self, cfg: HandMotionConfig | None = None) -> None:
        self.cfg = cfg = cfg if cfg is not None else HandMotionConfig()
        self._r = cfg.noise_m**2
        self._q = cfg.accel_psd_m2_s3
        self._gate_sq = cfg.gate_sigma**2
        self.gated = self.repeats = self.restarts = 0
        self._t: float | None = None  # time of the state: the last fused sample
        self._t_last = -math.inf  # the newest sample taken
        self._p: Vec3 = ZERO
        self._v: Vec3 = ZERO
        self._a = self._b = self._c = 0.0  # covariance per axis [[a, b], [b, c]]: m², m²/s, m²/s²
        self._held: tuple[Vec3, float] | None = None  # newest tracked position, first seen at
        self._run = 0  # glitches in a row

    def update(self, t_s: float, p_cell_m: Vec3, tracked: bool) -> MotionEstimate | None:
        """The estimate at `t_s` after a sample of the hand there; None before its first
        tracked sample. A sample older than one already taken changes nothing.

        ValueError for a time or position that is not finite, or `tracked` that is not a bool.
        """
        if not (isinstance(t_s, int | float) and not isinstance(t_s, bool) and math.isfinite(t_s)):
            raise ValueError(f"HandMotion.update: t_s must be a finite number (s), got {t_s!r}")
        check_finite3("HandMotion.update: p_cell_m", p_cell_m)
        if type(tracked) is not bool:
            raise ValueError(f"HandMotion.update: tracked must be a bool, got {tracked!r}")
        if self._t is None:
            if not tracked:
                return None
            self._start(t_s, p_cell_m, first=True)
            return self.estimate(t_s)
        if t_s < self._t_last:
            return self.estimate(self._t_last)
        self._t_last = t_s
        if not tracked:
            return self.estimate(t_s)
        p = (float(p_cell_m[0]), float(p_cell_m[1]), float(p_cell_m[2]))
        if t_s - self._t > self.cfg.restart_gap_s:
            self._start(t_s, p)
            return self.estimate(t_s)
        held = self._held
        if held is None or p != held[0]:
            self._held = (p, t_s)
        elif t_s - held[1] < self.cfg.hold_s:
            self.repeats += 1
            return self.estimate(t_s)
        dt = t_s - self._t
        a, b, c, (px, py, pz), (vx, vy, vz) = *self._predicted(dt), self._v
        nx, ny, nz = p[0] - px, p[1] - py, p[2] - pz
        s = a + self._r
        if (nx * nx + ny * ny + nz * nz) > self._gate_sq * s:
            self.gated += 1
            self._run += 1
            if self._run >= self.cfg.gate_restart_n:
                self._start(t_s, p)
            return self.estimate(t_s)
        self._run = 0
        kp, kv = a / s, b / s
        self._p = (px + kp * nx, py + kp * ny, pz + kp * nz)
        self._v = (vx + kv * nx, vy + kv * ny, vz + kv * nz)
        self._a, self._b, self._c = a * self._r / s, b * self._r / s, c - b * b / s
        self._t = t_s
        return MotionEstimate(t_s, self._p, self._v, math.sqrt(self._a), math.sqrt(self._c), 0.0)

    def estimate(self, t_s: float | None = None) -> MotionEstimate | None:
        """The estimate predicted to `t_s` (default: the newest sample's time; never before the
        last fused one); None before the first tracked sample.

        Unseen for longer than `restart_gap_s`, the velocity is no longer known: v is 0 with σ
        `speed_prior_m_s`, and the position is held where the prediction had it at the gap's end,
        its σ growing at `speed_prior_m_s`.
        """
        if self._t is None:
            return None
        t = self._t_last if t_s is None else max(t_s, self._t)
        dt = t - self._t
        gap = self.cfg.restart_gap_s
        if dt <= gap:
            a, _, c, p = self._predicted(dt)
            return MotionEstimate(t, p, self._v, math.sqrt(a), math.sqrt(c), dt)
        a, _, c, p = self._predicted(gap)
        prior = self.cfg.speed_prior_m_s
        return MotionEstimate(
            t,
            p,
            ZERO,
            math.sqrt(a + (prior * (dt - gap)) ** 2),
            max(math.sqrt(c), prior),
            dt,
        )

    def _predicted(self, dt: float) -> tuple[float, float, float, Vec3]:
        """Covariance (a, b, c) and position of the state predicted `dt` ahead."""
        a, b, c, q = self._a, self._b, self._c, self._q
        p, v = self._p, self._v
        return (
            a + dt * (2.0 * b + dt * c) + q * dt**3 / 3.0,
            b + dt * c + q * dt * dt / 2.0,
            c + q * dt,
            (p[0] + v[0] * dt, p[1] + v[1] * dt, p[2] + v[2] * dt),
        )

    def _start(self, t_s: float, p: Vec3, first: bool = False) -> None:
        self.restarts += 0 if first else 1
        self._t = self._t_last = t_s
        self._p = (float(p[0]), float(p[1]), float(p[2]))
        self._v = ZERO
        self._a, self._b, self._c = self._r, 0.0, self.cfg.speed_prior_m_s**2
        self._held = (self._p, t_s)
        self._run = 0
