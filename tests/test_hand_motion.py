"""The hand's velocity filter (common/hand_motion.py), by the figures its config states; the bench
that measures it on the synthetic human (cobotgear/bench_hand_motion.py), run small; and how a
hand's velocity reaches the law's inputs (`Obstacle`, `HandFilter`, `fresh_hands`)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.control.apf import Obstacle
from common.control.inputs import HandFilter, fresh_hands, obstacle_motion
from common.hand_motion import HandMotion, HandMotionConfig
from common.messages import HandPose, Stamped

RATE_HZ = 250.0
DT = 1.0 / RATE_HZ
NOISE_M = 0.002  # the default config's noise_m
LAG_S = 0.040  # within 10 % after a start or a step (HandMotionConfig's figures)
NOISE_OUT_M_S = 0.07  # a still hand's velocity, rms along any direction
GLITCH_DV_M_S = 0.35  # the most a glitch within the gate moves the velocity


def random_velocity(rng: np.random.Generator, lo: float, hi: float) -> np.ndarray:
    d = rng.normal(size=3)
    return d / np.linalg.norm(d) * rng.uniform(lo, hi)


def run(f: HandMotion, ts, path, rng=None, noise_m: float = 0.0):
    """Estimates of `f` fed with `path(t)` at the times `ts` (plus noise), all tracked."""
    out = []
    for t in ts:
        p = np.asarray(path(t), dtype=float)
        if rng is not None and noise_m > 0.0:
            p = p + rng.normal(0.0, noise_m, 3)
        out.append(f.update(float(t), tuple(p.tolist()), True))
    return out


# --- lag and noise --------------------------------------------------------------------------------


def test_a_constant_velocity_is_reached_within_the_lag(rng):
    for _ in range(20):
        v = random_velocity(rng, 0.3, 3.0)
        p0 = rng.uniform(-1.0, 1.0, 3)
        ts = np.arange(0.0, 1.0, DT)
        est = run(HandMotion(), ts, lambda t, v=v, p0=p0: p0 + v * t)
        late = [e for e in est if e.t_s >= LAG_S]
        err = max(np.linalg.norm(np.subtract(e.v_cell_m_s, v)) for e in late)
        assert err <= 0.1 * np.linalg.norm(v), (v, err)
        # ... and with noise, what is left after the lag is the noise alone
        f = HandMotion()
        noisy = run(f, ts, lambda t, v=v, p0=p0: p0 + v * t, rng, NOISE_M)
        e = np.array([np.subtract(x.v_cell_m_s, v) for x in noisy if x.t_s >= 0.2])
        assert np.sqrt(np.mean(e * e)) <= NOISE_OUT_M_S
        assert f.gated == 0 and f.restarts == 0


@pytest.mark.parametrize("speed_m_s", [0.5, 1.6, 2.0, 3.0])
def test_a_step_in_velocity_is_followed_within_the_lag(rng, speed_m_s):
    """Up to ISO 13855's 2 m/s by the model; a harder step is gated until the filter restarts
    on the moving hand, and is followed as soon."""
    t_step = 0.5
    for _ in range(5):
        v = random_velocity(rng, speed_m_s, speed_m_s)
        ts = np.arange(0.0, 1.5, DT)
        est = run(HandMotion(), ts, lambda t, v=v: v * max(0.0, t - t_step))
        late = [e for e in est if e.t_s >= t_step + LAG_S]
        err = max(np.linalg.norm(np.subtract(e.v_cell_m_s, v)) for e in late)
        assert err <= 0.1 * speed_m_s, (v, err)
        before = [e for e in est if 0.2 <= e.t_s < t_step]
        assert max(np.linalg.norm(e.v_cell_m_s) for e in before) < 1e-9


def test_a_constant_acceleration_is_followed_about_15_ms_late():
    """From a hand still for 0.5 s (15.1 ms here; 14.9 when a noiseless still hand was measured
    only every `hold_s`, which left its filter less sure of it)."""
    a = 20.0  # m/s², a hard reach: 0 to 2 m/s in 0.1 s
    ts = np.arange(0.0, 1.0, DT)
    est = run(HandMotion(), ts, lambda t: (0.5 * a * max(0.0, t - 0.5) ** 2, 0.0, 0.0))
    lag_s = max(a * max(0.0, e.t_s - 0.5) - e.v_cell_m_s[0] for e in est) / a
    assert 0.005 < lag_s <= 0.016


def test_noise_in_gives_the_stated_noise_out_and_the_sigma_bounds_it(rng):
    f = HandMotion()
    ts = np.arange(0.0, 20.0, DT)
    p0 = np.array([0.2, 0.8, 0.5])
    est = run(f, ts, lambda t: p0, rng, NOISE_M)[int(RATE_HZ) :]  # after the first second
    v = np.array([e.v_cell_m_s for e in est])
    p = np.array([e.p_cell_m for e in est]) - p0
    v_rms, p_rms = np.sqrt(np.mean(v * v, axis=0)), np.sqrt(np.mean(p * p, axis=0))
    v_sigma, p_sigma = np.mean([e.v_sigma_m_s for e in est]), np.mean([e.p_sigma_m for e in est])
    assert (v_rms <= NOISE_OUT_M_S).all(), v_rms
    assert (p_rms < NOISE_M).all(), p_rms  # the position is smoothed too
    # σ is what the model allows for (it expects accelerations a still hand does not make):
    # never below the error, and not far above it
    assert (v_rms <= v_sigma).all() and v_sigma <= 2.5 * v_rms.max(), (v_rms, v_sigma)
    assert (p_rms <= p_sigma).all() and p_sigma <= 2.5 * p_rms.max(), (p_rms, p_sigma)
    assert f.gated <= 2  # at 5σ in 3-D, 1.5e-5 of the samples


def test_irregular_intervals_are_followed_as_well(rng):
    v = np.array([0.8, -0.6, 0.3])
    ts = np.cumsum(rng.uniform(0.001, 0.010, 400))
    est = run(HandMotion(), ts, lambda t: v * t)
    late = [e for e in est if e.t_s >= ts[0] + 2 * LAG_S]
    assert max(np.linalg.norm(np.subtract(e.v_cell_m_s, v)) for e in late) <= 0.05


# --- repeats, dropouts and glitches ----------------------------------------------------------------


def test_sample_and_hold_repeats_are_not_taken_for_a_stop():
    """A 60 Hz source read at 250 Hz repeats each position three or four times; taken as
    measurements, those stairs would pull the velocity toward zero at every repeat."""
    v = np.array([1.0, 0.5, 0.0])

    def held(t):
        return v * (math.floor(t * 60.0) / 60.0)

    ts = np.arange(0.0, 2.0, DT)
    errors = {}
    for hold_s in (0.0, HandMotionConfig().hold_s):
        f = HandMotion(HandMotionConfig(hold_s=hold_s))
        est = run(f, ts, held)
        e = np.array([np.subtract(x.v_cell_m_s, v) for x in est if x.t_s >= 0.5])
        errors[hold_s] = float(np.sqrt(np.mean(np.sum(e * e, axis=1))))
        assert (f.repeats > 0) == (hold_s > 0.0)
    assert errors[0.05] <= 0.1 * np.linalg.norm(v), errors
    assert errors[0.0] >= 2 * errors[0.05], errors


def test_a_still_hand_of_a_noiseless_source_stays_known():
    """The same position for ever: a repeat for `hold_s`, then every sample a measurement (no
    dropout, no restart), so its σ settles as a hand's measured at every sample does."""
    f = HandMotion()
    est = run(f, np.arange(0.0, 10.0, DT), lambda t: (0.1, 0.9, 0.4))
    assert all(e.v_cell_m_s == (0.0, 0.0, 0.0) for e in est) and f.restarts == 0
    assert max(e.unseen_s for e in est) < f.cfg.hold_s + DT
    assert 0 < f.repeats < f.cfg.hold_s / DT + 1  # the first `hold_s` only
    every = HandMotion(HandMotionConfig(hold_s=0.0))  # no repeats: every sample fused
    ref = run(every, np.arange(0.0, 10.0, DT), lambda t: (0.1, 0.9, 0.4))
    assert est[-1].v_sigma_m_s == pytest.approx(ref[-1].v_sigma_m_s, rel=1e-6)
    assert est[-1].p_sigma_m == pytest.approx(ref[-1].p_sigma_m, rel=1e-6)
    early = [e for e in est if 1.0 <= e.t_s < 5.0]
    late = [e for e in est if e.t_s >= 5.0]
    for sigma in ("p_sigma_m", "v_sigma_m_s"):  # steady, not growing
        assert max(getattr(e, sigma) for e in late) <= 1.001 * max(getattr(e, sigma) for e in early)
    assert max(e.v_sigma_m_s for e in late) < f.cfg.speed_prior_m_s / 5
    assert max(e.p_sigma_m for e in late) < 0.015  # at most 50 ms of prediction


