"""The whole cell as real processes: `cobotgear up` in a subprocess, driven over the wire.

Depth 3 of STYLE.md §6. Each class starts one cell (`--tracker none`: this test is the tracker)
and serves its checks from one Zenoh client session on the launcher's loopback endpoint. Hands
are published at 200 Hz by a process of their own, as a tracker's would be; what is asserted is
what the cell publishes (Mode, JointVelocityCommand, RobotState, Goal, the sim's
GroundTruthReport), what it logs, and how its processes end. Times are this host's monotonic
clock at put and at arrival (tests/support/cell_client.py).

On this two-core machine the cell's own 50 ms staleness checks fire now and then on nothing but
scheduling delays (a protective stop naming a hand or a robot state some 50–65 ms old, more
often with two robots). Such a stop is the cell working as designed, so the checks below allow
one wherever it does not touch what they are about.
"""

from __future__ import annotations

import ast
import json
import math
import re
import time
from collections import Counter

import pytest

from common import keys
from common.config import ControlConfig
from common.presets import TRI_A, TRI_B, TRI_C
from tests.support.cell_client import CellProcess, Client, Hands
from tests.support.net import free_endpoint

# The services run with the default control parameters: the launcher gives them no cell file.
CFG = ControlConfig()
AVOIDING = ("avoid", "avoid_imminent")
ZERO6 = (0.0,) * 6
S = 1_000_000_000  # ns per s

# The issue: a hand silent for more than 50 ms gives protective stop within 100 ms. The end-to-end
# figure measured here also holds two extra hops through the launcher's hub (test → supervisor,
# supervisor → test) and the scheduling of the test's hand publisher and subscriber, on two slow
# cores shared with the cell's 5–7 Python processes; on this machine a process can lose the CPU
# for tens of ms (the publisher's own longest gap between samples reached 30–90 ms). So the
# end-to-end bound gets 100 ms of slack; the supervisor's own measure of the silence at its
# decision (the Mode's reason) is held to the 100 ms.
PROTECTIVE_STOP_BOUND_S = 0.100
PROTECTIVE_STOP_SLACK_S = 0.100
STILL_RAD_S = 0.02  # |dq| of a stopped arm


def _mid(p0, p1, dz=0.0):
    """The midpoint of p0 and p1, raised by dz."""
    x, y, z = ((a + b) / 2 for a, b in zip(p0, p1))
    return (x, y, z + dz)


def _plus(p, d):
    return tuple(a + b for a, b in zip(p, d))


def _off_line_m(p, y_line, z_line):
    """Distance of `p` from the line y = y_line, z = z_line (a segment along x)."""
    return math.hypot(p[1] - y_line, p[2] - z_line)


def _contacts_while_driven(client, window):
    """(hand, robot, link, depth) of every contact reported in `window` (ns) while the robot
    touched was not in free-drive (its latest Mode before the report)."""
    bad = []
    for t, g in client.ground_truth.between(*window):
        for hand, robot, link, depth in g.contacts:
            before = client.modes[robot].between(0, t)
            if not before or before[-1][1].mode != "freedrive":
                bad.append((hand, robot, link, depth, before[-1][1].mode if before else None))
    return bad


def _min_distance(client, window):
    ds = [d for _, g in client.ground_truth.between(*window) for d in g.min_distance_m]
    return min(ds) if ds else math.inf


def _assert_clean_exit(cell, services):
    rc = cell.stop()
    assert rc == 0, f"launcher exit {rc}:\n{cell.output()}\n{cell.logs_tail()}"
    summary = json.loads((cell.out_dir / "summary.json").read_text())
    assert set(summary["exit_codes"]) == set(services), summary
    assert all(code == 0 for code in summary["exit_codes"].values()), summary
    assert "every service exited 0" in cell.output()
    assert cell.services_running() == [], "services outlived the launcher"
    return summary


@pytest.fixture(scope="class")
def rig(request, tmp_path_factory):
    """A running cell and a client on it: (cell, client). Torn down even if a test fails."""
    robots, hands, task, *extra = request.param
    endpoint = free_endpoint()
    publisher = Hands(endpoint, keys.DEFAULT_CELL, hands)  # starts with the cell, not after
    cell = client = None
    try:
        cell = CellProcess(
            tmp_path_factory.mktemp("cell"),
            "--robots",
            str(len(robots)),
            "--hands",
            str(len(hands)),
            "--task",
            task,
            *(extra[0] if extra else ()),
            endpoint=endpoint,
        )
        client = Client(cell, robots, publisher)
        for r in robots:  # the client hears every robot before any test runs
            client.states[r].wait_for(lambda _s: True, 30.0, what="RobotState")
        yield cell, client
    finally:
        if cell is not None:
            cell.stop()
        if client is not None:
            client.close()
        else:
            publisher.close()


