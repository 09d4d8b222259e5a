"""The safety campaign: its files, its determinism, its metrics on scenarios whose answer is
known by construction, the staleness rule in the lock-step cell, the replay's recording.

Real MuJoCo and the real control core throughout; a small campaign runs in a pool of two
processes.
"""

import json
import math

import numpy as np
import pytest

from cobotgear import cli
from cobotgear.campaign import stats
from cobotgear.campaign.families import FAMILIES, family_of, indices, scenario
from cobotgear.campaign.metrics import ROBOT_CAUSED_M_S, reduced_mass_kg, scenario_metrics
from cobotgear.campaign.replay import replay
from cobotgear.campaign.run import arm_model, run_rows, run_scenario
from cobotgear.campaign.sweep import judge
from cobotgear.experiments.runner import TrackedHand, Tracker, Tracking, run
from common.config import ControlConfig
from common.control.vec3 import add, scale, sub, unit
from common.human import Keyframe, KeyframeHand, Push, WorkingHand
from common.presets import (
    CAL_END,
    CAL_HAND,
    CAL_START,
    FOREARM_HAND_FAR,
    FOREARM_HAND_NEAR,
    FOREARM_Q,
    FOREARM_TCP,
    Scenario,
)
from common.task import Task, Waypoint
from services.supervisor.service import SupervisorConfig
from services.tracker.service import TrackerConfig
from services.tracker.sources import Observation, Predictor
from tests.support.telemetry import read_rrd

METHODS = ("whole_arm", "paper")
SEED = 3


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    """Ten scenarios of each of two methods through the command line, two workers."""
    out = tmp_path_factory.mktemp("campaign")
    argv = ["campaign", "--n", "10", "--seed", str(SEED), "--method", ",".join(METHODS)]
    assert cli.main([*argv, "--out", str(out), "--workers", "2", "--no-progress"]) == 0
    return out


def _rows(out):
    return [json.loads(line) for line in (out / "scenarios.jsonl").read_text().splitlines()]


def test_a_small_campaign_writes_every_metric_of_every_scenario_and_its_summary(campaign):
    rows = _rows(campaign)
    assert [(r["method"], r["index"]) for r in rows] == [(m, i) for m in METHODS for i in range(10)]
    assert {r["family"] for r in rows} == set(FAMILIES[:10])
    summary = json.loads((campaign / "summary.json").read_text())
    assert summary["default_method"] == ControlConfig().method
    assert set(summary["robot_caused_contacts"]) == set(METHODS)
    for method in METHODS:
        mine = [r for r in rows if r["method"] == method]
        s = summary["methods"][method]
        assert summary["robot_caused_contacts"][method] == sum(
            r["robot_caused_contacts"] for r in mine
        )
        assert s["all"]["n"] == 10 and sum(g["n"] for g in s["families"].values()) == 10
        completed = s["all"]["completed"]
        assert completed["k"] == sum(r["completed"] for r in mine)
        lo, hi = completed["ci95"]
        assert 0.0 <= lo <= completed["value"] <= hi <= 1.0
        p1 = s["all"]["min_separation_m"]["p1"]
        assert p1["value"] == pytest.approx(np.percentile([r["min_separation_m"] for r in mine], 1))
        assert len(s["worst"]["by_min_separation"]) == 5
        worst = s["worst"]["by_min_separation"][0]
        assert worst["min_separation_m"] == min(r["min_separation_m"] for r in mine)
    for r in rows:
        modes = sum(r["time_in_mode_s"].values())
        assert modes == pytest.approx(r["simulated_s"], abs=1e-6)
        assert r["alone_completed"] and r["contacts"] >= r["robot_caused_contacts"]
        assert r["max_accel_ratio"] <= 1.0 + 1e-9  # every command within its limits
    prov = summary["provenance"]
    assert len(prov["commit"]) == 40 and isinstance(prov["dirty"], bool)
    assert prov["command"].startswith("cobotgear") and prov["machine"]["cores"] >= 1
    md = (campaign / "summary.md").read_text()
    assert all(f"`{m}`" in md for m in METHODS) and "min separation p1" in md


def test_the_same_seed_gives_the_same_scenarios_and_results_in_any_order_and_pool(campaign):
    """Rerun in this process, one worker, in reverse order: every row as the pool wrote it."""
    rows = {(r["method"], r["index"]): r for r in _rows(campaign)}
    again = run_rows([(SEED, i, m) for i in (7, 3, 0) for m in reversed(METHODS)], 1)
    for r in again:
        assert json.loads(json.dumps(r)) == rows[(r["method"], r["index"])]
    a, b = scenario(SEED, 5, "paper"), scenario(SEED, 5, "whole_arm")
    assert a.params == b.params and a.scenario.task == b.scenario.task  # the method draws nothing
    assert scenario(SEED + 1, 5, "paper").params != a.params


