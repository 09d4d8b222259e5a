"""Driving a `cobotgear up` cell over the wire from a test: the process, the streams, the hands.

Used by tests/test_cell.py. Nothing here is faked: the cell is the real launcher in a subprocess
with its real services, and the client is a real Zenoh session in client mode on the launcher's
loopback endpoint, multicast scouting off. Every time here is this host's `time.monotonic_ns()`,
taken when a sample was put or when it arrived.
"""

from __future__ import annotations

import bisect
import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Generic, TypeVar

import msgpack

from cobotgear.helper_process import HelperProcess, client_session, serve
from common import keys
from common import messages as msg
from services.runtime.lifecycle import PARENT_ENV
from services.runtime.session import ZenohConfig, open_session
from tests.support.cells import cell_file
from tests.support.net import free_endpoint

REPO = Path(__file__).resolve().parents[2]
T = TypeVar("T")


def process_running(pid: int) -> bool:
    """True if `pid` exists and is not a zombie."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def _children(pid: int) -> list[int]:
    """Pids of the processes whose parent is `pid` (the launcher's services)."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(d.name))
    return out


class CellProcess:
    """`cobotgear up --tracker none ...` in its own session, its stdout kept line by line
    (`tables`: more tables of its cell file, e.g. `{"scheduling": {...}}`).

    The constructor returns once the launcher has printed `cell {cell} up` (every service's
    liveliness token seen), or raises with the launcher's output. `stop` sends SIGINT, as a
    Ctrl-C would, and kills what is left after the timeout.
    """

    def __init__(
        self,
        out_dir: Path,
        *up_args: str,
        endpoint: str | None = None,
        cell: str = keys.DEFAULT_CELL,
        ready_timeout_s: float = 90.0,
        tables: dict | None = None,
    ) -> None:
        self.endpoint = endpoint or free_endpoint()
        self.out_dir = out_dir
        self.cell = cell
        self.lines: list[str] = []
        self.returncode: int | None = None
        out_dir.mkdir(parents=True, exist_ok=True)
        cell_path = cell_file(out_dir / "in.toml", cell=cell, **(tables or {}))
        argv = [
            sys.executable,
            "-m",
            "cobotgear.cli",
            "up",
            "--cell",
            str(cell_path),
            "--tracker",
            "none",
            "--listen",
            self.endpoint,
            "--out",
            str(out_dir),
            *up_args,
        ]
        self.proc = subprocess.Popen(
            argv,
            cwd=REPO,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            start_new_session=True,
            # a test run killed outright takes its cell with it (services.runtime.lifecycle)
            env={**os.environ, "PYTHONUNBUFFERED": "1", PARENT_ENV: str(os.getpid())},
        )
        self._up = threading.Event()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        deadline = time.monotonic() + ready_timeout_s
        while not self._up.wait(0.2):
            if self.proc.poll() is not None or time.monotonic() > deadline:
                self.stop(timeout_s=20.0)
                raise RuntimeError(
                    f"cell did not come up within {ready_timeout_s:g} s "
                    f"(launcher exit {self.returncode}):\n{self.output()}\n"
                    f"{self.logs_tail()}"
                )
        # The launcher's children are the services: remembered to check that they end, and to
        # kill them by pid should the launcher itself fail to stop them.
        self.services = _children(self.proc.pid)

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))
            if line.startswith(f"cell {self.cell} up"):
                self._up.set()

    def output(self) -> str:
        return "\n".join(self.lines)

    def running(self) -> bool:
        """The launcher and every service it started are still running."""
        return self.proc.poll() is None and all(process_running(p) for p in self.services)

    def services_running(self) -> list[int]:
        return [p for p in getattr(self, "services", []) if process_running(p)]

    def stop(self, timeout_s: float = 60.0) -> int:
        """SIGINT the launcher and wait for it; kill it and its services after `timeout_s`."""
        if self.returncode is not None:
            return self.returncode
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        try:
            rc = self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            rc = self.proc.wait()
        for pid in self.services_running():  # only after a launcher that failed to stop them
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        self._reader.join(10.0)
        self.returncode = rc
        return rc

    def log(self, name: str) -> str:
        """One service's log, e.g. `supervisor-0` (out/logs/supervisor-0.log)."""
        return (self.out_dir / "logs" / f"{name}.log").read_text()

    def logs_tail(self, n: int = 15) -> str:
        out = []
        for path in sorted((self.out_dir / "logs").glob("*.log")):
            lines = path.read_text(errors="replace").splitlines()
            out.append(f"--- {path.name} (last {n} lines)\n" + "\n".join(lines[-n:]))
        return "\n".join(out)