# The idle cell is for the tree's free-drive latch and the bad-sample counts, not for freshness
# (TestTriangleRobot holds the default limits): on a slow CI run every one of the free-drive
# test's three attempts met a stop for a state 58-76 ms old, so it allows what TWO_BY_THREE does.
ONE_IDLE = (
    ("robot0",),
    ("hand0",),
    "idle",
    ("--hand-stale", "0.2", "--state-stale", "0.2"),
)
ONE_TRIANGLE = (("robot0",), ("hand0",), "triangle")
# Nine processes and this test's own three-hand publisher on two cores: the publisher's gaps
# reach 120 ms and states 60 ms (133 ms in one slow CI run, when neither robot reached its goal
# within 60 s for the stops), each a protective stop at the default limits. This cell is for
# avoidance and the task (TestTriangleRobot holds the default limits), so it allows more: and
# a stall of the whole machine over 1 s (four services silent at once, seen once in CI) is
# reported, not a failed run.
TWO_BY_THREE = (
    ("robot0", "robot1"),
    ("hand0", "hand1", "hand2"),
    "triangle",
    ("--hand-stale", "0.2", "--state-stale", "0.2", "--hung-fail", "3"),
)
R, H = "robot0", "hand0"
BEYOND_C = (0.0, 2.0, 0.45)  # a hand 1 m beyond TRI_C: seen, and out of every zone


def _leaving_a(c, robot, base_x=0.0, ahead_of_mid_m=0.2, timeout_s=60.0):
    """Wait until `robot`'s TCP is on its A → B leg (the only one along −x near A), at least
    `ahead_of_mid_m` before the leg's midpoint."""
    return c.states[robot].wait_for(
        lambda s: (
            s.tcp_p[0] - base_x > ahead_of_mid_m
            and s.tcp_v[0] < -0.02
            and _off_line_m(s.tcp_p, TRI_A[1], TRI_A[2]) < 0.01
        ),
        timeout_s,
        time.monotonic_ns(),
        f"{robot} leaving A for B",
    )


