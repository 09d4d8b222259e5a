"""The skeleton every service is written on: a node is its inputs, a pure step and its outputs.

A service declares its inputs (key, message type, ids, flood limit, freshness rule), its outputs
(key, message type), then loops: wait for a sample or a period, take the latest samples, call its
pure step, put what it gives. The skeleton owns everything else, in one place:

* the process's scheduling (real-time where the cell asks and the host allows, before any
  thread starts: services/runtime/scheduling.py);
* the session (context-managed) and the stop event (SIGINT/SIGTERM, `SHUTDOWN_GRACE_S`);
* each input's `Inbox`, whose callback never blocks nor calls Zenoh;
* each output's stamping (`seq`, `t_ns`) and identity (`services.runtime.publish.Output`), and
  a message the wire contract refuses reported through `OwnErrors` and skipped, never raised;
* the liveliness token, declared only once every input is subscribed (whoever waits for it may
  publish at once), and the Heartbeat, put from the loop;
* the ordered shutdown, however the loop ends: the final words first (a zero command, the arm
  at rest: put with congestion control Block), time for them to leave, then every subscription,
  output, heartbeat and token undeclared, what the service closes last, and the session.

    with Node("controller", cfg.id, cell, cfg.zenoh, cfg.rates.heartbeat_hz, stop) as node:
        states = node.input("controller.states", keys.robot_state(cell, r), RobotState, wake=True)
        commands = node.output(keys.joint_velocity_cmd(cell, r), JointVelocityCommand)
        node.alive()
        node.at_exit(lambda: commands.put(r, ZERO6, "protective_stop", last=True))
        while node.running:
            now = node.wait(0.01)
            ...
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterable
from typing import Any, TypeVar

import zenoh

from common.messages import Message, Stamped
from services.runtime.inbox import Inbox
from services.runtime.lifecycle import (
    let_last_puts_leave,
    release_memory,
    settle_memory,
    setup_logging,
    stop_on_signals,
)
from services.runtime.liveliness import Heartbeat, declare_alive
from services.runtime.own_errors import OwnErrors
from services.runtime.publish import Output
from services.runtime.scheduling import apply_realtime
from services.runtime.session import ZenohConfig, open_session

M = TypeVar("M", bound=Message)


class Node:
    """A service's process around its pure step (see the module docstring).

    `instance` may be given at `alive` instead (a tracker learns its hand by claiming one);
    `heartbeat_hz` None: no Heartbeat (the router). `stop` None: SIGINT/SIGTERM set it.
    """

    def __init__(
        self,
        service: str,
        instance: str | None,
        cell: str,
        zenoh_cfg: ZenohConfig,
        heartbeat_hz: float | None,
        stop: threading.Event | None = None,
    ) -> None:
        self.service, self.instance, self.cell = service, instance, cell
        self.log = setup_logging(service)
        # First, before any thread of ours or Zenoh's starts: each inherits the policy
        self.scheduling = apply_realtime(self.log)
        self.stop = stop if stop is not None else stop_on_signals()
        self.wake = threading.Event()  # set by every input declared with `wake`
        self.own = OwnErrors(self.log)
        self._zenoh, self._heartbeat_hz = zenoh_cfg, heartbeat_hz
        self._inputs: list[Inbox] = []
        self._subscribers: list[zenoh.Subscriber] = []
        self._outputs: list[Output] = []
        self._final: list[Callable[[], None]] = []
        self._close: list[Callable[[], None]] = []
        self._token: zenoh.LivelinessToken | None = None
        self._heartbeat: Heartbeat | None = None
        self._session: zenoh.Session | None = None

    @property
    def session(self) -> zenoh.Session:
        if self._session is None:
            raise RuntimeError(f"{self.service}: the node's session is open only inside `with`")
        return self._session

    def __enter__(self) -> Node:
        self._session = open_session(self._zenoh)
        return self

    # --- declaring ----------------------------------------------------------------------------

    def input(
        self,
        name: str,
        key: str | tuple[str, ...],
        cls: type[M],
        *,
        ids: Iterable[str] | None = None,
        max_rate_hz: float | None = None,
        stale_s: float | None = None,
        wake: bool = False,
        on_sample: Callable[[Stamped], None] | None = None,
        ring: int | None = None,
        **inbox: Any,
    ) -> Inbox[M]:
        """Subscribe to `key` (or each of several keys, into one Inbox; see `Inbox` for `ids`,
        `max_rate_hz`, `on_sample`, `ring` and the queue); `stale_s` is the input's freshness
        rule, `wake` sets the loop's wake event on every new sample."""
        if self._token is not None:
            raise RuntimeError(f"{self.service}: input {name} declared after the node is alive")
        box: Inbox[M] = Inbox(
            cls,
            name,
            self.log,
            self.wake if wake else None,
            on_sample,
            ids=ids,
            max_rate_hz=max_rate_hz,
            stale_s=stale_s,
            **inbox,
        )
        for k in (key,) if isinstance(key, str) else key:
            box.subscribe(self.session, k, ring=ring)
        self._inputs.append(box)
        return box

    def subscribe(
        self, key: str, callback: Callable[[zenoh.Sample], None], *, liveliness: bool = False
    ) -> None:
        """A subscription whose callback routes each sample to Inboxes itself (telemetry's, on
        every key of the cell); with `liveliness`, to the tokens on `key`, those alive now
        included. The callback must never block nor call Zenoh."""
        if self._token is not None:
            raise RuntimeError(f"{self.service}: {key} subscribed after the node is alive")
        if liveliness:
            sub = self.session.liveliness().declare_subscriber(key, callback, history=True)
        else:
            sub = self.session.declare_subscriber(key, callback)
        self._subscribers.append(sub)

    def output(
        self, key: str, cls: type[M], *, express: bool = False, label: str | None = None
    ) -> Output[M]:
        out = Output(self.session, key, cls, self.own, express=express, label=label)
        self._outputs.append(out)
        return out

    def alive(self, instance: str | None = None, heartbeat: Heartbeat | None = None) -> None:
        """Declare the liveliness token (once every input is subscribed) and start the loop's
        Heartbeat (`heartbeat`: one the service already beats on, a tracker's claim)."""
        self.instance = instance or self.instance
        if self.instance is None:
            raise RuntimeError(f"{self.service}: alive without an instance")
        settle_memory(self.log)
        self._token = declare_alive(self.session, self.cell, self.service, self.instance)
        if heartbeat is not None:
            self._heartbeat = heartbeat
        elif self._heartbeat_hz is not None:
            self._heartbeat = Heartbeat(
                self.session, self.cell, self.service, self.instance, self._heartbeat_hz
            )

    def at_exit(self, final_word: Callable[[], None]) -> None:
        """Say `final_word` at shutdown, before anything is undeclared (in the order given)."""
        self._final.append(final_word)

    def on_close(self, close: Callable[[], None]) -> None:
        """Call `close` at shutdown once the node's own entities are undeclared (a backend's
        link to its robot), before the session closes."""
        self._close.append(close)

    # --- the loop -----------------------------------------------------------------------------

    @property
    def running(self) -> bool:
        return not self.stop.is_set()

    def wait(self, timeout_s: float) -> int:
        """Until an input declared with `wake` has a new sample, or `timeout_s`: the time then
        (monotonic ns)."""
        self.wake.wait(timeout_s)
        self.wake.clear()
        return time.monotonic_ns()

    def beat(self, now_ns: int, status: str = "running") -> None:
        if self._heartbeat is not None:
            self._heartbeat.beat(now_ns, status)

    # --- the end ------------------------------------------------------------------------------

    def __exit__(self, exc_type: object, exc: BaseException | None, tb: object) -> None:
        """The ordered shutdown, however the loop ended. A final word that fails is logged and
        the shutdown goes on; its error is raised at the end unless the loop's own is."""
        errors: list[BaseException] = []
        try:
            for final_word in self._final:
                _guarded(final_word, errors, self.log, "final word")
            if self._final:
                let_last_puts_leave()
            entities = [
                *self._inputs,
                *self._subscribers,
                *self._outputs,
                self._heartbeat,
                self._token,
            ]
            for entity in entities:
                if entity is not None:
                    _guarded(entity.undeclare, errors, self.log, "undeclare")
            for close in self._close:
                _guarded(close, errors, self.log, "close")
        finally:
            if self._session is not None:
                self._session.close()
                self._session = None
            release_memory()
        if errors and exc is None:
            raise errors[0]


def _guarded(
    call: Callable[[], object], errors: list[BaseException], log: logging.Logger, what: str
) -> None:
    try:
        call()
    except Exception as exc:  # noqa: BLE001 - the rest of the shutdown must still run
        log.error("shutdown: %s failed: %s: %s", what, type(exc).__name__, exc)
        errors.append(exc)
