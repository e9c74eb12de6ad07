"""The lockstep clock's contract: who may hold simulation time, and how far it may run.

In lockstep (driver parameter `clock: lockstep`) the driver owns simulation time: it publishes
/clock and advances the plant one period at a time. Every *participant* named in the driver's
`lockstep.participants` publishes permits on /evrr/lockstep (std_msgs/Header):

    header.frame_id = the participant's node name
    header.stamp    = the newest simulation time the clock may reach (FOREVER: no bound)

The driver starts the clock (a paused start, as Gazebo's) only once every participant has
published a permit, and never publishes a state stamped later than the smallest permit. Every
participant repeats its permit at least every KEEPALIVE_S of wall clock (PermitPublisher does),
so a participant that holds the clock on purpose (an operator deciding, a monitor catching up)
is told apart from a dead one: a participant holding the clock that has sent nothing for the
driver's wall-clock limit (`lockstep.timeout_ms`) is lost: a fault with its name and a safe
stop, then the clock goes on without it. Who uses it:
- the monitor (recorder): permit = newest motor state it has recorded + its lead, so the
  stream can never run so far ahead that a history overwrites an unrecorded sample;
- a separate-process controller: FOREVER (its answers pace the clock anyway);
- an operator (evrr_jump, the tests): the time of its next command, so that command takes
  effect at a fixed simulation time whatever the machine's load.
"""

from __future__ import annotations

from dataclasses import dataclass

from std_msgs.msg import Header

from .drive import ContractError
from .stamps import ns_from_time, time_from_ns

# The largest stamp a builtin_interfaces/Time holds (int32 seconds): "no bound".
FOREVER_NS = (2**31 - 1) * 1_000_000_000 + 999_999_999

CLOCK_CHOICES = ("realtime", "lockstep")
KEEPALIVE_S = 0.25  # wall clock between two repetitions of a participant's permit


@dataclass(frozen=True, slots=True)
class LockstepPermit:
    """/evrr/lockstep: participant `participant` lets the clock run up to `until_ns`."""

    participant: str
    until_ns: int

    def __post_init__(self) -> None:
        if not self.participant:
            raise ContractError("LockstepPermit.participant (header.frame_id) must be a node name")
        if not 0 <= self.until_ns <= FOREVER_NS:
            raise ContractError(f"LockstepPermit.until_ns must be in [0, {FOREVER_NS}], "
                                f"got {self.until_ns}")

    def to_msg(self) -> Header:
        return Header(stamp=time_from_ns(self.until_ns), frame_id=self.participant)

    @classmethod
    def from_msg(cls, msg: Header) -> LockstepPermit:
        try:
            return cls(msg.frame_id, ns_from_time(msg.stamp))
        except ValueError as exc:
            raise ContractError(f"lockstep permit malformed: {exc}") from exc

    @property
    def unbounded(self) -> bool:
        return self.until_ns >= FOREVER_NS


class PermitPublisher:
    """A participant's side: publish permits on a node, and repeat the newest one every
    KEEPALIVE_S of wall clock (a steady-clock timer on the node's executor: a participant
    whose executor is stuck stops being heard)."""

    def __init__(self, node, participant: str) -> None:
        from rclpy.clock import Clock, ClockType

        from . import topics

        self.participant = participant
        self.until_ns: int | None = None
        self._pub = node.create_publisher(topics.LOCKSTEP.msg_type, topics.LOCKSTEP.name,
                                          topics.LOCKSTEP.qos)
        self._timer = node.create_timer(KEEPALIVE_S, self._keepalive,
                                        clock=Clock(clock_type=ClockType.STEADY_TIME))

    def permit(self, until_ns: int) -> None:
        until_ns = min(int(until_ns), FOREVER_NS)
        if until_ns != self.until_ns:
            self.until_ns = until_ns
            self._publish()

    def _keepalive(self) -> None:
        if self.until_ns is not None:
            self._publish()

    def _publish(self) -> None:
        self._pub.publish(LockstepPermit(self.participant, self.until_ns).to_msg())

    def forever(self) -> None:
        self.permit(FOREVER_NS)
