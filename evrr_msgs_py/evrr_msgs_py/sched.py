"""Thread scheduling of a node's process (Linux), shared by the driver's loop set-up and the
separate-process controller.

In CPython every thread of a process runs Python under one lock (the GIL): a SCHED_FIFO control
loop is only as punctual as the thread holding the GIL when it wakes. A SCHED_OTHER holder that
the machine's other programs preempt keeps the loop waiting until it runs again (milliseconds on
a loaded 2-core host), so the process's other threads run SCHED_FIFO below the loop instead.
"""

from __future__ import annotations

import os
from collections.abc import Sequence


def _thread_ids(pid: int) -> list[int]:
    try:
        return [int(t) for t in os.listdir(f"/proc/{pid}/task")]
    except OSError:
        return []


def raise_threads(priority: int, pid: int | None = None) -> tuple[list[int], list[str]]:
    """SCHED_FIFO `priority` for every SCHED_OTHER thread of process `pid` (this one by
    default); threads already real-time are left as they are. Returns (the thread ids
    changed, warnings naming what was not permitted)."""
    if not 1 <= priority <= 99:
        raise ValueError(f"SCHED_FIFO priority must be in [1, 99], got {priority}")
    changed: list[int] = []
    refused: list[str] = []
    for tid in _thread_ids(os.getpid() if pid is None else pid):
        try:
            if os.sched_getscheduler(tid) != os.SCHED_OTHER:
                continue
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
            changed.append(tid)
        except ProcessLookupError:  # the thread ended meanwhile
            continue
        except OSError as exc:
            refused.append(f"thread {tid}: {exc.strerror}")
    warnings = []
    if refused:
        warnings.append(f"SCHED_FIFO {priority} for the process's threads not permitted "
                        f"({'; '.join(refused[:3])}); a preempted GIL holder can stall the loop "
                        "(grant CAP_SYS_NICE or an rtprio limit)")
    return changed, warnings


def restore_threads(tids: Sequence[int]) -> None:
    """Back to SCHED_OTHER (threads that ended meanwhile are skipped)."""
    for tid in tids:
        try:
            os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
        except OSError:
            continue
