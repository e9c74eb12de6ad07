"""Take what the middleware has already delivered to a node's subscriptions, outside the
executor: a recorder that is closing must write every message it was sent, not destroy its
subscriptions with samples still queued in them (a lagging monitor once lost the last 2.9 s
of a run, the whole jump included, that way)."""

from __future__ import annotations

from collections.abc import Iterable

from rclpy.exceptions import InvalidHandle
from rclpy.subscription import Subscription


def drain_subscription(sub: Subscription, limit: int) -> int:
    """Call sub's callback on each message waiting in it, at most `limit` (so a live 1 kHz
    publisher cannot keep this going); returns how many. Only while no executor spins the
    node (the executor takes from the same handle)."""
    taken = 0
    with_info = sub._callback_type is Subscription.CallbackType.WithMessageInfo
    while taken < limit:
        try:
            with sub.handle:
                got = sub.handle.take_message(sub.msg_type, sub.raw)
        except InvalidHandle:  # destroyed meanwhile: nothing more to take
            break
        if got is None:
            break
        taken += 1
        if with_info:
            sub.callback(got[0], got[1])
        else:
            sub.callback(got[0])
    return taken


def drain(subscriptions: Iterable[Subscription], rounds: int = 3) -> int:
    """Drain every subscription, in `rounds` passes (a callback of one may publish what
    another records), each bounded by the subscription's history depth; returns the total."""
    subs = list(subscriptions)
    total = 0
    for _ in range(rounds):
        taken = sum(drain_subscription(s, max(int(s.qos_profile.depth), 1)) for s in subs)
        total += taken
        if not taken:
            break
    return total