class Stream(Generic[T]):
    """Every sample of one key expression with its local arrival time (ns), decoded on demand.

    The subscriber callback only stamps and keeps the payload: decoding thousands of samples a
    second there would take this process's GIL and a share of the two cores the cell runs on.
    """

    def __init__(self, session, key: str, cls: type[T]) -> None:
        self.key = key
        self.cls = cls
        self.undecodable = 0
        self._raw: list[tuple[int, bytes]] = []  # appended by the subscriber thread only
        self._items: list[tuple[int, T]] = []
        self._n_seen = 0
        self._lock = threading.Lock()
        self._sub = session.declare_subscriber(key, self._on_sample)

    def _on_sample(self, sample) -> None:
        self._raw.append((time.monotonic_ns(), sample.payload.to_bytes()))

    @property
    def items(self) -> list[tuple[int, T]]:
        """Every decodable sample so far, in arrival order."""
        with self._lock:
            raw = self._raw[self._n_seen : len(self._raw)]
            for t, payload in raw:
                try:
                    self._items.append((t, msg.decode(payload, self.cls)))
                except msg.DecodeError:
                    self.undecodable += 1
            self._n_seen += len(raw)
            return self._items[:]

    def between(self, t0_ns: int, t1_ns: int | None = None) -> list[tuple[int, T]]:
        """The samples that arrived at or after `t0_ns` (and before `t1_ns`)."""
        items = self.items
        i = bisect.bisect_left(items, t0_ns, key=lambda it: it[0])
        j = len(items) if t1_ns is None else bisect.bisect_left(items, t1_ns, key=lambda it: it[0])
        return items[i:j]

    def last(self) -> tuple[int, T]:
        items = self.items
        if not items:
            raise AssertionError(f"no sample on {self.key} yet")
        return items[-1]

    def wait_for(
        self, pred: Callable[[T], bool], timeout_s: float, since_ns: int = 0, what: str = ""
    ) -> tuple[int, T]:
        """The first sample that arrived at or after `since_ns` and satisfies `pred`."""
        deadline = time.monotonic() + timeout_s
        items = self.items
        pos = start = bisect.bisect_left(items, since_ns, key=lambda it: it[0])
        while True:
            for t, m in items[pos:]:
                if t >= since_ns and pred(m):
                    return t, m
            pos = len(items)
            if time.monotonic() > deadline:
                last = items[-1][1] if items else None
                raise AssertionError(
                    f"no {what or self.cls.__name__} on {self.key} within "
                    f"{timeout_s:g} s ({len(items) - start} samples since); "
                    f"last: {last}"
                )
            time.sleep(0.005)
            items = self.items

    def first(self, n: int, since_ns: int, timeout_s: float = 10.0) -> list[tuple[int, T]]:
        """The first `n` samples that arrived at or after `since_ns`, waiting for them: a window
        of time can be empty when the host stalls, a count of samples cannot."""
        deadline = time.monotonic() + timeout_s
        while len(got := self.between(since_ns)) < n:
            if time.monotonic() > deadline:
                raise AssertionError(f"{len(got)} of {n} samples on {self.key} in {timeout_s:g} s")
            time.sleep(0.005)
        return got[:n]

    def wait_until(self, t_ns: int, timeout_s: float = 10.0) -> None:
        """Wait for a sample arriving at or after `t_ns`: every sample before it is in."""
        self.wait_for(lambda _m: True, timeout_s, since_ns=t_ns, what="sample")

    def undeclare(self) -> None:
        self._sub.undeclare()


# --- the hands: a publisher process of their own ---------------------------------------------


def _publish_hands(
    endpoint: str, cell: str, hands: Sequence[str], rate_hz: float, source: str
) -> None:
    """The hand publisher's process (cobotgear.helper_process): each placed hand is put every
    1/rate_hz s. Requests: place (hand, p), silence (hand), raw (hand, fields), seq (hand), gaps.
    """
    with client_session(endpoint, timeout_s=120.0) as session:  # started with the cell
        pubs = {h: session.declare_publisher(keys.hand_pose(cell, h), express=True) for h in hands}
        where: dict[str, list[float] | None] = {h: None for h in hands}
        seq = {h: 0 for h in hands}
        last_put = {h: 0 for h in hands}
        max_gap = {h: 0 for h in hands}
        where_since = {h: 0 for h in hands}  # when the hand was last placed after a silence

        def put(h: str, payload: bytes) -> int:
            pubs[h].put(payload)
            return time.monotonic_ns()

        def put_pose(h: str) -> None:
            seq[h] += 1
            now = put(
                h,
                msg.encode(
                    msg.HandPose(
                        h, tuple(where[h]), None, True, source, seq=seq[h], t_ns=time.time_ns()
                    )
                ),
            )
            if where_since[h] < last_put[h]:  # not the first sample since `place`
                max_gap[h] = max(max_gap[h], now - last_put[h])
            last_put[h] = now

        def tick() -> None:
            for h in hands:
                if where[h] is not None:
                    put_pose(h)

        def handle(req: dict) -> dict:
            op, h = req["op"], req.get("hand")
            if op == "place":
                if where[h] is None:
                    where_since[h] = time.monotonic_ns()
                where[h] = [float(x) for x in req["p"]]
                put_pose(h)
                return {"t_ns": last_put[h]}
            if op == "silence":
                where[h] = None
                return {"t_ns": last_put[h]}
            if op == "raw":
                fields = req["fields"]
                if "seq" not in fields:
                    seq[h] += 1
                m = {
                    "schema": "cobotgear.HandPose/1",  # the fields below are version 1's
                    "hand": h,
                    "p": where[h] or [0.0] * 3,
                    "q": None,
                    "tracked": True,
                    "source": source,
                    "seq": seq[h],
                    "t_ns": time.time_ns(),
                    **fields,
                }
                return {"t_ns": put(h, msgpack.packb(m, use_bin_type=True))}
            if op == "seq":
                return {"seq": seq[h]}
            if op == "gaps":
                return {"max_gap_ns": max_gap}
            return {"error": f"unknown op {op!r}"}

        serve(handle, tick, int(1e9 / rate_hz))
        for p in pubs.values():
            p.undeclare()


