"""A HIL plant server written from docs/protocol.md alone: Python's standard library, no pneuservo.

The plant is crude on purpose: a 1 kg rod between two isothermal chambers, each valve a
linear orifice to supply (command above 5 V) or to atmosphere (below), Euler steps of 0.1 ms.
Lockstep mode only. Replace ``Cylinder`` with your own model or a gateway to your rig.

    python examples/hil_plant_server.py --port 47800
    pneuservo hil check 127.0.0.1:47800
    pneuservo run position_adaptive --io examples/io_udp_own_server.toml --set calibration=none
"""

import argparse
import json
import math
import select
import socket
import struct
import time

HEADER, CMD, MEAS = struct.Struct("<IHHI"), struct.Struct("<IHHIIqdd"), struct.Struct("<IHHIIqq3d8d4d")
MAGIC, VERSION = 0x56534E50, 1
T_CMD, T_MEAS, T_RESET, T_ACK, T_BYE = 1, 2, 3, 4, 5
CMD_SAFE, CMD_STOP = 1, 2
FLAG_WATCHDOG, FLAG_END, FLAG_RETRANSMITTED = 1, 4, 8
NAN = float("nan")


class Cylinder:
    """x (m), v (m/s), p1, p2 (Pa abs); ``step`` applies u1, u2 (V) for one period T (s)."""

    STROKE, A1, A2, V_DEAD, MASS, DAMPING = 0.0508, 5.72e-4, 5.225e-4, 3e-6, 1.0, 50.0
    PS, PA, RT, ORIFICE = 620e3, 101325.0, 287.0 * 293.0, 5e-9  # supply, atmosphere (Pa), R·T (J/kg), kg/(s·Pa)

    def __init__(self, clamped: bool):
        self.clamped, self.x, self.v, self.p1 = clamped, self.STROKE / 2, 0.0, 214.7e3
        self.p2 = (self.p1 * self.A1 - self.PA * (self.A1 - self.A2)) / self.A2  # the rod at rest

    def flow(self, u: float, p: float) -> float:
        s = max(-1.0, min(1.0, (u - 5.0) / 5.0))
        return self.ORIFICE * s * ((self.PS - p) if s > 0 else (p - self.PA))

    def step(self, u1: float, u2: float, period: float) -> None:
        h = period / 10
        for _ in range(10):
            v1, v2 = self.V_DEAD + self.A1 * self.x, self.V_DEAD + self.A2 * (self.STROKE - self.x)
            force = self.p1 * self.A1 - self.p2 * self.A2 - self.PA * (self.A1 - self.A2) - self.DAMPING * self.v
            self.p1 += h * (self.RT * self.flow(u1, self.p1) - self.p1 * self.A1 * self.v) / v1
            self.p2 += h * (self.RT * self.flow(u2, self.p2) + self.p2 * self.A2 * self.v) / v2
            if not self.clamped:  # the deadband calibration clamps the rod at mid-stroke
                self.v += h * force / self.MASS
                self.x += h * self.v
                if not 0.0 <= self.x <= self.STROKE:
                    self.x, self.v = min(max(self.x, 0.0), self.STROKE), 0.0


def measurement(plant: Cylinder, k: int, flags: int, t_echo: int, prev: tuple) -> bytes:
    truth = (plant.x, plant.v, plant.p1, plant.p2, NAN, NAN, NAN, NAN)  # spools not modelled: unknown
    return MEAS.pack(MAGIC, VERSION, T_MEAS, k, flags, t_echo, time.monotonic_ns(), plant.x, plant.p1, plant.p2,
                     *truth, *prev)