def test_uncertainty_grows_while_unseen_and_a_long_gap_restarts():
    f = HandMotion()
    v = np.array([1.0, 0.0, 0.0])
    est = run(f, np.arange(0.0, 0.5, DT), lambda t: v * t)
    seen = est[-1]
    t_seen = seen.t_s
    cfg = f.cfg
    # untracked samples (the tracker's prediction): predicted at constant velocity, σ grows
    unseen = [f.update(t_seen + k * DT, (9.0, 9.0, 9.0), False) for k in range(1, 100)]
    for a, b in zip([seen, *unseen], unseen):
        assert b.p_sigma_m > a.p_sigma_m and b.v_sigma_m_s >= a.v_sigma_m_s
    within = [e for e in unseen if e.unseen_s <= cfg.restart_gap_s]
    for e in within:
        want = np.add(seen.p_cell_m, np.multiply(seen.v_cell_m_s, e.unseen_s))
        assert np.allclose(e.p_cell_m, want) and e.v_cell_m_s == seen.v_cell_m_s
    # beyond the gap the velocity is no longer known
    beyond = [e for e in unseen if e.unseen_s > cfg.restart_gap_s]
    assert beyond and all(e.v_cell_m_s == (0.0, 0.0, 0.0) for e in beyond)
    assert all(e.v_sigma_m_s >= cfg.speed_prior_m_s for e in beyond)
    # the same without any sample: `estimate` predicts to any time
    assert f.estimate(t_seen + 0.1).p_sigma_m < f.estimate(t_seen + 0.2).p_sigma_m
    # seen again after the gap: a restart, at the sample, still, with the prior's σ
    t_back = t_seen + 100 * DT
    back = f.update(t_back, (2.0, 0.0, 0.0), True)
    assert f.restarts == 1 and back.p_cell_m == (2.0, 0.0, 0.0)
    assert back.v_cell_m_s == (0.0, 0.0, 0.0) and back.v_sigma_m_s == cfg.speed_prior_m_s