class Hands:
    """HandPose samples of the cell's hands, put at `rate_hz` by a process of their own, as a
    tracker does (a thread of the test process would share its GIL with the subscribers).

    Each hand is published only while it has a position (`place`); `silence` stops it. Samples
    carry `source` and a seq that increases by one per sample and hand.
    """

    def __init__(
        self,
        endpoint: str,
        cell: str,
        hands: Sequence[str],
        rate_hz: float = 200.0,
        source: str = "test",
    ) -> None:
        self._helper = HelperProcess(
            "hand publisher",
            ("tests.support.cell_client", endpoint, cell, ",".join(hands), str(rate_hz), source),
            cwd=REPO,
        )

    def ready(self) -> None:
        """Wait until the publisher's session is open (it can be started before the cell)."""
        self._helper.ready()

    def _ask(self, **req) -> dict:
        return self._helper.ask(**req)

    def place(self, hand: str, p: Sequence[float]) -> int:
        """Publish `hand` at `p` (cell frame, m) from now on; the time of its first sample there."""
        return self._ask(op="place", hand=hand, p=[float(x) for x in p])["t_ns"]

    def silence(self, hand: str) -> int:
        """Stop publishing `hand`; the time its last sample was put."""
        return self._ask(op="silence", hand=hand)["t_ns"]

    def put_raw(self, hand: str, **fields) -> int:
        """One HandPose map, published as is: the valid fields of `hand` now, with `fields`
        replacing them (a bad sample). Without `seq` it takes the hand's next seq."""
        return self._ask(op="raw", hand=hand, fields=fields)["t_ns"]

    def seq(self, hand: str) -> int:
        return self._ask(op="seq", hand=hand)["seq"]

    def max_gap_s(self) -> dict[str, float]:
        """Per hand, the longest time between two of its samples (the publisher's own jitter)."""
        return {h: ns / 1e9 for h, ns in self._ask(op="gaps")["max_gap_ns"].items()}

    def close(self) -> None:
        self._helper.close()


class Client:
    """A Zenoh client session on the cell's endpoint: every robot's streams, the ground truth
    and the hands."""

    def __init__(self, cell: CellProcess, robots: Sequence[str], hands: Hands) -> None:
        c = cell.cell
        self.session = open_session(ZenohConfig("client", connect=(cell.endpoint,)))
        s = self.session
        self.states = {r: Stream(s, keys.robot_state(c, r), msg.RobotState) for r in robots}
        self.modes = {r: Stream(s, keys.robot_mode(c, r), msg.RobotMode) for r in robots}
        self.commands = {
            r: Stream(s, keys.joint_velocity_cmd(c, r), msg.JointVelocityCommand) for r in robots
        }
        self.goals = {r: Stream(s, keys.robot_goal(c, r), msg.RobotGoal) for r in robots}
        self.ground_truth = Stream(s, keys.sim_ground_truth(c, "sim0"), msg.GroundTruthReport)
        self.hands = hands
        hands.ready()

    def close(self) -> None:
        self.hands.close()
        for group in (self.states, self.modes, self.commands, self.goals):
            for st in group.values():
                st.undeclare()
        self.ground_truth.undeclare()
        self.session.close()


if __name__ == "__main__":
    # python -m tests.support.cell_client ENDPOINT CELL HAND,HAND,... RATE_HZ SOURCE: the hand publisher
    _publish_hands(
        sys.argv[1], sys.argv[2], sys.argv[3].split(","), float(sys.argv[4]), sys.argv[5]
    )
