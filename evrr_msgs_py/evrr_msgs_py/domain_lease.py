"""Run-scoped ROS domains: a process leases a domain id no other process of ours on this host
holds, so two runs (two evrr_jump jobs, a job beside a test suite) never see each other's
topics. A lease is an exclusive flock on <lock dir>/domain-<id>.lock, held by the open file
until the process ends (so a killed process frees its lease too). The lock dir is
$EVRR_DOMAIN_LOCK_DIR, else $XDG_RUNTIME_DIR/evrr-domains, else /tmp/evrr-domains-<uid>.

Only our processes take leases: a domain some other ROS program uses on this host is not
known here, which is why the range evrr_jump leases from (RUN_DOMAINS) stays above the ids
people give their robots by hand (0..99)."""

from __future__ import annotations

import fcntl
import os
from collections.abc import Iterable
from pathlib import Path
from typing import IO

from .ros_env import DOMAIN_ID_MAX

LOCK_DIR_VAR = "EVRR_DOMAIN_LOCK_DIR"
RUN_DOMAINS = range(200, DOMAIN_ID_MAX + 1)  # evrr_jump --domain-id auto


class DomainLeaseError(RuntimeError):
    """No domain id of the range is free."""


def lock_dir() -> Path:
    if os.environ.get(LOCK_DIR_VAR):
        return Path(os.environ[LOCK_DIR_VAR])
    runtime = os.environ.get("XDG_RUNTIME_DIR")
    if runtime and Path(runtime).is_dir():
        return Path(runtime) / "evrr-domains"
    return Path(f"/tmp/evrr-domains-{os.getuid()}")


class DomainLease:
    """One leased domain id; release() (or process exit) frees it."""

    def __init__(self, domain_id: int, handle: IO[str]) -> None:
        self.domain_id = domain_id
        self._handle: IO[str] | None = handle

    def release(self) -> None:
        if self._handle is not None:
            self._handle.close()  # closing the file drops the flock
            self._handle = None

    def __enter__(self) -> DomainLease:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def try_lease(domain_id: int) -> DomainLease | None:
    """The lease of exactly this id, or None when another process holds it."""
    directory = lock_dir()
    directory.mkdir(parents=True, exist_ok=True)
    handle = open(directory / f"domain-{domain_id}.lock", "a+")  # noqa: SIM115 - the lease
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        handle.close()
        return None
    handle.seek(0)
    handle.truncate()
    handle.write(f"{os.getpid()}\n")  # who holds it, for a curious human
    handle.flush()
    return DomainLease(domain_id, handle)


def lease_domain(candidates: Iterable[int] = RUN_DOMAINS) -> DomainLease:
    """The first free id of candidates; DomainLeaseError naming the range when none is."""
    ids = list(candidates)
    for domain_id in ids:
        lease = try_lease(domain_id)
        if lease is not None:
            return lease
    raise DomainLeaseError(f"no free ROS domain id in {ids[0]}..{ids[-1]} (every one is leased "
                           f"by a running process of ours; see {lock_dir()})")