@pytest.mark.parametrize("rig", [ONE_IDLE], indirect=True)
class TestIdleRobot:
    """`--task idle`: the robot holds its start pose (TRI_A, tool down)."""

    def test_hand_within_dact_gives_freedrive_held_until_beyond_ddct(self, rig):
        _cell, c = rig

        def below(d):  # straight below the tool: the nearest point of the arm is the TCP
            x, y, z = c.states[R].last()[1].tcp_p
            return (x, y, z - d)

        t = c.hands.place(H, _plus(c.states[R].last()[1].tcp_p, (0.0, 0.8, 0.0)))
        c.modes[R].wait_for(
            lambda m: m.mode == "position" and m.hand == H and m.d_ro > CFG.tree.d_dct_m,
            10.0,
            t,
            "position with the hand far",
        )

        # A protective stop on stale data (see the module's docstring) is reported as such even
        # in free-drive (the latch survives it), so an attempt in which one happened says nothing
        # about "free-drive for a whole second": it is made again.
        for attempt in range(3):
            # closer than dACT: free-drive, commanded as such with zero joint velocity
            t = c.hands.place(H, below(0.05))
            # (after a stop the latch survives: the first free-drive seen may still be the
            # previous attempt's, with the hand at 0.15 m, so wait for this placement's)
            _, m = c.modes[R].wait_for(
                lambda m: (
                    m.mode == "freedrive" and m.d_ro is not None and m.d_ro < CFG.tree.d_act_m
                ),
                5.0,
                t,
                "freedrive",
            )
            assert m.hand == H, m
            t_cmd, _ = c.commands[R].wait_for(lambda m: m.mode == "freedrive", 5.0, t)
            c.commands[R].wait_until(t_cmd + S // 2)
            cmds = [m for _, m in c.commands[R].between(t_cmd, t_cmd + S // 2)]
            assert cmds and all(m.dq == ZERO6 for m in cmds), cmds[-3:]

            # between dACT and dDCT: still free-drive (the latch), for a whole second
            t = c.hands.place(H, below(0.15))
            c.modes[R].wait_until(t + S)
            modes = [m for _, m in c.modes[R].between(t, t + S)]
            if "protective_stop" not in {m.mode for m in modes}:
                break
            print(
                f"\nfree-drive attempt {attempt}: a protective stop intervened: "
                f"{[m.reason for m in modes if m.mode == 'protective_stop'][:1]}"
            )
        assert modes and all(m.mode == "freedrive" for m in modes), Counter(m.mode for m in modes)
        # (a latched free-drive holds through a late hand sample on a loaded host, reported
        # with no distance: only the distances reported are checked, and most must be; and from
        # 250 ms on: the hand jumped 10 cm in one sample, which the velocity filter takes for a
        # motion away for ~0.1 s, and the law measures a hand where it will be after the
        # latency, so the distances just after the jump lie beyond dDCT)
        reported = [m.d_ro for _, m in c.modes[R].between(t + S // 4, t + S)]
        settled = [d for d in reported if d is not None]
        assert len(settled) >= len(reported) // 2, reported[-3:]
        assert all(CFG.tree.d_act_m < d <= CFG.tree.d_dct_m for d in settled), settled[-3:]
        cmds = [m for _, m in c.commands[R].between(t, t + S)]
        assert cmds and all(m.dq == ZERO6 for m in cmds)

        # beyond dDCT: position control again
        t = c.hands.place(H, below(0.30))
        _, m = c.modes[R].wait_for(
            lambda m: m.mode not in ("freedrive", "protective_stop"), 5.0, t, "end of freedrive"
        )
        assert m.mode == "position" and m.d_ro > CFG.tree.d_dct_m, m
        c.commands[R].wait_for(lambda m: m.mode == "position", 5.0, t)

    def test_bad_samples_are_counted_and_ignored(self, rig):
        cell, c = rig
        tcp = c.states[R].last()[1].tcp_p
        far = (tcp[0], tcp[1] + 0.8, tcp[2])
        near = (tcp[0], tcp[1], tcp[2] - 0.05)  # inside dACT: if taken, free-drive
        t = c.hands.place(H, far)
        c.modes[R].wait_for(lambda m: m.mode == "position" and m.d_ro > 0.5, 10.0, t)
        c.modes[R].wait_until(t + S // 5)  # some 40 good samples: room for an old seq
        assert c.hands.seq(H) > 20

        n = 5
        t0 = time.monotonic_ns()
        for _ in range(n):
            for fields in (
                {"p": [math.nan, near[1], near[2]]},  # non_finite
                {"schema": "cobotgear.HandPose/3", "p": list(near)},  # wrong_version
                {"seq": c.hands.seq(H) - 10, "p": list(near)},
            ):  # old_seq
                t_put = c.hands.put_raw(H, **fields)
                c.modes[R].wait_until(t_put + 10_000_000)  # the supervisor ticked on it
        t1 = time.monotonic_ns() + S // 5
        c.modes[R].wait_until(t1)

        # Nothing the cell did saw the near position: no mode but position (or a stop on stale
        # data, which is not the hand's doing), and never the hand near.
        modes = [m for _, m in c.modes[R].between(t0, t1)]
        assert modes and {m.mode for m in modes} <= {"position", "protective_stop"}, Counter(
            m.mode for m in modes
        )
        assert all(m.d_ro is None or m.d_ro > 0.5 for m in modes), min(
            m.d_ro for m in modes if m.d_ro is not None
        )
        cmds = [m for _, m in c.commands[R].between(t0, t1)]
        assert cmds and {m.mode for m in cmds} <= {"position", "protective_stop"}, Counter(
            m.mode for m in cmds
        )
        assert c.states[R].between(t0, t1), "robot states stopped"
        assert cell.running(), cell.logs_tail()

        _assert_clean_exit(cell, {"sim-sim0", "robot_io-robot0", "supervisor-0", "controller-0"})
        reasons = ("non_finite", "wrong_version", "old_seq")
        for service in ("supervisor-0", "controller-0", "sim-sim0"):
            log = cell.log(service)
            for reason in reasons:
                assert f"hands: rejected ({reason})" in log, (service, reason)
        # The sim counts every rejection by reason in its last line. Its inbox is a ring of 16
        # samples drained every 2 ms step, so a stalled step may drop one unread: at most n.
        line = re.search(r"rejected hand poses (\{.*?\}|none), commands", cell.log("sim-sim0"))
        assert line, cell.log("sim-sim0")[-500:]
        counted = ast.literal_eval(line.group(1)) if line.group(1) != "none" else {}
        print(f"\nsim counted rejected hand poses: {counted} ({n} of each sent)")
        assert set(counted) == set(reasons) and all(1 <= counted[r] <= n for r in reasons), counted


@pytest.mark.parametrize("rig", [ONE_TRIANGLE], indirect=True)
class TestTriangleRobot:
    """`--task triangle`: the robot loops A → B → C from TRI_A (base frame = cell frame)."""

    def test_reaches_its_goals_with_no_hand(self, rig):
        _cell, c = rig
        t0 = c.states[R].items[0][0]
        t_done, _g = c.goals[R].wait_for(lambda g: g.index >= 3, 90.0, what="Goal index 3")
        tcps = [s.tcp_p for _, s in c.states[R].between(t0, t_done)]
        for name, p in (("B", TRI_B), ("C", TRI_C), ("A", TRI_A)):
            d = min(math.dist(p, q) for q in tcps)
            assert d < 0.02, f"TCP came no closer than {d:.3f} m to {name}"
        modes = [m for _, m in c.modes[R].between(t0, t_done)]
        assert {m.mode for m in modes} <= {"position", "protective_stop"}, Counter(
            m.mode for m in modes
        )
        stops = {m.reason for m in modes if m.mode == "protective_stop"}
        assert all(re.fullmatch(rf"no robot state yet|{R} state \d+ ms old", r) for r in stops), (
            stops
        )

    def test_hand_in_path_bends_it_in_avoidance_without_contact(self, rig):
        _cell, c = rig
        hand = _mid(TRI_A, TRI_B, dz=0.02)  # on A–B, 2 cm above the path
        y_ab, z_ab = TRI_A[1], TRI_A[2]
        _leaving_a(c, R)
        t_hand = c.hands.place(H, hand)
        t_past, _ = c.states[R].wait_for(
            lambda s: s.tcp_p[0] < hand[0] - 0.25, 40.0, t_hand, "TCP past the hand"
        )
        window = (t_hand, t_past)

        modes = [m for _, m in c.modes[R].between(*window)]
        assert any(m.mode in AVOIDING and m.hand == H for m in modes), Counter(
            m.mode for m in modes
        )
        near = [s.tcp_p for _, s in c.states[R].between(*window) if abs(s.tcp_p[0] - hand[0]) < 0.1]
        deviation = max(_off_line_m(p, y_ab, z_ab) for p in near)
        assert deviation > 0.02, f"path off the A–B line by at most {deviation:.3f} m"
        assert _contacts_while_driven(c, window) == []
        print(
            f"\nhand on A–B: path bent by {deviation * 100:.1f} cm, modes "
            f"{dict(Counter(m.mode for m in modes))}, closest surface "
            f"{_min_distance(c, window) * 100:.1f} cm"
        )
        c.hands.place(H, BEYOND_C)  # the hand leaves

    def test_silent_hand_gives_protective_stop_and_zero_velocity(self, rig):
        _cell, c = rig
        t = c.hands.place(H, BEYOND_C)
        c.modes[R].wait_for(lambda m: m.mode == "position" and m.hand == H, 10.0, t)
        c.states[R].wait_for(lambda s: math.hypot(*s.tcp_v) > 0.05, 30.0, t, "a moving TCP")

        t_last = c.hands.silence(H)
        t_stop, m = c.modes[R].wait_for(
            lambda m: m.mode == "protective_stop" and f"{H} silent" in m.reason,
            5.0,
            t_last,
            "protective stop for the silent hand",
        )
        latency_s = (t_stop - t_last) / S
        said = re.fullmatch(rf"{H} silent for (\d+) ms", m.reason)
        print(
            f"\nprotective stop {latency_s * 1e3:.1f} ms after the last hand sample "
            f"(supervisor: {m.reason!r}; publisher's longest gap before: "
            f"{c.hands.max_gap_s()[H] * 1e3:.0f} ms)"
        )
        assert said, m
        assert int(said.group(1)) / 1e3 <= PROTECTIVE_STOP_BOUND_S, m
        assert latency_s < PROTECTIVE_STOP_BOUND_S + PROTECTIVE_STOP_SLACK_S

        c.states[R].wait_until(t_stop + S)
        modes = [m.mode for _, m in c.modes[R].between(t_stop, t_stop + S)]
        assert set(modes) == {"protective_stop"}, Counter(modes)
        t_zero = t_last + int((PROTECTIVE_STOP_BOUND_S + PROTECTIVE_STOP_SLACK_S) * S)
        cmds = [m for _, m in c.commands[R].between(t_zero, t_stop + S)]
        assert cmds and all(m.dq == ZERO6 and m.mode == "protective_stop" for m in cmds)
        # the 50 states after the first half second (100 ms at 500 Hz): a stalled host can leave
        # a window of time without any
        still = [max(map(abs, s.dq)) for _, s in c.states[R].first(50, t_stop + S // 2)]
        assert max(still) < STILL_RAD_S, max(still)

    def test_sigint_ends_every_process_with_status_zero(self, rig):
        cell, c = rig
        t = c.hands.place(H, BEYOND_C)  # the hand is back: the stop clears
        c.modes[R].wait_for(lambda m: m.mode == "position", 10.0, t)
        c.commands[R].wait_for(lambda m: max(map(abs, m.dq)) > 1e-3, 30.0, t, "a moving command")
        summary = _assert_clean_exit(
            cell, {"sim-sim0", "robot_io-robot0", "supervisor-0", "controller-0"}
        )
        _, last = c.commands[R].last()
        assert last.dq == ZERO6, last
        assert summary["collisions"] == 0, summary


@pytest.mark.parametrize("rig", [TWO_BY_THREE], indirect=True)
class TestTwoRobotsThreeHands:
    """`--robots 2 --hands 3`: robot1 stands 1.6 m along x; two hands by robot0, one by robot1."""

    def test_each_robot_avoids_its_own_hands_and_keeps_to_its_task(self, rig):
        cell, c = rig
        base1_x = 1.6
        own = {"robot0": {"hand0", "hand1"}, "robot1": {"hand2"}}
        # Each robot meets its hands from outside dACT: they appear as it leaves A for B.
        _leaving_a(c, "robot0", ahead_of_mid_m=0.15)
        t0 = c.hands.place("hand0", (0.0, 0.59, 0.46))  # by robot0's A–B, 4 cm off it
        c.hands.place("hand1", (-0.22, 0.69, 0.45))  # by robot0's B, off B–C
        _leaving_a(c, "robot1", base1_x, ahead_of_mid_m=0.15)
        c.hands.place("hand2", _plus(_mid(TRI_A, TRI_B, dz=0.02), (base1_x, 0.0, 0.0)))

        def avoided(robot):
            return {m.hand for _, m in c.modes[robot].between(t0) if m.mode in AVOIDING}

        def done():
            return all(
                avoided(r) & own[r] and c.goals[r].between(t0) and c.goals[r].last()[1].index >= 1
                for r in own
            )

        deadline = time.monotonic() + 60.0
        while not done():
            if time.monotonic() > deadline:
                pytest.fail(
                    repr(
                        (
                            {
                                r: Counter((m.mode, m.hand) for _, m in c.modes[r].between(t0))
                                for r in own
                            },
                            {r: c.goals[r].last()[1].index for r in own},
                            {
                                r: Counter(
                                    m.reason.split(" at ")[0]
                                    for _, m in c.modes[r].between(t0)
                                    if m.mode == "protective_stop"
                                ).most_common(4)
                                for r in own
                            },
                        )
                    )
                )
            time.sleep(0.05)
        t1 = time.monotonic_ns()

        for r, hands in own.items():  # every hand a robot reacted to (inside dAT) is its own
            near = {
                m.hand
                for _, m in c.modes[r].between(t0, t1)
                if m.d_ro is not None and m.d_ro < CFG.tree.d_at_m
            }
            assert near <= hands, (r, near)
        assert _contacts_while_driven(c, (t0, t1)) == []
        gaps = {h: round(g * 1e3) for h, g in c.hands.max_gap_s().items()}
        print(
            f"\ntwo robots, three hands: closest surface {_min_distance(c, (t0, t1)) * 100:.1f}"
            f" cm; publisher's longest gaps {gaps} ms; modes "
            + "; ".join(
                f"{r} {dict(Counter((m.mode, m.hand) for _, m in c.modes[r].between(t0, t1)))}"
                for r in own
            )
        )
        _assert_clean_exit(
            cell, {"sim-sim0", "robot_io-robot0", "robot_io-robot1", "supervisor-0", "controller-0"}
        )


def test_the_services_stop_when_their_launcher_is_killed_outright(tmp_path):
    """SIGKILL (an OOM kill, a test run ended with pkill) gives the launcher no chance to stop
    its services: each sees its parent gone and stops itself, cleanly."""
    cell = CellProcess(tmp_path / "cell", "--task", "idle")
    try:
        services = list(cell.services)
        assert len(services) >= 4, services
        cell.proc.kill()
        cell.proc.wait()
        t0 = time.monotonic()
        while cell.services_running() and time.monotonic() - t0 < 10.0:
            time.sleep(0.05)
        left = cell.services_running()
    finally:
        cell.stop()
    assert not left, f"{len(left)} of {len(services)} services still running 10 s on"
    logs = sorted((tmp_path / "cell" / "logs").glob("*.log"))
    assert len(logs) == len(services)
    for path in logs:
        text = path.read_text()
        assert f"(pid {cell.proc.pid}) is gone: stopping" in text, (path.name, text[-500:])
        assert "shutdown took longer" not in text, (path.name, text[-500:])