def test_one_glitch_is_gated_and_makes_no_velocity(rng):
    for _ in range(50):
        v = random_velocity(rng, 0.0, 2.0)
        f = HandMotion()
        est = run(f, np.arange(0.0, 0.5, DT), lambda t, v=v: v * t, rng, NOISE_M)
        t = est[-1].t_s + DT
        before = f.estimate(t)
        off = random_velocity(rng, 0.02, 1.0)  # 2 cm in 4 ms: a 5 m/s finite difference, or more
        after = f.update(t, tuple(np.add(v * t, off).tolist()), True)
        assert f.gated == 1
        assert after == before  # not fused at all
        # the next good samples go on as if it had not been
        est = run(f, t + DT * np.arange(1, 50), lambda t, v=v: v * t, rng, NOISE_M)
        assert np.linalg.norm(np.subtract(est[-1].v_cell_m_s, v)) < 0.3
        assert f.gated == 1 and f.restarts == 0


def test_a_glitch_within_the_gate_moves_the_velocity_little(rng):
    f = HandMotion()
    run(f, np.arange(0.0, 1.0, DT), lambda t: (0.0, 0.0, 0.0), rng, NOISE_M)
    t = 1.0
    predicted = f.estimate(t)
    a, _, _, _ = f._predicted(t - f._t)
    inside = 0.99 * f.cfg.gate_sigma * math.sqrt(a + f.cfg.noise_m**2)
    got = f.update(t, (inside, 0.0, 0.0), True)
    assert f.gated == 0 and 0.0 < got.v_cell_m_s[0] - predicted.v_cell_m_s[0] <= GLITCH_DV_M_S
    assert inside > 0.012  # the gate at 5σ is some 13 mm