def test_families_cycle_over_the_indices_and_a_filter_only_picks_indices():
    assert [family_of(i) for i in range(len(FAMILIES))] == list(FAMILIES)
    picked = indices(3, ("push", "reach"))
    assert [family_of(i) for i in picked] == ["reach", "push", "reach"]
    with pytest.raises(ValueError, match="unknown families"):
        indices(1, ("nonsense",))


def test_every_family_draws_its_task_in_the_workspace_tool_down():
    for i in range(len(FAMILIES)):
        cs = scenario(11, i, "whole_arm", arm_model())
        wps = cs.scenario.task.waypoints
        assert 2 <= len(wps) <= 3
        for p in [cs.scenario.start_p_cell_m, *(w.p_cell_m for w in wps)]:
            assert p[2] > 0.15 and math.hypot(p[0], p[1]) < 1.0
        assert 1 <= len(cs.tracking.hands) <= 2


# --- the metrics on scenarios whose answer is known -----------------------------------------


def _hold_forearm(hand):
    """The arm holding its TCP still (the forearm case's pose), a hand `hand` coming at it: the
    still-hands law, which holds the arm as a hand comes (`whole_arm_v` backs it off)."""
    hold = Task("hold", (Waypoint(FOREARM_TCP, 30.0, label="hold"),))
    control = ControlConfig(method="whole_arm")
    scn = Scenario("still arm", hold, control, FOREARM_TCP, None, 5.0, {}, FOREARM_Q)
    model = arm_model()
    tracking = Tracking((TrackedHand(lambda: hand),))
    return scenario_metrics(
        run(scn, tracking=tracking, model=model), run(scn, tracking=Tracking(()), model=model)
    )


def test_a_hand_pushed_into_a_still_arm_is_a_contact_the_robot_did_not_cause():
    normal = unit(sub(FOREARM_HAND_FAR, FOREARM_HAND_NEAR))
    inside = add(FOREARM_HAND_NEAR, scale(-0.075, normal))  # 2 cm into the forearm's hull
    hand = KeyframeHand(
        (
            Keyframe(0.0, FOREARM_HAND_FAR),
            Keyframe(0.5, FOREARM_HAND_FAR),
            Keyframe(3.0, inside),
            Keyframe(4.0, inside),
        )
    )
    m = _hold_forearm(hand)
    assert m["contacts"] == 1 and m["robot_caused_contacts"] == 0
    (c,) = m["contact_list"]
    assert c["links"] == ["forearm_link"] and c["robot_speed_m_s"] <= ROBOT_CAUSED_M_S
    assert c["closing_speed_m_s"] > 0.02  # the hand closed on the arm
    assert c["energy_j"] == pytest.approx(
        0.5 * reduced_mass_kg(c["m_robot_kg"]) * c["closing_speed_m_s"] ** 2
    )
    assert m["min_separation_m"] == pytest.approx(-c["max_depth_m"])


def _blind_run(still_hand):
    """The calibration path with a hand on it that the tracker never publishes."""
    task = Task("line", (Waypoint(CAL_END, label="end"),))
    scn = Scenario("blind", task, ControlConfig(), CAL_START, None, 8.0)
    model = arm_model()
    unseen = TrackedHand(lambda: still_hand, dropouts=((0.0, 100.0),))
    human = run(scn, tracking=Tracking((unseen,)), model=model)
    alone = run(scn, tracking=Tracking(()), model=model)
    return human, alone


def test_the_arm_driven_into_a_still_hand_is_a_robot_caused_contact():
    human, alone = _blind_run(KeyframeHand.trips(CAL_HAND, (), 1.0))
    assert set(human.trace.mode) == {"position"}  # a hand never seen is no fault
    m = scenario_metrics(human, alone)
    assert m["contacts"] == 1 and m["robot_caused_contacts"] == 1
    (c,) = m["contact_list"]
    # the wrist, at the TCP's speed limit
    assert c["robot_caused"] and not c["compliant"]
    assert 0.15 < c["robot_speed_m_s"] <= 0.2 + 1e-3
    assert c["robot_speed_m_s"] == pytest.approx(c["closing_speed_m_s"])  # the hand is still
    assert m["max_robot_caused_speed_m_s"] == c["robot_speed_m_s"]
    assert 1.0 < c["m_robot_kg"] < 50.0 and c["energy_j"] > 0.0
    assert m["min_separation_m"] == pytest.approx(-c["max_depth_m"])


