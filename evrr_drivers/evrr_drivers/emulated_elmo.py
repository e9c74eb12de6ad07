"""The emulated Elmo drives behind the canopen backend (canopen.emulate = true): for each node id
the sim backend's simulated drive and plant, served by an EmulatedElmoSlave; all of them on one
EmulatedBus (one bus end, one notifier thread) on a private python-can virtual channel. The
backend factory (evrr_drivers.backends) builds it and passes its methods to the master as plain
callables (open_bus, release -> on_release, the fault details, sim_truth): the master holds no
simulator, slave or SimDrive of its own.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import can
from evrr_msgs_py.sim import SimTruth

from .canopen_backend.emulated_slave import EmulatedBus, EmulatedElmoSlave
from .sim.backend import SimDrive


class EmulatedElmo:
    """settings: the sim backend's (SimElmoConfig keys, 'platform'/model objects) for each
    emulated drive, one mapping per node id (or one mapping and one node id), validated here
    (DriveConfigError naming the key). Every open_bus() starts fresh simulated drives and
    slaves, so a failed set-up leaves nothing behind for the next attempt. `sim` and `slave`
    are the first drive's (the one whose truth sim_truth() gives)."""

    def __init__(self, settings: Mapping[str, Any] | Sequence[Mapping[str, Any]],
                 node_ids: int | Sequence[int]) -> None:
        each = [settings] if isinstance(settings, Mapping) else list(settings)
        ids = [node_ids] if isinstance(node_ids, int) else list(node_ids)
        if len(each) != len(ids) or not ids:
            raise ValueError(f"{len(each)} emulated drive settings for node ids {ids}")
        self._settings = [dict(s) for s in each]
        for s in self._settings:
            SimDrive(s)  # the emulated drives' settings are refused now, not in open()
        self.node_ids = tuple(ids)
        # Private: python-can's virtual channels are per process, the name per instance.
        self.channel = f"evrr-emulated-{os.getpid()}-{id(self):x}"
        self.sims: list[SimDrive] = []
        self.bus: EmulatedBus | None = None

    @property
    def node_id(self) -> int:
        return self.node_ids[0]

    @property
    def sim(self) -> SimDrive | None:
        return self.sims[0] if self.sims else None

    @property
    def slave(self) -> EmulatedElmoSlave | None:
        return self.bus.slaves[0] if self.bus is not None and self.bus.slaves else None

    @property
    def slaves(self) -> list[EmulatedElmoSlave]:
        return list(self.bus.slaves) if self.bus is not None else []

    def open_bus(self) -> can.BusABC:
        """Start the simulated drives and their slaves; return the master's end of the channel
        (the master shuts it down when done)."""
        self.release()
        bus = EmulatedBus(interface="virtual", channel=self.channel).start()
        self.bus = bus
        for settings, node_id in zip(self._settings, self.node_ids, strict=True):
            sim = SimDrive(settings)
            sim.open()
            self.sims.append(sim)
            bus.add(sim.device, node_id)
        return can.Bus(interface="virtual", channel=self.channel)

    def release(self) -> None:
        """Stop the slaves and the simulated drives (after the master let go of the bus)."""
        if self.bus is not None:
            self.bus.stop()
            self.bus = None
        for sim in self.sims:
            sim.close()
        self.sims = []

    def fault_detail(self) -> str:
        """The first simulated drive's own description of its fault ('' if none)."""
        return self.fault_detail_of(0)()

    def fault_detail_of(self, i: int) -> Callable[[], str]:
        """Drive i's own description of its fault ('' if none), as a callable."""
        def detail() -> str:
            device = self.sims[i].device if i < len(self.sims) else None
            return device.fault_text if device is not None else ""
        return detail

    def sim_truth(self, stamp_ns: int | None = None) -> SimTruth | None:
        """Ground truth of the first emulated plant; None when not running."""
        sim = self.sim
        return sim.sim_truth(stamp_ns) if sim is not None else None

    def follow_caller_scheduling(self) -> bool:
        """Give the slaves' thread the calling thread's real-time policy and priority (call it
        from the control loop's thread): a SCHED_FIFO/RR loop would starve the emulated drives
        on a busy host, which real hardware never is. False if nothing was changed."""
        slave = self.slave
        if slave is None or not hasattr(os, "sched_getscheduler"):
            return False
        policy = os.sched_getscheduler(0)  # 0: the calling thread (Linux)
        if policy not in (os.SCHED_FIFO, os.SCHED_RR):
            return False
        return slave.match_scheduling(policy, os.sched_getparam(0).sched_priority)


__all__ = ["EmulatedElmo"]
