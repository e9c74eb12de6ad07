"""The driver cycle's command sources: channels (a slot, its selector and its watchdog, the
axes it drives), how they are chosen for a hook setting (build_channels), and the parsing of a
topic command naming several axes (parse_axes_command)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

from ..command_slot import (
    _LATE_APPLIED,
    _LATE_DROPPED,
    _NON_FINITE,
    _NONE,
    _ON_TIME,
    CommandSelector,
    CommandSlot,
    Outcome,
)
from ..loop_stats import CommandStats
from ..watchdog import Watchdog
from .config import DriverConfig

_isfinite = math.isfinite


class AxesSelector(CommandSelector):
    """CommandSelector for a command of several axes at once (the slot holds a tuple of
    currents, in the channel's axis order): one stamp, judged once; non-finite on any axis ->
    NON_FINITE (bad_axis says which); each axis clamped to its own limit (counted once per
    command). iq_in_force is a list, one current per axis."""

    def __init__(self, slot: CommandSlot, limits: Sequence[float], max_age_cycles: int,
                 stats: CommandStats) -> None:
        super().__init__(slot, max(limits), max_age_cycles, stats)
        self.limits = tuple(float(v) for v in limits)
        self.iq_in_force: list[float] = [0.0] * len(self.limits)  # type: ignore[assignment]
        self.bad_axis = -1

    def zero(self) -> None:
        self.iq_in_force = [0.0] * len(self.limits)  # type: ignore[assignment]

    def take(self) -> Outcome:
        latest = self.slot.latest()
        if latest is None or latest[0] == self._last_seq:
            return _NONE
        seq, stamp_ns, values = latest
        stats = self.stats
        if seq - self._last_seq > 1:
            stats.superseded += seq - self._last_seq - 1
        self._last_seq = seq
        out = []  # finite and clamped, in one pass
        clamped = False
        for v, limit in zip(values, self.limits, strict=True):
            if not _isfinite(v):
                stats.non_finite += 1
                self.bad_axis = len(out)
                return _NON_FINITE
            if v > limit or v < -limit:
                v = limit if v > 0.0 else -limit
                clamped = True
            out.append(v)
        age = self.age_of(stamp_ns)
        self.last_age = age
        if age == 0:
            stats.late_dropped += 1
            return _LATE_DROPPED
        if clamped:
            stats.clamped += 1
        self.last_clamped = clamped
        self.iq_in_force = out  # type: ignore[assignment]
        if age == 1:
            stats.on_time += 1
            return _ON_TIME
        stats.late_applied += 1
        return _LATE_APPLIED


class Channel:
    """One command source and the axes it drives (indices into the axes)."""

    __slots__ = ("axes", "label", "selector", "vector", "watchdog")

    def __init__(self, selector: CommandSelector, watchdog: Watchdog, axes: tuple[int, ...],
                 label: str) -> None:
        self.selector = selector
        self.watchdog = watchdog
        self.axes = axes
        self.vector = isinstance(selector, AxesSelector)
        self.label = label  # '' for the only channel (the messages stay as they were)


class Channels(NamedTuple):
    """The command sources of one hook setting (build_channels)."""

    channels: tuple[Channel, ...]
    topic_axes: tuple[int, ...]  # the axes the topic drives
    topic_joints: tuple[str, ...]  # their joints: topic commands name exactly these
    topic_index: dict[str, int]  # joint -> its place in topic_joints
    own_command: tuple[str, ...] | None  # the joints of the hook's own published command


def build_channels(config: DriverConfig, axes: Sequence[str], joints: Sequence[str],
                   hooked: bool, slot: CommandSlot, hook_slot: CommandSlot,
                   watchdog: Watchdog, topic_watchdog: Watchdog,
                   stats: CommandStats) -> Channels:
    """The command sources of a hook setting (hooked: a cycle hook drives the first axis;
    see DriverCycle's module docstring)."""
    n = len(axes)
    limits = config.iq_limits
    age = config.max_age_cycles
    channels: tuple[Channel, ...]
    if hooked:
        hook = Channel(CommandSelector(hook_slot, limits[0], age, stats), watchdog, (0,), "")
        if n == 1:
            channels = (hook,)
        else:
            hook.label = f" (the in-process controller, axis '{axes[0]}')"
            rest = tuple(range(1, n))
            topic = Channel(AxesSelector(slot, limits[1:], age, stats), topic_watchdog, rest,
                             f" (topic, axes {', '.join(axes[1:])})")
            channels = (hook, topic)
    elif n == 1:
        channels = (Channel(CommandSelector(slot, limits[0], age, stats), watchdog, (0,), ""),)
    else:
        channels = (Channel(AxesSelector(slot, limits, age, stats), watchdog,
                             tuple(range(n)), ""),)
    # Topic commands name exactly these joints (or none, positionally).
    on_topic = next((c for c in channels if c.selector.slot is slot), None)
    topic_axes = on_topic.axes if on_topic is not None else ()
    topic_joints = tuple(joints[i] for i in topic_axes)
    return Channels(channels, topic_axes, topic_joints,
                    {j: k for k, j in enumerate(topic_joints)},
                    (joints[0],) if hooked else None)


def parse_axes_command(ch: Channels, joints: Sequence[str], efforts: Sequence[float],
                       hook_joint: str | None) -> tuple[float, ...] | str | None:
    """A topic command for the topic's axes: the efforts in their axis order, or the reason
    it is refused (str), or None for the in-process controller's own command (ignored).
    It names each topic-commanded joint once (any order), or no names and one effort per
    such axis (axis order). hook_joint: the hook's joint (a cycle hook), else None."""
    joints = tuple(joints)
    if joints == ch.own_command:
        return None
    topic = ch.topic_joints
    if not topic:
        return "commands come from the in-process controller (cycle hook)"
    if joints == topic or (not joints and len(efforts) == len(topic)):
        if len(efforts) != len(topic):
            return f"{len(efforts)} effort(s) for {len(topic)} joint(s) {list(topic)}"
        return tuple(efforts)
    values_by: dict[int, float] = {}
    if len(joints) != len(efforts):
        return f"{len(joints)} names but {len(efforts)} efforts"
    for joint, effort in zip(joints, efforts, strict=True):
        k = ch.topic_index.get(joint)
        if k is None:
            owner = ("the in-process controller's" if joint == hook_joint
                     else "not a joint of this driver's")
            return f"joint {joint!r} is {owner} (commanded joints: {list(topic)})"
        if k in values_by:
            return f"joint {joint!r} named twice"
        values_by[k] = effort
    if len(values_by) != len(topic):
        missing = [j for k, j in enumerate(topic) if k not in values_by]
        return f"joints {missing} missing (a command names every one of {list(topic)})"
    return tuple(values_by[k] for k in range(len(topic)))
