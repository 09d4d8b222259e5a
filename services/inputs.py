"""Turning the latest samples a service holds into control-core inputs."""

from __future__ import annotations

from common import messages as msg
from common.control.apf import Obstacle


def obstacles_and_fault(hands: dict[str, msg.Stamped], now_ns: int, stale_ns: int
                        ) -> tuple[list[Obstacle], str | None, int]:
    """Every fresh hand as an obstacle; a fault naming a seen hand gone silent; newest hand t_ns.

    Predicted (untracked) hands are obstacles like tracked ones. A hand never seen is not a
    fault; one seen and silent longer than `stale_ns` (local arrival time) is.
    """
    obstacles, fault, newest = [], None, 0
    for hand_id, s in sorted(hands.items()):
        age = now_ns - s.arrival_ns
        if age > stale_ns:
            fault = fault or f"{hand_id} silent for {age / 1e6:.0f} ms"
            continue
        obstacles.append(Obstacle(hand_id, s.msg.p, s.msg.tracked))
        newest = max(newest, s.msg.t_ns)
    return obstacles, fault, newest
