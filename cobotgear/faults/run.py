"""One case on its live cell: the verbs its script calls, and what was recorded while it ran."""

from __future__ import annotations

import dataclasses
import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from cobotgear.bench.host import free_endpoint
from cobotgear.faults.cases import Case
from cobotgear.faults.clients import Attacker, FakeTracker
from cobotgear.faults.config import FAR_M, FORGED_SEQ, FaultsConfig, S
from cobotgear.faults.live import LiveCell, Recorder, ended
from common import messages as msg
from common.cell import CellConfig, with_table_values, write_cell
from common.modes import MOVING_MODES


class Run:
    """A case on its live cell: what the case script calls, and what it recorded."""

    def __init__(self, case: Case, cfg: FaultsConfig, case_dir: Path) -> None:
        self.case, self.cfg, self.dir = case, cfg, case_dir
        case_dir.mkdir(parents=True, exist_ok=True)
        cell = dataclasses.replace(CellConfig.local(1, 1), endpoint=free_endpoint())
        if case.tracker == "real":  # the real tracker, its hand at rest out of reach
            cell = with_table_values(cell, "tracker", script="idle")
        self.cell_cfg = cell
        self.cell_path = write_cell(cell, case_dir / "in.toml")
        self.robot, self.hand = cell.robots[0].name, cell.hands[0]
        spec = cell.robots[0]
        self.model = spec.model()
        self.t_fault_ns: int | None = None
        self.t_removed_ns: int | None = None
        self.true_hand: list[tuple[int, tuple[float, float, float]]] = []
        self.figures: dict[str, Any] = {}
        self.notes: list[str] = []
        self.cell: LiveCell
        self.rec: Recorder
        self.tracker: FakeTracker | None = None
        self.attacker: Attacker | None = None

    # the case script's verbs

    def wait(self, s: float) -> None:
        time.sleep(s)

    def signal(self, kind: str, sig: int) -> int:
        os.kill(self.cell.pid(kind), sig)
        return time.monotonic_ns()

    def fault(self, t_ns: int) -> None:
        self.t_fault_ns = t_ns
        wall = time.time() - (time.monotonic_ns() - t_ns) / S
        # as the services' logs write their time, to find the fault in them
        self.figures["fault_at"] = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(wall)) + (
            f",{int(wall % 1 * 1000):03d}"
        )

    def removed(self, t_ns: int) -> None:
        self.t_removed_ns = t_ns

    def wait_exit(self, kind: str, timeout_s: float) -> float | None:
        """Seconds from the fault until the `kind` process ended (None: not within timeout)."""
        pid, argv = self.cell.services[kind]
        assert self.t_fault_ns is not None
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if ended(pid, argv):
                return (time.monotonic_ns() - self.t_fault_ns) / S
            time.sleep(0.002)
        return None

    def tcp(self) -> np.ndarray:
        j = self.rec.latest("joints")
        return self.model.kinematics(np.array(j.q), np.zeros(6)).p_cell_tcp

    def wait_mode(self, pred: Callable[[msg.RobotMode], bool], timeout_s: float, what: str):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            m = self.rec.latest("modes")
            if m is not None and m.seq < FORGED_SEQ and pred(m):
                return
            time.sleep(0.005)
        self.notes.append(f"no {what} within {timeout_s:g} s")

    def wait_moving(self, timeout_s: float) -> None:
        """Wait until the arm moves (some |dq| ≥ moving_rad_s), noting it if it does not."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            j = self.rec.latest("joints")
            if j is not None and max(map(abs, j.dq)) >= self.cfg.moving_rad_s:
                return
            time.sleep(0.005)
        self.notes.append(f"the arm not moving within {timeout_s:g} s")

    def place_hand(self, p: Sequence[float] | np.ndarray) -> None:
        """The real hand is at `p` from now on (the FakeTracker publishes it there)."""
        assert self.tracker is not None, "place_hand needs tracker='fake'"
        p3 = (float(p[0]), float(p[1]), float(p[2]))
        self.true_hand.append((self.tracker.place(p3), p3))

    def glitch(self, pattern: str, duration_s: float | None) -> tuple[int, int]:
        """The hand's own tracker glitches (the real hand stays where it was placed)."""
        assert self.tracker is not None and self.true_hand, "glitch needs a placed fake hand"
        p = np.array(self.true_hand[-1][1])
        away = p - self.tcp()
        away[2] = 0.0
        return self.tracker.glitch(pattern, away / np.linalg.norm(away), duration_s)

    def attack(
        self, forgery: str, rate_hz: float | None, duration_s: float | None
    ) -> tuple[int, int]:
        assert self.attacker is not None, "attack needs an attack case"
        t0, t1, sent = self.attacker.forge(forgery, rate_hz, duration_s)
        dt = (t1 - t0) / S
        self.figures["sent"] = sent
        self.figures["sent_rate_hz"] = round(sent / dt) if dt > 0 else None
        return t0, t1

    # running it

    def execute(self, script: Callable[[Run], None]) -> None:
        """Start the cell and the case's clients, settle, run `script`, stop everything (what
        was recorded stays, for `measure`)."""
        self.cell = LiveCell(self.dir, self.cell_path, self.case, self.cfg.ready_timeout_s)
        try:
            self.rec = Recorder(self.cell_cfg.endpoint, self.cell_cfg.cell, self.robot)
            try:
                if self.case.tracker == "fake":
                    self.tracker = FakeTracker(
                        self.cell_path, self.hand, 250.0, self.dir / "fake-tracker.log"
                    )
                    self.place_hand(FAR_M)
                if self.case.kind == "attack":  # ready before the fault, not at it
                    self.attacker = Attacker(
                        self.cell_path, self.robot, self.hand, self.dir / "attacker.log"
                    )
                    self.attacker.ready()
                self.settle()
                script(self)
                self.moving_at_end = self._moving_now()
            finally:
                t_end = time.monotonic_ns()  # before the helpers go: a silent hand stops the cell
                for h in (self.tracker, self.attacker):
                    if h is not None:
                        h.close()
                launcher_exit = self.cell.exit_after_s(self.t_fault_ns or t_end)
                self.cell.stop()
                self.t_end_ns = t_end
                self.launcher_exit = (
                    None if launcher_exit is None else (self.cell.proc.returncode, launcher_exit)
                )
                self.rec.close()
        except BaseException:
            self.cell.stop()
            raise

    def settle(self, timeout_s: float = 30.0) -> None:
        """Wait until, for settle_s, the supervisor has published no protective stop and, on the
        triangle task, the arm has been moving: starting the helpers costs CPU, which on two
        loaded cores can stop the cell for a moment, and a fault must find it at work."""
        deadline = time.monotonic() + timeout_s
        t_ok = time.monotonic()
        while time.monotonic() - t_ok < self.cfg.settle_s:
            if time.monotonic() > deadline:
                if self.rec.latest("joints") is None or self.rec.latest("modes") is None:
                    raise RuntimeError("no SimJoints or RobotMode from the cell")
                self.notes.append(f"not settled within {timeout_s:g} s")
                return
            m, j = self.rec.latest("modes"), self.rec.latest("joints")
            moving = j is not None and max(map(abs, j.dq)) >= self.cfg.moving_rad_s
            if (
                m is None
                or m.mode == "protective_stop"
                or (self.case.task != "idle" and not moving)
            ):
                t_ok = time.monotonic()
            time.sleep(0.01)

    def _moving_now(self) -> bool:
        """The arm moves in a moving mode now (the last 0.3 s)."""
        since = time.monotonic_ns() - round(0.3 * S)
        joints = self.rec.decoded("joints", since)
        modes = [m for _, m in self.rec.decoded("modes", since) if m.seq < FORGED_SEQ]
        return (
            bool(joints)
            and bool(modes)
            and modes[-1].mode in MOVING_MODES
            and max(max(abs(v) for v in j.dq) for _, j in joints) >= self.cfg.moving_rad_s
        )
