"""The network rule: a run keeps every DDS packet on this host.

Capture test: a publisher/subscriber pair runs while tcpdump captures UDP with a port of 7400
and up (DDS's port range) on every non-loopback interface that is up; an interface that is down
cannot carry a packet and is checked to stay down. Each captured datagram is classified: RTPS
(payload starts with b'RTPS') whose port belongs to our ROS domain (7400 + 250 * id .. +249) is
ours and must not exist; other RTPS (another ROS user on this machine) is reported; other UDP
(DNS answers to ephemeral ports, ...) is ignored -- other programs talk on the network too.

Positive controls, in the same run:
- loopback: the same capture and classifier on 'lo' must find our domain's RTPS (discovery
  always travels over UDP, even when Fast DDS moves the data through shared memory);
- a non-loopback interface: a veth pair whose far end lives in a private network namespace
  (nothing beyond it); a hand-made RTPS datagram sent from the namespace to our domain's port
  must be captured on the near end and counted as ours, and nothing else there.
  (A datagram to one of eth0's own addresses would travel through 'lo', and anything sent out
  of eth0 would reach other hosts, so neither is a valid control.)
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import struct
import subprocess
import sys
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from evrr_msgs_py import ros_env as evrr_ros_env
from evrr_msgs_py import topics

TCPDUMP = shutil.which("tcpdump")
IP = shutil.which("ip")
IFF_UP = 0x1
CAPTURE_FILTER = "udp and portrange 7400-65535"
CONTROL_PACKETS = 3


# --------------------------------------------------------------------------- pcap reading
@dataclass
class Datagram:
    src_port: int
    dst_port: int
    payload: bytes


def read_udp(path: Path) -> list[Datagram]:
    """UDP datagrams of a pcap file (Ethernet, Linux cooked v1/v2 or raw IP link types)."""
    data = path.read_bytes()
    if len(data) < 24:
        return []
    magic = data[:4]
    endian = "<" if magic in (b"\xd4\xc3\xb2\xa1", b"\x4d\x3c\xb2\xa1") else ">"
    linktype = struct.unpack(endian + "I", data[20:24])[0] & 0x0FFFFFFF
    link_header = {1: 14, 113: 16, 276: 20, 101: 0, 12: 0}.get(linktype)
    if link_header is None:
        raise ValueError(f"{path}: link type {linktype} not handled")
    out, pos = [], 24
    while pos + 16 <= len(data):
        caplen = struct.unpack(endian + "I", data[pos + 8:pos + 12])[0]
        frame = data[pos + 16:pos + 16 + caplen]
        pos += 16 + caplen
        if linktype == 1 and frame[12:14] == b"\x81\x00":  # VLAN tag
            frame = frame[:12] + frame[16:]
        ip = frame[link_header:]
        if not ip:
            continue
        version = ip[0] >> 4
        if version == 4 and ip[9] == 17:
            udp = ip[(ip[0] & 0x0F) * 4:]
        elif version == 6 and ip[6] == 17:
            udp = ip[40:]
        else:
            continue  # IPv6 extension headers / fragments: not produced by DDS here
        if len(udp) >= 8:
            src, dst = struct.unpack("!HH", udp[:4])
            out.append(Datagram(src, dst, udp[8:]))
    return out


def domain_of_port(port: int) -> int | None:
    return (port - 7400) // 250 if port >= 7400 else None


@dataclass
class Verdict:
    ours: int = 0  # RTPS of our domain
    foreign_rtps: dict[int | None, int] = field(default_factory=dict)
    other_udp: int = 0


def classify(datagrams: list[Datagram], domain: int) -> Verdict:
    v = Verdict()
    for d in datagrams:
        if not d.payload.startswith(b"RTPS"):
            v.other_udp += 1
        elif domain in (domain_of_port(d.src_port), domain_of_port(d.dst_port)):
            v.ours += 1
        else:
            key = domain_of_port(d.dst_port)
            v.foreign_rtps[key] = v.foreign_rtps.get(key, 0) + 1
    return v


# --------------------------------------------------------------------------- capture plumbing
class Capture:
    def __init__(self, iface: str, out_dir: Path) -> None:
        self.iface = iface
        self.pcap = out_dir / f"{iface}.pcap"
        self.log = out_dir / f"{iface}.tcpdump.log"
        with open(self.log, "wb") as log:
            self.proc = subprocess.Popen(
                [TCPDUMP, "-i", iface, "-n", "-U", "-s", "256", "-w", str(self.pcap),
                 CAPTURE_FILTER], stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
            )

    def wait_listening(self, timeout: float = 10.0) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            text = self.log.read_text(errors="replace")
            if "listening on" in text:
                return
            if self.proc.poll() is not None:
                break
            time.sleep(0.02)
        text = self.log.read_text(errors="replace")
        if "ermission" in text or "not permitted" in text:
            pytest.skip(f"tcpdump may not capture here: {text.strip()}")
        raise AssertionError(f"tcpdump on {self.iface} did not start: {text}")

    def stop(self) -> list[Datagram]:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            self.proc.wait(timeout=10)
        return read_udp(self.pcap)


def interfaces() -> dict[str, bool]:
    """Every interface except lo -> whether it is up (IFF_UP)."""
    result = {}
    for entry in sorted(Path("/sys/class/net").iterdir()):
        if entry.name != "lo":
            result[entry.name] = bool(int((entry / "flags").read_text(), 16) & IFF_UP)
    return result


class ControlLink:
    """A veth pair: near end on this host, far end in a private network namespace."""

    def __init__(self, tag: int) -> None:
        self.netns = f"evrr_ctl{tag}"
        self.near, self.far = f"evrr{tag}a", f"evrr{tag}b"
        self.near_ip, self.far_ip = "169.254.77.1", "169.254.77.2"
        self._created = False

    def create(self) -> bool:
        steps = [
            ["netns", "add", self.netns],
            ["link", "add", self.near, "type", "veth", "peer", "name", self.far],
            ["link", "set", self.far, "netns", self.netns],
            ["addr", "add", f"{self.near_ip}/30", "dev", self.near],
            ["link", "set", self.near, "up"],
            ["-n", self.netns, "addr", "add", f"{self.far_ip}/30", "dev", self.far],
            ["-n", self.netns, "link", "set", self.far, "up"],
        ]
        self._created = True
        for step in steps:
            if subprocess.run([IP, *step], capture_output=True).returncode != 0:
                return False
        return True

    def send_rtps(self, port: int, count: int) -> None:
        # RTPS header: magic, version 2.3, vendor id, 12-byte GUID prefix; no submessage,
        # so a DDS participant that receives it ignores it.
        packet = b"RTPS\x02\x03\x01\x0f" + b"EVRR-CONTROL"
        code = (
            "import socket,sys;s=socket.socket(socket.AF_INET,socket.SOCK_DGRAM);"
            f"[s.sendto({packet!r},('{self.near_ip}',{port})) for _ in range({count})]"
        )
        subprocess.run([IP, "netns", "exec", self.netns, sys.executable, "-c", code],
                       check=True, capture_output=True, timeout=30)

    def remove(self) -> None:
        if self._created:
            subprocess.run([IP, "link", "del", self.near], capture_output=True)
            subprocess.run([IP, "netns", "del", self.netns], capture_output=True)


# --------------------------------------------------------------------------- the test
@pytest.mark.skipif(TCPDUMP is None, reason="tcpdump not installed (ros2_ws/evrr setup installs it)")
def test_no_dds_packet_on_any_non_loopback_interface(node_process, ros_domain, tmp_path) -> None:
    if os.geteuid() != 0:
        pytest.skip("capturing needs root (CAP_NET_RAW)")
    control = ControlLink(os.getpid() % 10000) if IP else None
    control_ok = bool(control and control.create())
    captures: dict[str, Capture] = {}
    try:
        before = interfaces()
        up = [name for name, is_up in before.items() if is_up]
        for name in [*up, "lo"]:
            captures[name] = Capture(name, tmp_path)
        for cap in captures.values():
            cap.wait_listening()

        spec = topics.MOTOR_STATE.name
        out = tmp_path / "received.json"
        sub = node_process([sys.executable, "-m", "tests.support.contract_sub", "--topics", spec,
                            "--count", "3000", "--out", str(out), "--timeout", "60"], name="sub")
        assert sub.wait_for_output("READY", 30), sub.output()
        pub = node_process([sys.executable, "-m", "tests.support.contract_pub", "--topics", spec,
                            "--count", "3000", "--linger", "0"], name="pub")
        if control_ok:
            control.send_rtps(7400 + 250 * ros_domain + 249, CONTROL_PACKETS)
        assert pub.wait(60) == 0, pub.output()
        assert sub.wait(60) == 0, sub.output()
        time.sleep(0.5)  # stragglers (participant-gone announcements) still get captured
        verdicts = {name: classify(cap.stop(), ros_domain) for name, cap in captures.items()}
        after = interfaces()
    finally:
        for cap in captures.values():
            cap.stop()
        if control:
            control.remove()

    print({name: vars(v) for name, v in verdicts.items()}, "down:", [n for n, u in before.items()
                                                                       if not u])
    lo = verdicts.pop("lo")
    assert lo.ours > 0, "no RTPS of our domain seen on lo: the capture or classifier is broken"
    if control_ok:
        near = verdicts.pop(control.near)
        assert near.ours == CONTROL_PACKETS, (
            f"control: {CONTROL_PACKETS} RTPS datagrams sent over {control.near}, saw {near.ours}"
        )
    else:
        warnings.warn("no veth/netns control (needs `ip netns`): only the loopback control ran",
                      stacklevel=1)
    for name, was_up in before.items():
        if not was_up and name in after:
            assert not after[name], f"{name} came up during the run and was not captured"
    leaks = {name: v.ours for name, v in verdicts.items() if v.ours}
    assert not leaks, f"DDS packets of domain {ros_domain} left on {leaks}"
    assert verdicts, "no non-loopback interface was up"  # else the test shows nothing
    foreign = {name: v.foreign_rtps for name, v in verdicts.items() if v.foreign_rtps}
    if foreign:
        warnings.warn(f"RTPS of other DDS users seen (domain: count): {foreign}", stacklevel=1)


def test_pcap_classifier_on_known_datagrams(tmp_path) -> None:
    """The reader/classifier work on a pcap written here (Ethernet + IPv4 + UDP)."""
    def frame(src: int, dst: int, payload: bytes) -> bytes:
        udp = struct.pack("!HHHH", src, dst, 8 + len(payload), 0) + payload
        ip = struct.pack("!BBHHHBBH4s4s", 0x45, 0, 20 + len(udp), 0, 0, 64, 17, 0,
                         socket.inet_aton("10.0.0.1"), socket.inet_aton("10.0.0.2"))
        return b"\x00" * 12 + b"\x08\x00" + ip + udp

    frames = [frame(40000, 7400 + 250 * 7 + 1, b"RTPS\x02\x03"),  # ours (domain 7)
              frame(7400 + 250 * 7 + 11, 45000, b"RTPS\x02\x03"),  # ours, by source port
              frame(40000, 7400 + 250 * 3, b"RTPS\x02\x03"),  # domain 3: foreign
              frame(53, 40000, b"\x12\x34 dns answer")]  # not DDS
    pcap = struct.pack("<IHHiIII", 0xA1B2C3D4, 2, 4, 0, 0, 65535, 1)
    for f in frames:
        pcap += struct.pack("<IIII", 0, 0, len(f), len(f)) + f
    path = tmp_path / "known.pcap"
    path.write_bytes(pcap)
    v = classify(read_udp(path), domain=7)
    assert (v.ours, v.foreign_rtps, v.other_udp) == (2, {3: 1}, 1)


# --------------------------------------------------------------------------- ros_env unit
def test_localhost_is_applied_unless_the_user_chose() -> None:
    env: dict[str, str] = {}
    evrr_ros_env.apply_network_defaults(env)
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    empty = {"ROS_AUTOMATIC_DISCOVERY_RANGE": ""}
    assert evrr_ros_env.apply_network_defaults(empty)["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    for chosen in ("SUBNET", "OFF", "SYSTEM_DEFAULT", "LOCALHOST"):
        env = {"ROS_AUTOMATIC_DISCOVERY_RANGE": chosen}
        assert evrr_ros_env.apply_network_defaults(env)["ROS_AUTOMATIC_DISCOVERY_RANGE"] == chosen


def test_child_environment_keeps_the_rule_and_sets_the_domain() -> None:
    child = evrr_ros_env.child_environment({"PATH": "/bin"}, domain_id=42)
    assert child == {"PATH": "/bin", "ROS_DOMAIN_ID": "42", "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    base = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"}
    assert evrr_ros_env.child_environment(base)["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SUBNET"
    assert base == {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"}  # the caller's mapping untouched


@pytest.mark.parametrize("value", ["localhost", "BOGUS", "LOCAL HOST", "0", "SUBNET,OFF"])
def test_bad_discovery_range_is_rejected_naming_allowed_values(value) -> None:
    with pytest.raises(evrr_ros_env.RosEnvironmentError,
                       match=r"ROS_AUTOMATIC_DISCOVERY_RANGE=.*allowed OFF, LOCALHOST, SUBNET"):
        evrr_ros_env.apply_network_defaults({"ROS_AUTOMATIC_DISCOVERY_RANGE": value})


@pytest.mark.parametrize("value,ok", [("0", True), ("232", True), ("233", False), ("-1", False),
                                      ("1e2", False), ("abc", False), ("", True)])
def test_domain_id_limits(value: str, ok: bool) -> None:
    env = {"ROS_DOMAIN_ID": value, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
    if ok:
        evrr_ros_env.validate_environment(env)
    else:
        with pytest.raises(evrr_ros_env.RosEnvironmentError, match=r"ROS_DOMAIN_ID=.*0\.\.232"):
            evrr_ros_env.validate_environment(env)
