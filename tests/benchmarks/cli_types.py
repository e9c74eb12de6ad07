"""argparse `type=` functions shared by the benchmarks: a value outside its range is refused by
argparse itself (exit 2, "argument --NAME: allowed ... (got ...)"), so every benchmark names
the option and the allowed range the same way, before anything runs."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable

from evrr_msgs_py.ros_env import DOMAIN_ID_MAX  # the highest id rmw_fastrtps maps to ports


def _bounds(lo: float | None, hi: float | None, lo_open: bool) -> str:
    if lo is not None and hi is not None:
        return f"{lo:g}..{hi:g}" if not lo_open else f"> {lo:g} and <= {hi:g}"
    if lo is not None:
        return f"> {lo:g}" if lo_open else f">= {lo:g}"
    return f"<= {hi:g}" if hi is not None else "any"


def _named(fn: Callable, name: str) -> Callable:
    fn.__name__ = name  # argparse names the type in its own messages
    return fn


def int_range(lo: int | None = None, hi: int | None = None) -> Callable[[str], int]:
    """An integer in [lo, hi] (either bound may be open-ended: None)."""
    allowed = "an integer " + _bounds(lo, hi, False)

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"allowed {allowed} (got {text!r})") from None
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            raise argparse.ArgumentTypeError(f"allowed {allowed} (got {value})")
        return value

    return _named(parse, "int_range")


def float_range(lo: float | None = None, hi: float | None = None,
                lo_open: bool = False) -> Callable[[str], float]:
    """A finite float in [lo, hi], or (lo, hi] with lo_open (a duration or rate > 0)."""
    allowed = "a number " + _bounds(lo, hi, lo_open)

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"allowed {allowed} (got {text!r})") from None
        low_bad = lo is not None and (value <= lo if lo_open else value < lo)
        if not math.isfinite(value) or low_bad or (hi is not None and value > hi):
            raise argparse.ArgumentTypeError(f"allowed {allowed} (got {text})")
        return value

    return _named(parse, "float_range")


def int_list(lo: int, hi: int) -> Callable[[str], tuple[int, ...]]:
    """Comma-separated integers, each in [lo, hi], at least one, no repeats; kept in order."""
    allowed = f"comma-separated integers, each {lo}..{hi}, no repeats"

    def parse(text: str) -> tuple[int, ...]:
        try:
            values = tuple(int(s) for s in text.split(",") if s.strip())
        except ValueError:
            raise argparse.ArgumentTypeError(f"allowed {allowed} (got {text!r})") from None
        if not values or any(not lo <= v <= hi for v in values) or len(set(values)) < len(values):
            raise argparse.ArgumentTypeError(f"allowed {allowed} (got {text!r})")
        return values

    return _named(parse, "int_list")


def float_list(lo: float, hi: float) -> Callable[[str], tuple[float, ...]]:
    """Comma-separated finite numbers, each in [lo, hi], at least one, no repeats; in order."""
    allowed = f"comma-separated numbers, each {lo:g}..{hi:g}, no repeats"

    def parse(text: str) -> tuple[float, ...]:
        try:
            values = tuple(float(s) for s in text.split(",") if s.strip())
        except ValueError:
            raise argparse.ArgumentTypeError(f"allowed {allowed} (got {text!r})") from None
        if not values or any(not (math.isfinite(v) and lo <= v <= hi) for v in values) \
                or len(set(values)) < len(values):
            raise argparse.ArgumentTypeError(f"allowed {allowed} (got {text!r})")
        return values

    return _named(parse, "float_list")


def positive_float(hi: float | None = None) -> Callable[[str], float]:
    """A duration or a rate: finite, > 0."""
    return float_range(0.0, hi, lo_open=True)


def positive_int(hi: int | None = None) -> Callable[[str], int]:
    """A count (repeats, bursts, designs): >= 1."""
    return int_range(1, hi)


def domain_id() -> Callable[[str], int]:
    return int_range(0, DOMAIN_ID_MAX)


def sched_priority() -> Callable[[str], int]:
    """A SCHED_FIFO priority, 0 meaning normal scheduling."""
    return int_range(0, 99)


__all__ = ["DOMAIN_ID_MAX", "domain_id", "float_list", "float_range", "int_list", "int_range",
           "positive_float", "positive_int", "sched_priority"]
