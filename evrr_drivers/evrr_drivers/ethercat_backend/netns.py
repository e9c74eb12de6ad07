"""The private link the tests and `ethercat.emulate` use: a veth pair with BOTH ends inside a
network namespace created for the purpose (nothing on the host's interfaces, no IP address,
IPv6 off so the kernel sends nothing of its own), and entering a namespace from one thread
(setns) to open a raw socket there: the socket stays in that namespace afterwards."""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import os
import re
import subprocess
import uuid
from collections.abc import Iterator
from dataclasses import dataclass

CLONE_NEWNET = 0x40000000
NETNS_PREFIX = "evrr-ecat-"
_IFNAME = re.compile(r"^[A-Za-z0-9_.-]{1,15}$")


class LinkError(RuntimeError):
    """The namespace link cannot be made (not root, no `ip`, ...): the message says what."""


CAP_NET_ADMIN, CAP_NET_RAW, CAP_SYS_ADMIN = 12, 13, 21  # linux/capability.h bits
# What each use needs: the master's raw socket; an emulated segment also makes a network
# namespace (unshare + bind mount: CAP_SYS_ADMIN) and a veth pair in it (CAP_NET_ADMIN).
_NEEDS = {False: {"CAP_NET_RAW": CAP_NET_RAW},
          True: {"CAP_NET_ADMIN": CAP_NET_ADMIN, "CAP_NET_RAW": CAP_NET_RAW,
                 "CAP_SYS_ADMIN": CAP_SYS_ADMIN}}


def effective_capabilities() -> int:
    """This process's effective capability set (CapEff of /proc/self/status; 0 unreadable)."""
    try:
        with open("/proc/self/status", encoding="ascii") as status:
            for line in status:
                if line.startswith("CapEff:"):
                    return int(line.split()[1], 16)
    except OSError:
        pass
    return 0


def missing_privileges(emulate: bool) -> list[str]:
    """What this process lacks for the ethercat backend ([] = nothing), by capability, not by
    uid: a root whose capabilities were dropped cannot open the socket either."""
    caps = effective_capabilities()
    needed = _NEEDS[bool(emulate)]
    lacking = [name for name, bit in needed.items() if not caps >> bit & 1]
    if not lacking:
        return []
    who = f"uid {os.geteuid()}, lacking {', '.join(lacking)}"
    if emulate:
        return [f"root ({who}): ethercat.emulate creates a network namespace and a veth pair "
                "and opens raw sockets in it"]
    return [f"root ({who}): the EtherCAT master sends raw Ethernet frames"]


def require_root(what: str) -> None:
    if os.geteuid() != 0:
        raise LinkError(f"{what} needs root (CAP_NET_ADMIN for network namespaces and veth "
                        f"links, CAP_NET_RAW for EtherCAT raw sockets); running as uid "
                        f"{os.geteuid()}")


def _ip(*args: str) -> None:
    try:
        done = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=10)
    except FileNotFoundError as exc:
        raise LinkError("the `ip` command (iproute2) is not installed") from exc
    if done.returncode:
        raise LinkError(f"ip {' '.join(args)}: {done.stderr.strip() or done.returncode}")


@dataclass
class NamespaceLink:
    """`ip netns add <netns>`, then a veth pair master_if <-> slave_if inside it, both up."""

    netns: str
    master_if: str
    slave_if: str

    @classmethod
    def unique(cls) -> NamespaceLink:
        tag = uuid.uuid4().hex[:8]
        return cls(NETNS_PREFIX + tag, "ecm" + tag, "ecs" + tag)

    def create(self) -> NamespaceLink:
        require_root("the EtherCAT namespace link")
        for name in (self.master_if, self.slave_if):
            if not _IFNAME.match(name):
                raise LinkError(f"interface name {name!r}: allowed 1..15 of [A-Za-z0-9_.-]")
        _ip("netns", "add", self.netns)
        try:
            for key in ("all", "default"):
                subprocess.run(["ip", "netns", "exec", self.netns, "sysctl", "-q", "-w",
                                f"net.ipv6.conf.{key}.disable_ipv6=1"],
                               capture_output=True, timeout=10, check=False)
            _ip("-n", self.netns, "link", "add", self.master_if, "type", "veth",
                "peer", "name", self.slave_if)
            for name in (self.master_if, self.slave_if):
                _ip("-n", self.netns, "link", "set", name, "up")
        except BaseException:
            self.delete()
            raise
        return self

    def delete(self) -> None:
        """Remove the namespace (and with it the veth pair). Idempotent."""
        subprocess.run(["ip", "netns", "delete", self.netns], capture_output=True, timeout=10,
                       check=False)

    def set_master_link(self, up: bool) -> None:
        """Take the master's end down (a cable pulled) or up again."""
        _ip("-n", self.netns, "link", "set", self.master_if, "up" if up else "down")

    def __enter__(self) -> NamespaceLink:
        return self.create()

    def __exit__(self, *exc: object) -> None:
        self.delete()


def netns_exists(name: str) -> bool:
    return os.path.exists(f"/run/netns/{name}")


@contextlib.contextmanager
def entered(netns: str | None) -> Iterator[None]:
    """Run the block with this thread in network namespace `netns` (None or '': as it is).
    Sockets opened inside stay in that namespace; the thread returns to its own after."""
    if not netns:
        yield
        return
    require_root(f"entering network namespace {netns!r}")
    libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    own = os.open("/proc/thread-self/ns/net", os.O_RDONLY)
    try:
        try:
            target = os.open(f"/run/netns/{netns}", os.O_RDONLY)
        except FileNotFoundError as exc:
            raise LinkError(f"network namespace {netns!r} does not exist "
                            f"(`ip netns list`)") from exc
        try:
            if libc.setns(target, CLONE_NEWNET) != 0:
                err = ctypes.get_errno()
                raise LinkError(f"setns({netns}): {os.strerror(err)}")
        finally:
            os.close(target)
        try:
            yield
        finally:
            if libc.setns(own, CLONE_NEWNET) != 0:
                raise LinkError("could not return to the original network namespace")
    finally:
        os.close(own)


def interface_addresses(ifname: str, netns: str = "") -> list[str]:
    """The IPv4 and global IPv6 addresses of an interface (link-local IPv6 is left out: the
    kernel gives it to any link). LinkError if the interface does not exist."""
    import json

    args = ["ip", "-j"] + (["-n", netns] if netns else []) + ["addr", "show", "dev", ifname]
    try:
        done = subprocess.run(args, capture_output=True, text=True, timeout=10)
    except FileNotFoundError as exc:
        raise LinkError("the `ip` command (iproute2) is not installed") from exc
    if done.returncode:
        raise LinkError(f"interface {ifname!r}"
                        + (f" in network namespace {netns!r}" if netns else "")
                        + f": {done.stderr.strip() or 'not found'}")
    out = []
    for link in json.loads(done.stdout or "[]"):
        for info in link.get("addr_info", []):
            if info.get("family") == "inet" or (info.get("family") == "inet6"
                                                 and info.get("scope") != "link"):
                out.append(f"{info.get('local')}/{info.get('prefixlen')}")
    return out
