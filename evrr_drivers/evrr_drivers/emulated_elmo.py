"""The emulated Elmo behind the canopen backend (canopen.emulate = true): the sim backend's
simulated drive and plant, served by an EmulatedElmoSlave on a private python-can virtual
channel. The backend factory (evrr_drivers.backends) builds it and passes four of its
methods to CanopenDrive as plain callables (open_bus, release -> on_release, fault_detail,
sim_truth): the drive holds no simulator, slave or SimDrive of its own.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any

import can
from evrr_msgs_py.sim import SimTruth

from .canopen_backend.emulated_slave import EmulatedElmoSlave
from .sim.backend import SimDrive


class EmulatedElmo:
    """settings: the sim backend's (SimElmoConfig keys, 'platform'/model objects), validated
    here (DriveConfigError naming the key). Every open_bus() starts a fresh simulated drive
    and slave, so a failed set-up leaves nothing behind for the next attempt."""

    def __init__(self, settings: Mapping[str, Any], node_id: int) -> None:
        self._settings = dict(settings)
        SimDrive(self._settings)  # the emulated drive's settings are refused now, not in open()
        self.node_id = node_id
        # Private: python-can's virtual channels are per process, the name per instance.
        self.channel = f"evrr-emulated-{os.getpid()}-{id(self):x}"
        self.sim: SimDrive | None = None
        self.slave: EmulatedElmoSlave | None = None

    def open_bus(self) -> can.BusABC:
        """Start the simulated drive and its slave; return the master's end of the channel
        (the master shuts it down when done)."""
        self.release()
        sim = SimDrive(self._settings)
        sim.open()
        self.sim = sim
        self.slave = EmulatedElmoSlave(sim.device, node_id=self.node_id, interface="virtual",
                                       channel=self.channel).start()
        return can.Bus(interface="virtual", channel=self.channel)

    def release(self) -> None:
        """Stop the slave and the simulated drive (after the master let go of the bus)."""
        if self.slave is not None:
            self.slave.stop()
            self.slave = None
        if self.sim is not None:
            self.sim.close()

    def fault_detail(self) -> str:
        """The simulated drive's own description of its fault ('' if none)."""
        device = self.sim.device if self.sim is not None else None
        return device.fault_text if device is not None else ""

    def sim_truth(self, stamp_ns: int | None = None) -> SimTruth | None:
        """Ground truth of the emulated plant; None when not running."""
        return self.sim.sim_truth(stamp_ns) if self.sim is not None else None

    def follow_caller_scheduling(self) -> bool:
        """Give the slave's thread the calling thread's real-time policy and priority (call it
        from the control loop's thread): a SCHED_FIFO/RR loop would starve the emulated drive
        on a busy host, which real hardware never is. False if nothing was changed."""
        slave = self.slave
        if slave is None or not hasattr(os, "sched_getscheduler"):
            return False
        policy = os.sched_getscheduler(0)  # 0: the calling thread (Linux)
        if policy not in (os.SCHED_FIFO, os.SCHED_RR):
            return False
        return slave.match_scheduling(policy, os.sched_getparam(0).sched_priority)


__all__ = ["EmulatedElmo"]