def test_a_hand_that_jumps_and_stays_there_is_restarted_on(rng):
    f = HandMotion()
    est = run(f, np.arange(0.0, 0.5, DT), lambda t: (0.0, 0.0, 0.0), rng, NOISE_M)
    held = est[-1]
    n = f.cfg.gate_restart_n
    ts = 0.5 + DT * np.arange(1, n + 1)
    est = run(f, ts, lambda t: (0.3, 0.0, 0.0), rng, NOISE_M)
    assert f.gated == n and f.restarts == 1
    assert np.allclose(est[-1].p_cell_m, (0.3, 0.0, 0.0), atol=4 * NOISE_M)
    assert est[-1].v_cell_m_s == (0.0, 0.0, 0.0)
    for e in est[:-1]:  # predicted from before the jump until then
        want = np.add(held.p_cell_m, np.multiply(held.v_cell_m_s, e.t_s - held.t_s))
        assert np.allclose(e.p_cell_m, want, rtol=0.0, atol=1e-12)


def test_a_held_glitch_counts_once():
    """A sample-and-hold source repeats a bad position as it repeats a good one."""
    f = HandMotion()
    run(f, np.arange(0.0, 0.5, DT), lambda t: (0.0, 0.0, 0.0), np.random.default_rng(0), NOISE_M)
    assert f.repeats == 0
    run(f, 0.5 + DT * np.arange(1, 4), lambda t: (0.3, 0.0, 0.0))  # one glitch, read 3 times
    assert f.gated == 1 and f.repeats == 2 and f.restarts == 0


def test_before_a_first_sighting_there_is_no_estimate_and_old_samples_change_nothing():
    f = HandMotion()
    assert f.estimate() is None and f.update(0.0, (1.0, 2.0, 3.0), False) is None
    first = f.update(0.1, (1.0, 2.0, 3.0), True)
    assert first is not None and first.p_cell_m == (1.0, 2.0, 3.0) and f.restarts == 0
    assert first.p_sigma_m == f.cfg.noise_m and first.v_sigma_m_s == f.cfg.speed_prior_m_s
    f.update(0.2, (1.1, 2.0, 3.0), True)
    now = f.estimate()
    assert f.update(0.15, (5.0, 5.0, 5.0), True) == now  # older than one already taken


# --- refused input and config -------------------------------------------------------------------


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (
            (math.nan, (0.0, 0.0, 0.0), True),
            "HandMotion.update: t_s must be a finite number (s), got nan",
        ),
        (
            (math.inf, (0.0, 0.0, 0.0), True),
            "HandMotion.update: t_s must be a finite number (s), got inf",
        ),
        (
            (0.0, (0.0, math.nan, 0.0), True),
            "HandMotion.update: p_cell_m must be 3 finite numbers (m), got (0.0, nan, 0.0)",
        ),
        (
            (0.0, (0.0, 0.0, -math.inf), False),
            "HandMotion.update: p_cell_m must be 3 finite numbers (m), got (0.0, 0.0, -inf)",
        ),
        (
            (0.0, (0.0, 0.0), True),
            "HandMotion.update: p_cell_m must be 3 finite numbers (m), got (0.0, 0.0)",
        ),
        ((0.0, (0.0, 0.0, 0.0), 1), "HandMotion.update: tracked must be a bool, got 1"),
    ],
)
def test_non_finite_input_is_refused_with_a_clear_error(args, message):
    f = HandMotion()
    f.update(0.0, (0.0, 0.0, 0.0), True)
    before = f.estimate()
    with pytest.raises(ValueError) as info:
        f.update(*args)
    assert str(info.value) == message
    assert f.estimate() == before  # and nothing changed


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("noise_m", 0.0, "HandMotionConfig.noise_m = 0.0: must be in (0, 1] m"),
        ("noise_m", math.nan, "HandMotionConfig.noise_m = nan: must be in (0, 1] m"),
        (
            "accel_psd_m2_s3",
            -1.0,
            "HandMotionConfig.accel_psd_m2_s3 = -1.0: must be in (0, 10000] m²/s³",
        ),
        ("gate_sigma", 0.5, "HandMotionConfig.gate_sigma = 0.5: must be in [1, 100]"),
        (
            "gate_restart_n",
            2.5,
            "HandMotionConfig.gate_restart_n = 2.5: must be an int in [1, 1000]",
        ),
        ("gate_restart_n", 0, "HandMotionConfig.gate_restart_n = 0: must be an int in [1, 1000]"),
        ("hold_s", -0.01, "HandMotionConfig.hold_s = -0.01: must be in [0, 1] s"),
        ("restart_gap_s", 0.0, "HandMotionConfig.restart_gap_s = 0.0: must be in (0, 60] s"),
        (
            "speed_prior_m_s",
            "2",
            "HandMotionConfig.speed_prior_m_s = '2': must be a number in (0, 10] m/s",
        ),
    ],
)
def test_config_is_checked_when_built(field, value, message):
    with pytest.raises(ValueError) as info:
        HandMotionConfig(**{field: value})
    assert str(info.value) == message