def test_no_hand_means_no_contact_and_no_overhead():
    _, alone = _blind_run(KeyframeHand.trips(CAL_HAND, (), 1.0))
    m = scenario_metrics(alone, alone)
    assert m["contacts"] == 0 and m["robot_caused_contacts"] == 0 and m["contact_list"] == []
    assert m["completed"] and m["overhead_s"] == 0.0 and m["stalls"] == 0
    assert m["min_separation_m"] == 1.0  # no hand within the ground truth's horizon
    assert m["time_in_mode_s"]["position"] == pytest.approx(m["task_time_s"])


def test_a_hand_held_in_front_of_a_stopped_arm_for_long_is_a_stall():
    """stop_at_dat brakes while a hand is within dAT: a hand on the path for 6 s is a stall."""
    task = Task("line", (Waypoint(CAL_END, label="end"),))
    cfg = ControlConfig.of(method="stop_at_dat")
    scn = Scenario("blocked", task, cfg, CAL_START, None, 15.0)
    blocker = KeyframeHand.trips((0.0, 1.4, 0.7), [(0.0, CAL_HAND, 6.0)], 1.0)
    model = arm_model()
    human = run(scn, tracking=Tracking((TrackedHand(lambda: blocker),)), model=model)
    m = scenario_metrics(human, run(scn, tracking=Tracking(()), model=model))
    assert m["stalls"] == 1 and m["longest_no_progress_s"] >= 5.0
    assert m["completed"] and m["overhead_s"] > 5.0


# --- the staleness rule, as the services apply it -------------------------------------------


def _silent_run(**loss):
    task = Task("line", (Waypoint(CAL_END, label="end"),))
    scn = Scenario("silent", task, ControlConfig(), CAL_START, None, 2.0)
    far = KeyframeHand.trips((0.0, 1.5, 0.7), (), 1.0)
    return run(scn, tracking=Tracking((TrackedHand(lambda: far, **loss),)), model=arm_model())


def test_a_hand_gone_silent_stops_the_arm_until_it_has_been_heard_live_again():
    tr = _silent_run(dropouts=((1.0, 1.2),)).trace
    stopped = [t for t, m in zip(tr.t_s, tr.mode) if m == "protective_stop"]
    fresh = SupervisorConfig().freshness
    last_sample = 0.996  # 250 Hz: the last sample before the dropout
    assert stopped[0] == pytest.approx(last_sample + fresh.hand_stale_s + 0.002, abs=1e-9)
    # back at 1.2 s, live once heard for resume_hold_s
    assert stopped[-1] == pytest.approx(1.2 + SupervisorConfig().resume_hold_s - 0.002, abs=1e-9)
    assert {f for f, m in zip(tr.fault, tr.mode) if m == "protective_stop"} == {"silent_hand"}
    k = tr.t_s.index(stopped[-1])
    assert not any(tr.dq_cmd[k]) and any(tr.dq_cmd[k + 50])  # braked to zero, then driven again


def test_an_occlusion_within_the_trackers_prediction_is_no_fault_and_a_longer_one_is():
    short = _silent_run(occlusions=((1.0, 1.2),)).trace
    assert "protective_stop" not in short.mode
    assert not all(s[0][2] for s in short.seen if s)  # the prediction is published untracked
    long = _silent_run(occlusions=((1.0, 1.4),)).trace
    stopped = [t for t, m in zip(long.t_s, long.mode) if m == "protective_stop"]
    # the last prediction 0.2 s after the last sighting (0.996 s), silent 50 ms after it
    last = 0.996 + TrackerConfig().max_prediction_s
    assert stopped[0] == pytest.approx(last + SupervisorConfig().freshness.hand_stale_s + 0.002)


def test_a_free_drive_latched_by_a_gripping_hand_holds_through_its_silence():
    task = Task("hold", (Waypoint(FOREARM_TCP, 30.0, label="hold"),))
    scn = Scenario("grip", task, ControlConfig(), FOREARM_TCP, None, 4.0, {}, FOREARM_Q)
    rest = (FOREARM_TCP[0], FOREARM_TCP[1] + 0.5, FOREARM_TCP[2])
    push = Push(0.3, (0.0, -0.05, 0.0), 2.0, 0.8, 0.06)
    hand = TrackedHand(
        lambda: WorkingHand(KeyframeHand.trips(rest, [], 0.5), [push], 0.002),
        dropouts=((1.5, 2.0),),
    )
    tr = run(scn, tracking=Tracking((hand,)), model=arm_model()).trace
    during = [m for t, m in zip(tr.t_s, tr.mode) if 1.6 <= t < 2.0]
    assert set(during) == {"freedrive"}
    assert any(f == "silent_hand" for t, f in zip(tr.t_s, tr.fault) if 1.6 <= t < 2.0)


