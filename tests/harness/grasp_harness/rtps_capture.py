"""A small RTPS capture for diagnosing DDS interop (no tcpdump or Wireshark needed): reads every
UDP datagram on one interface with a raw AF_PACKET socket (root) and prints, one line each, the
reliability submessages between user endpoints (DATA, DATA_FRAG, HEARTBEAT, ACKNACK, GAP,
NACK_FRAG) with the time since the capture started, the sender's GUID prefix and the entity ids;
built-in (discovery) endpoints are left out unless --builtin.

    sudo python -m grasp_harness.rtps_capture [--iface lo] [--seconds 10] [--builtin]

How the preemptive-ACKNACK defect (third_party/patches/rustdds/0003) was seen with it: an rclpy
node latches /tf_static, the node starts, and the capture shows the node's reader's ACKNACK (no
final flag, an empty readerSNState) and when the Fast DDS writer's HEARTBEAT follows.
"""

from __future__ import annotations

import argparse
import socket
import struct
import sys
import time

ETH_P_ALL = 0x0003
KINDS = {0x06: "ACKNACK", 0x07: "HEARTBEAT", 0x08: "GAP", 0x15: "DATA", 0x16: "DATA_FRAG",
         0x12: "NACK_FRAG", 0x13: "HEARTBEAT_FRAG", 0x0E: "INFO_DST", 0x09: "INFO_TS"}


def _entity(raw: bytes) -> str:
    return raw.hex()


def _builtin(entity: bytes) -> bool:
    # entityKind's two high bits: 11 built-in, 00 user-defined
    return entity != b"\0\0\0\0" and (entity[3] & 0xC0) == 0xC0


def _sn(data: bytes, offset: int, fmt: str) -> int:
    high, low = struct.unpack_from(fmt + "iI", data, offset)
    return (high << 32) | low


def submessages(rtps: bytes):
    """(kind id, flags, body) of each submessage of one RTPS message."""
    offset = 20
    while offset + 4 <= len(rtps):
        kind, flags = rtps[offset], rtps[offset + 1]
        fmt = "<" if flags & 1 else ">"
        (length,) = struct.unpack_from(fmt + "H", rtps, offset + 2)
        body_end = len(rtps) if length == 0 else offset + 4 + length
        yield kind, flags, fmt, rtps[offset + 4:body_end]
        offset = body_end


def describe(kind: int, flags: int, fmt: str, body: bytes) -> tuple[str, bool] | None:
    """A line for a reliability submessage, and whether both entities are built-in."""
    name = KINDS.get(kind)
    if name in ("ACKNACK", "HEARTBEAT", "GAP") and len(body) >= 8:
        reader, writer = body[0:4], body[4:8]
        builtin = _builtin(reader) or _builtin(writer)
        if name == "ACKNACK":
            base = _sn(body, 8, fmt)
            (num_bits,) = struct.unpack_from(fmt + "I", body, 16)
            words = (num_bits + 31) // 32
            bitmap = struct.unpack_from(fmt + f"{words}I", body, 20) if words else ()
            requested = [base + i for i in range(num_bits) if bitmap[i // 32] & (1 << (31 - i % 32))]
            final = bool(flags & 2)
            return (f"ACKNACK   reader {_entity(reader)} -> writer {_entity(writer)} base {base} "
                    f"requested {requested} final {final}"), builtin
        if name == "HEARTBEAT":
            first, last = _sn(body, 8, fmt), _sn(body, 16, fmt)
            return (f"HEARTBEAT writer {_entity(writer)} -> reader {_entity(reader)} first {first} last {last} "
                    f"final {bool(flags & 2)}"), builtin
        return f"GAP       writer {_entity(writer)} -> reader {_entity(reader)} start {_sn(body, 8, fmt)}", builtin
    if name == "NACK_FRAG" and len(body) >= 28:
        reader, writer = body[0:4], body[4:8]
        (base, num_bits) = struct.unpack_from(fmt + "II", body, 16)
        return (f"NACK_FRAG reader {_entity(reader)} -> writer {_entity(writer)} sn {_sn(body, 8, fmt)} "
                f"fragments from {base}, {num_bits} bits"), _builtin(reader) or _builtin(writer)
    if name in ("DATA", "DATA_FRAG") and len(body) >= 20:
        reader, writer = body[4:8], body[8:12]
        return (f"{name:<9} writer {_entity(writer)} -> reader {_entity(reader)} sn {_sn(body, 12, fmt)} "
                f"({len(body)} bytes)"), _builtin(writer)
    return None


def udp_payload(frame: bytes) -> tuple[int, int, bytes] | None:
    """(source port, destination port, payload) of an Ethernet/IPv4/UDP frame."""
    if len(frame) < 42 or frame[12:14] != b"\x08\x00":
        return None
    ip = frame[14:]
    header = (ip[0] & 0x0F) * 4
    if ip[9] != 17:
        return None
    sport, dport = struct.unpack_from(">HH", ip, header)
    return sport, dport, ip[header + 8:]


def capture(iface: str, seconds: float, builtin: bool, out=sys.stdout) -> None:
    sock = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(ETH_P_ALL))
    sock.bind((iface, 0))
    sock.settimeout(0.2)
    started = time.monotonic()
    while time.monotonic() - started < seconds:
        try:
            frame, address = sock.recvfrom(70000)
        except socket.timeout:
            continue
        if address[2] == socket.PACKET_OUTGOING and iface == "lo":
            continue  # loopback shows each datagram twice
        udp = udp_payload(frame)
        if udp is None or not udp[2].startswith(b"RTPS"):
            continue
        sport, dport, rtps = udp
        prefix = rtps[8:20].hex()
        for kind, flags, fmt, body in submessages(rtps):
            line = describe(kind, flags, fmt, body)
            if line and (builtin or not line[1]):
                print(f"{time.monotonic() - started:8.3f} s {prefix[:8]}.. {sport}->{dport} {line[0]}", file=out, flush=True)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--iface", default="lo")
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--builtin", action="store_true", help="also the discovery endpoints' traffic")
    args = parser.parse_args(argv)
    capture(args.iface, args.seconds, args.builtin)
    return 0


if __name__ == "__main__":
    sys.exit(main())