# --- the bench, run small -------------------------------------------------------------------------


def test_the_bench_measures_lag_and_noise_on_the_synthetic_human_and_its_replay(tmp_path, capsys):
    from cobotgear import bench_hand_motion

    fig = bench_hand_motion.run(duration_s=4.0, seed=1, workdir=tmp_path)
    for name in ("synthetic", "replay"):
        row = fig[name]
        assert row["tracked"] > 0.6 * 4.0 * RATE_HZ, row
        assert 0.0 < row["lag_ms"] <= 40.0, row
        assert row["noise_m_s_rms"] <= row["error_m_s_rms"] < 0.3, row
        assert row["still_m_s_rms"] < 2 * math.sqrt(3) * NOISE_OUT_M_S, row
        assert row["gated"] <= 2, row
    assert fig["replay"]["repeats"] > 0  # the replay's reads of one recorded sample
    bench_hand_motion.main(["--duration", "2", "--seed", "2"])
    out = capsys.readouterr().out
    assert "synthetic" in out and "replay" in out and "lag ms" in out


# --- carried to the law's inputs (common/control/apf.py, common/control/inputs.py) ----------------

MS = 1_000_000


def pose(p, seq: int, **new) -> HandPose:
    return HandPose("hand0", tuple(float(x) for x in p), None, True, "test", seq=seq, **new)


def test_an_obstacle_is_still_and_exact_unless_told_and_refuses_bad_motion():
    hand = Obstacle("hand0", (0.1, 0.2, 0.3))
    assert (hand.v_cell_m_s, hand.p_sigma_m, hand.v_sigma_m_s) == ((0.0, 0.0, 0.0), 0.0, 0.0)
    assert hand == Obstacle("hand0", (0.1, 0.2, 0.3), True, (0.0, 0.0, 0.0), 0.0, 0.0)
    moving = Obstacle("hand0", (0.1, 0.2, 0.3), v_cell_m_s=(1.0, 0.0, 0.0), v_sigma_m_s=0.1)
    assert moving.v_cell_m_s == (1.0, 0.0, 0.0) and moving.v_sigma_m_s == 0.1
    for kw, message in [
        (
            {"v_cell_m_s": (math.nan, 0.0, 0.0)},
            "Obstacle 'hand0': v_cell_m_s must be 3 finite numbers (m/s), got (nan, 0.0, 0.0)",
        ),
        (
            {"p_sigma_m": -0.01},
            "Obstacle 'hand0': p_sigma_m must be a finite number >= 0 (m), got -0.01",
        ),
        (
            {"v_sigma_m_s": math.inf},
            "Obstacle 'hand0': v_sigma_m_s must be a finite number >= 0 (m/s), got inf",
        ),
        (
            {"v_sigma_m_s": True},
            "Obstacle 'hand0': v_sigma_m_s must be a finite number >= 0 (m/s), got True",
        ),
    ]:
        with pytest.raises(ValueError) as info:
            Obstacle("hand0", (0.1, 0.2, 0.3), **kw)
        assert str(info.value) == message