def test_the_lock_step_tracker_publishes_what_the_trackers_predictor_does(rng):
    """Sightings with gaps of every length, the Predictor fed every one against the Tracker."""
    limit = TrackerConfig().max_prediction_s
    ours, theirs = Tracker(limit), Predictor(limit)
    p = np.zeros(3)
    seen = True
    for k in range(3000):
        t = 0.004 * k
        if rng.uniform() < 0.03:
            seen = not seen
        p = p + rng.normal(0.0, 0.003, size=3)
        obs = Observation(tuple(p.tolist())) if seen else None
        expected = theirs.update(t, obs)
        got = ours.publish(t, obs)
        assert got == (None if expected is None else (expected.p_cell_m, expected.tracked))


def test_the_lock_step_cell_runs_the_services_defaults():
    t = Tracking()
    assert t.rate_hz == TrackerConfig().rate_hz
    assert t.max_prediction_s == TrackerConfig().max_prediction_s
    s = SupervisorConfig()
    assert (t.resume_hold_s, t.catch_up_tol_s) == (s.resume_hold_s, s.catch_up_tol_s)
    assert t.freshness == s.freshness


# --- the replay, the intervals, the claims ----------------------------------------------------


def test_the_replay_writes_a_readable_recording_and_a_figure(tmp_path):
    row = replay(SEED, 2, "whole_arm", tmp_path)
    assert row == {**run_scenario(SEED, 2, "whole_arm"), "rrd": row["rrd"], "png": row["png"]}
    temporal, static = read_rrd(tmp_path / "reach-3-2-whole_arm.rrd")
    for entity in ("/cell/robot0/tcp", "/cell/hand0", "/cell/truth/hand0", "/plots/robot0/mode"):
        assert any(e.startswith(entity) for e in temporal), (entity, sorted(temporal)[:20])
    assert any(e.endswith("/mesh") for e in static)
    assert (tmp_path / "reach-3-2-whole_arm.png").stat().st_size > 20_000


def test_the_intervals_are_the_named_ones():
    w = stats.wilson(0, 20)
    assert w["value"] == 0.0 and w["ci95"][0] == 0.0 and w["ci95"][1] == pytest.approx(0.1611, 1e-3)
    w = stats.wilson(5, 10)
    assert w["ci95"] == pytest.approx([0.2366, 0.7634], abs=1e-4)
    m = stats.mean_t([1.0, 2.0, 3.0, 4.0])
    assert m["mean"] == 2.5 and m["ci95"] == pytest.approx([0.4457, 4.5543], abs=1e-4)
    xs = list(range(1, 201))
    q = stats.quantile(xs, 0.5)
    assert q["value"] == 100.5 and q["exact"] and q["ci95"][0] < 100.5 < q["ci95"][1]
    assert not stats.quantile(xs[:50], 0.01)["exact"]  # x(0) does not exist: the minimum


def test_each_claim_is_judged_by_its_rule():
    def r(sep, path=0.6, collisions=0, completed=True):
        return {
            "min_hand_robot_distance_m": sep,
            "path_length_m": path,
            "collisions": collisions,
            "completed": completed,
        }

    runs = {
        "theta/35": r(0.030),
        "theta/50": r(0.031),
        "dat/0.1": r(0.005),
        "dat/0.2": r(0.033, 0.673),
        "dat/0.3": r(0.034, 0.673),
        "triangle/hand": r(0.01),
        "pickplace/human": r(-0.02, collisions=0),
    }
    j = judge(runs)
    assert j["theta"]["holds"] and j["dat_small"]["holds"]
    assert not j["dat_path"]["holds"] and j["tasks"]["holds"]
    runs["pickplace/human"] = r(-0.02, collisions=1)
    runs["dat/0.3"] = r(0.034, 0.70)
    j = judge(runs)
    assert j["dat_path"]["holds"] and not j["tasks"]["holds"]


def test_bad_campaign_arguments_are_one_line_and_status_2(capsys, tmp_path):
    for argv, text in (
        (["--n", "0"], "--n 0"),
        (["--method", "nope"], "--method nope"),
        (["--family", "nope"], "--family nope"),
        (["--replay", "3"], "--replay '3'"),
        (["--replay", "3:1", "--method", "whole_arm,paper"], "one --method"),
    ):
        assert cli.main(["campaign", *argv, "--out", str(tmp_path)]) == 2
        assert text in capsys.readouterr().err
