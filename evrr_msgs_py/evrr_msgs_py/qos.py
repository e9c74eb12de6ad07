"""The QoS profiles of the contract: one place, named by what the data is."""

from __future__ import annotations

from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
)


def _keep_last(depth: int, reliability: ReliabilityPolicy = ReliabilityPolicy.RELIABLE,
               durability: DurabilityPolicy = DurabilityPolicy.VOLATILE) -> QoSProfile:
    # Every contract profile keeps the last `depth` samples; they differ in depth,
    # reliability and durability only.
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=reliability,
                      durability=durability)

# The driver's state stream: the source of truth the recorder must hold completely. A reliable
# keep-last writer overwrites samples a slow reader has not acknowledged, so the writer keeps
# 10 s of history (measured on 2 cores: with 100, 2 and once 495 of ~2600 samples lost by the
# recorder at load 6-8; with 1000, 1 of 2869 in CI, the monitor then ~1 s behind the stream).
STATE_STREAM = _keep_last(10000)
# Commands answering a state: the newest wins, but every one is recorded, so reliable with the
# same 10 s of history for a recorder that falls behind.
COMMAND_STREAM = _keep_last(10000)
# The controller's intake of the state stream: every state in order (take-off is detected on
# the sample), but a controller more than 100 ms behind drops the oldest instead of answering
# ever older states the driver would discard anyway.
STATE_INTAKE = _keep_last(100)
# The driver's own intake of the command stream: only the newest command counts, so a lagging
# executor must not hand over stale commands oldest-first (measured, separate processes on a
# loaded 2-core host: p99 command age 105 ms at depth 100, 5-16 ms at depth 1). Reliable like
# the publisher, so it matches COMMAND_STREAM.
COMMAND_INTAKE = _keep_last(1)
# Derived 1 kHz quantities for display: a dropped sample is harmless (sensor-data style).
SENSOR_DATA = _keep_last(10, ReliabilityPolicy.BEST_EFFORT)
# Latched state: a late subscriber gets the newest value(s).
LATCHED = _keep_last(10, durability=DurabilityPolicy.TRANSIENT_LOCAL)
LATCHED_SINGLE = _keep_last(1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
# Lockstep permits (evrr_msgs_py.lockstep): the newest bound of each participant counts; a
# driver that matches late still gets them.
LOCKSTEP = _keep_last(100, durability=DurabilityPolicy.TRANSIENT_LOCAL)
# /clock as rclpy's TimeSource subscribes to it: only the newest time matters.
CLOCK = _keep_last(1, ReliabilityPolicy.BEST_EFFORT)
# Operator requests (enable, start a jump): none may be lost.
REQUEST = _keep_last(10)
# Writers whose every sample is waited for (Publisher.wait_for_all_acked) before the next
# one, in lockstep: with one sample of history Fast DDS piggybacks a heartbeat on each write
# (its history is full), so readers acknowledge within a round trip instead of at the next
# periodic heartbeat (3 s). Compatible with the contract profiles above (depth is not part of
# QoS matching).
ACKED_REQUEST = _keep_last(1)
ACKED_LATCHED = LATCHED_SINGLE
DIAGNOSTICS = REQUEST


def late_joining(profile: QoSProfile) -> QoSProfile:
    """The profile made transient-local, for the 1 kHz streams on the lockstep clock: the clock
    may start before a participant's reader has matched the writer, and such a reader then
    still gets the stream from its first sample (writer and readers both use it; a volatile
    reader matches it too). Not on real time: a transient-local reader joining a running
    stream is served 10 s of history first, by reliable repair, and lags for seconds."""
    return QoSProfile(history=profile.history, depth=profile.depth,
                      reliability=profile.reliability,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)