def test_a_version_1_hand_moves_as_its_velocity_filter_has_it(rng):
    """The services' way: `feed` from the subscriber for every sample, `fresh_hands` on the
    loop's tick with the newest one (which the filter has already seen)."""
    plausible = HandFilter(2.0, 0.05)
    v = np.array([1.0, -0.5, 0.0])
    p0 = np.array([0.0, 0.8, 0.5])
    for k in range(100):  # 0.4 s at 250 Hz, a 2 mm tracker
        arrival = 1000 * MS + k * 4 * MS
        p = p0 + v * k * 0.004 + rng.normal(0.0, NOISE_M, 3)
        s = Stamped(pose(p, k), arrival)
        plausible.feed(s)
        hands = fresh_hands({"hand0": s}, arrival, 50 * MS, plausible)
    (hand,) = hands.obstacles
    est = plausible.motion("hand0")
    assert est is not None and est.t_s == arrival / 1e9  # fed once per sample
    assert (hand.v_cell_m_s, hand.p_sigma_m, hand.v_sigma_m_s) == (
        est.v_cell_m_s,
        est.p_sigma_m,
        est.v_sigma_m_s,
    )
    assert np.linalg.norm(np.subtract(hand.v_cell_m_s, v)) < 0.25
    assert 0.0 < hand.p_sigma_m < NOISE_M and 0.0 < hand.v_sigma_m_s < 0.2
    assert hand.p_cell_m == tuple(s.msg.p)  # the position is HandFilter's, as before


def test_a_version_2_hand_moves_as_its_sample_says_field_by_field():
    plausible = HandFilter(2.0, 0.05)
    for k in range(20):
        plausible.update("hand0", (0.01 * k, 0.8, 0.5), True, 1000 * MS + k * 4 * MS)
    est = plausible.motion("hand0")
    assert est is not None
    now = 1000 * MS + 19 * 4 * MS
    full = pose((0.19, 0.8, 0.5), 19, v=(0.3, 0.0, 0.1), p_sigma_m=0.004, v_sigma_m_s=0.2)
    only_v = pose((0.19, 0.8, 0.5), 19, v=(0.3, 0.0, 0.1))
    for filt in (plausible, None):
        (hand,) = fresh_hands({"hand0": Stamped(full, now)}, now, 50 * MS, filt).obstacles
        assert (hand.v_cell_m_s, hand.p_sigma_m, hand.v_sigma_m_s) == ((0.3, 0.0, 0.1), 0.004, 0.2)
    (hand,) = fresh_hands({"hand0": Stamped(only_v, now)}, now, 50 * MS, plausible).obstacles
    assert hand.v_cell_m_s == (0.3, 0.0, 0.1)
    assert (hand.p_sigma_m, hand.v_sigma_m_s) == (est.p_sigma_m, est.v_sigma_m_s)
    # without a filter, what the sample does not say is the Obstacle's default
    (hand,) = fresh_hands({"hand0": Stamped(only_v, now)}, now, 50 * MS).obstacles
    assert (hand.v_cell_m_s, hand.p_sigma_m, hand.v_sigma_m_s) == ((0.3, 0.0, 0.1), 0.0, 0.0)
    v1 = pose((0.19, 0.8, 0.5), 19)
    assert obstacle_motion(v1, None) == ((0.0, 0.0, 0.0), 0.0, 0.0)


def test_a_glitch_the_hand_filter_catches_reaches_the_velocity_filter_as_unseen():
    plausible = HandFilter(2.0, 0.05)
    for k in range(50):
        plausible.update("hand0", (0.004 * k, 0.8, 0.5), True, k * 4 * MS)  # 1 m/s along x
    before = plausible.motion("hand0")
    assert before is not None and abs(before.v_cell_m_s[0] - 1.0) < 0.05
    moved, tracked = plausible.update("hand0", (3.0, 0.8, 0.5), True, 50 * 4 * MS)  # 3 m off
    assert tracked is False and moved[0] < 0.21 and plausible.glitches == {"hand0": 1}
    after = plausible.motion("hand0")
    assert after is not None and after.v_cell_m_s == before.v_cell_m_s  # predicted only
    assert after.unseen_s == pytest.approx(0.004) and after.p_sigma_m > before.p_sigma_m
