"""The HIL packets: fixed-size little-endian structs, one command and one measurement per period.

docs/protocol.md is the specification (version :data:`VERSION`): layouts, flags, the session,
timing and error rules, worked examples.

Every packet starts with ``magic`` (the bytes ``PNSV``), ``version`` and ``type``. The two
real-time packets have a fixed size:

* **CMD** (client → plant, 40 B) ``<IHHIIqdd``: magic, version, type, ``seq`` (the index of
  the sample this command answers), flags (:data:`CMD_SAFE`, :data:`CMD_STOP`), ``t_send_ns``
  (client clock, echoed back for the round-trip time), ``u1``, ``u2`` (V).
* **MEAS** (plant → client, 152 B) ``<IHHIIqq3d8d4d``: magic, version, type, ``seq`` (sample
  index), flags (:class:`~pneuservo.rt.io.StatusFlag`), ``t_echo_ns`` (the ``t_send_ns`` of
  the last command received), ``t_plant_ns`` (plant clock at sampling), the measured
  ``x, p1, p2``, the plant truth (:data:`~pneuservo.rt.io.TRUTH_NAMES`), and the inputs the
  plant applied during the previous period (``u1, u2, f_ext, p_supply``).

Session set-up is not real time and carries JSON after a 12-byte header: **RESET** (the
scenario the plant emulates, its purpose, optional test fault rules), **ACK** (accepted or
the reason not, the period, the mode, the watchdog), **BYE** (end of session).
Echoing ``seq`` detects loss, duplication and reordering; a packet of the wrong size,
magic or version is malformed and dropped.
"""

from __future__ import annotations

import json
import struct
from typing import Any

__all__ = ["MAGIC", "VERSION", "CMD", "MEAS", "RESET", "ACK", "BYE", "CMD_SAFE", "CMD_STOP", "CMD_STRUCT",
           "MEAS_STRUCT", "CONTROL_HEADER", "pack_control", "unpack_control", "packet_type", "MAX_DATAGRAM",
           "ipv4_address"]

MAGIC = int.from_bytes(b"PNSV", "little")
VERSION = 1

CMD, MEAS, RESET, ACK, BYE = 1, 2, 3, 4, 5

#: CMD flags
CMD_SAFE = 1  #: the client is in the safe state (u1 = u2 = 5 V)
CMD_STOP = 2  #: last command of the session

CMD_STRUCT = struct.Struct("<IHHIIqdd")  # 40 bytes
MEAS_STRUCT = struct.Struct("<IHHIIqq3d8d4d")  # 152 bytes
CONTROL_HEADER = struct.Struct("<IHHI")
#: largest datagram either side sends (a RESET with a scenario), bytes
MAX_DATAGRAM = 65_000


def ipv4_address(host: str) -> str:
    """The IPv4 address of ``host`` (a name or a dotted address), resolved once: the HIL protocol and the live feed
    run over UDP on IPv4.

    Raises
    ------
    OSError
        ``host`` is empty, an IPv6 address (also as ``[::1]``) or cannot be resolved; the message says which (no
        option name: the caller adds it).
    """
    import ipaddress
    import socket

    if host.startswith("[") and host.endswith("]"):  # the bracketed IPv6 form, [::1]
        host = host[1:-1]
    if not host.strip():
        raise OSError("no host given: give an IPv4 address or a host name")
    try:
        if ipaddress.ip_address(host).version == 6:
            raise OSError(f"{host} is an IPv6 address; the UDP links run over IPv4: give an IPv4 address or a host name")
    except ValueError:  # a host name
        pass
    try:
        return socket.gethostbyname(host)
    except (OSError, UnicodeError) as exc:
        raise OSError(f"cannot resolve {host!r} ({getattr(exc, 'strerror', None) or exc})") from None


def packet_type(data: bytes | memoryview, size: int) -> int:
    """The type of a received datagram of ``size`` bytes, or 0 if it is malformed (wrong magic,
    version, or a fixed-size packet of the wrong size)."""
    if size < CONTROL_HEADER.size:
        return 0
    magic, version, kind, _ = CONTROL_HEADER.unpack_from(data)
    if magic != MAGIC or version != VERSION:
        return 0
    if kind == CMD and size != CMD_STRUCT.size:
        return 0
    if kind == MEAS and size != MEAS_STRUCT.size:
        return 0
    if kind not in (CMD, MEAS, RESET, ACK, BYE):
        return 0
    return kind


def pack_control(kind: int, session: int, body: dict[str, Any]) -> bytes:
    """A RESET / ACK / BYE datagram: header + JSON body."""
    payload = json.dumps(body, separators=(",", ":")).encode()
    if CONTROL_HEADER.size + len(payload) > MAX_DATAGRAM:
        raise ValueError(f"control packet of {len(payload)} bytes exceeds {MAX_DATAGRAM}")
    return CONTROL_HEADER.pack(MAGIC, VERSION, kind, session & 0xFFFFFFFF) + payload


def unpack_control(data: bytes | memoryview, size: int) -> tuple[int, int, dict[str, Any]]:
    """``(kind, session, body)`` of a control datagram; raises ValueError if it is not one."""
    kind = packet_type(data, size)
    if kind not in (RESET, ACK, BYE):
        raise ValueError("not a control packet")
    _, _, _, session = CONTROL_HEADER.unpack_from(data)
    raw = bytes(data[CONTROL_HEADER.size:size])
    body = json.loads(raw.decode()) if raw else {}
    if not isinstance(body, dict):
        raise ValueError("control packet body is not a JSON object")
    return kind, session, body