def session(sock, peer, nonce: int, ack: bytes, plant: Cylinder, samples: int, period: float, watchdog: int,
            session_timeout: float = 5.0):
    """One lockstep session; returns the RESET that ended it (the client's next session) or None."""
    k, flags, t_echo, prev, safe = 0, 0, 0, (NAN,) * 4, False
    last = measurement(plant, k, flags, t_echo, prev)
    sock.sendto(last, peer)  # measurement 0, unprompted
    last_command = time.monotonic()
    while True:
        wait = last_command + (session_timeout if flags & FLAG_WATCHDOG else watchdog * period)
        if not select.select([sock], [], [], max(0.0, wait - time.monotonic()))[0]:
            if flags & FLAG_WATCHDOG:
                return None  # the client is gone
            flags |= FLAG_WATCHDOG  # silent too long: both valves to 5 V for the rest of the session
            continue
        data, sender = sock.recvfrom(65000)
        if sender != peer or len(data) < 12 or HEADER.unpack_from(data)[:2] != (MAGIC, VERSION):
            continue  # another client, or malformed
        kind = HEADER.unpack_from(data)[2]
        if kind == T_RESET:
            if HEADER.unpack_from(data)[3] != nonce:
                return data, sender  # the client's next session
            sock.sendto(ack, peer)  # our ACK was lost: the same session goes on
        elif kind == T_BYE:
            return None
        elif kind == T_CMD and len(data) == CMD.size:
            _, _, _, seq, cmd_flags, t_send, u1, u2 = CMD.unpack(data)
            last_command, t_echo = time.monotonic(), t_send
            safe = safe or bool(cmd_flags & CMD_SAFE)
            if seq == k:
                if safe or flags & FLAG_WATCHDOG or not (math.isfinite(u1) and math.isfinite(u2)):
                    u1 = u2 = 5.0
                u1, u2 = min(max(u1, 0.0), 10.0), min(max(u2, 0.0), 10.0)
                prev = (u1, u2, 0.0, plant.PS)  # what the valves got, the external force and the supply
                plant.step(u1, u2, period)
                k += 1
                last = measurement(plant, k, flags | (FLAG_END if k >= samples else 0), t_echo, prev)
                sock.sendto(last, peer)
                if cmd_flags & CMD_STOP:
                    return None
            elif seq < k:  # a repeated command: the same answer, flagged
                retransmitted = struct.unpack_from("<I", last, 12)[0] | FLAG_RETRANSMITTED
                sock.sendto(last[:12] + struct.pack("<I", retransmitted) + last[16:], peer)


def serve(sock: socket.socket, period: float, watchdog: int) -> None:
    count, pending = 0, None
    while True:
        data, peer = pending or sock.recvfrom(65000)
        pending = None
        if len(data) < 12 or HEADER.unpack_from(data)[:3] != (MAGIC, VERSION, T_RESET):
            continue  # malformed, or not a RESET: no session to speak of
        nonce = HEADER.unpack_from(data)[3]
        try:
            body = json.loads(data[12:].decode())
            if body.get("faults"):
                raise ValueError("this server takes no fault rules")
            samples, clamped = round(float(body["scenario"]["duration"]) / period), bool(body.get("learning"))
        except (ValueError, KeyError, TypeError, AttributeError) as exc:
            refusal = {"ok": False, "error": f"cannot serve this RESET: {exc!r}"}
            sock.sendto(HEADER.pack(MAGIC, VERSION, T_ACK, nonce) + json.dumps(refusal).encode(), peer)
            continue
        count += 1
        ack = HEADER.pack(MAGIC, VERSION, T_ACK, nonce) + json.dumps(
            {"ok": True, "session": count, "mode": "lockstep", "period": period, "samples": samples,
             "watchdog_periods": watchdog}).encode()
        sock.sendto(ack, peer)
        pending = session(sock, peer, nonce, ack, Cylinder(clamped), samples, period, watchdog)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--port", type=int, default=47800, help="UDP port (0: any free port)")
    ap.add_argument("--period", type=float, default=0.001, help="control period, s (the client's rig's)")
    ap.add_argument("--watchdog", type=int, default=200, help="silent periods before the valves go to 5 V")
    args = ap.parse_args()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind((args.host, args.port))
    print(f"example HIL plant server listening on udp://{sock.getsockname()[0]}:{sock.getsockname()[1]} "
          f"(lockstep, watchdog {args.watchdog} periods)", flush=True)
    try:
        serve(sock, args.period, args.watchdog)
    except KeyboardInterrupt:
        pass


if __name__ == "__main__":
    main()
