"""Shared helpers for the EVRR-K tests: ROS domain ids, node subprocesses, topic probes."""
