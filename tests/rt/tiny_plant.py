"""A tiny cylinder model for the plant backend's tests, independent of pneuservo.plant (numpy only).

Linear valves beyond a ±0.4 V overlap (flow towards the supply or the atmosphere, in
proportion to the pressure difference), isothermal chambers, a viscously damped mass with
hard end stops; 4 Euler steps per 1 ms. It records what the runtime asked of it.
"""

import numpy as np

P_ATM, P_S, RT = 101325.0, 620e3, 287.0 * 293.0
A1, A2, L, V0 = 5.7e-4, 5.2e-4, 0.0508, 3e-6


class TinyPlant:
    def __init__(self, flow=0.002, period=None, fail_at=None, bad_at=None, bad_value=None, fail_close=False,
                 exit_at=None):
        self.flow = flow
        self.exit_at = exit_at
        if period is not None:
            self.period = period
        self.fail_at, self.bad_at, self.bad_value = fail_at, bad_at, bad_value
        self.fail_close = fail_close
        self.resets, self.writes = [], []
        self.closed = False
        self.reset(False)

    def reset(self, clamped):
        self.resets.append(clamped)
        self.clamped = clamped
        self.s = np.array([L / 2, 0.0, 3e5, (3e5 * A1 - P_ATM * (A1 - A2)) / A2])  # x, v, p1, p2
        self.k = 0

    def read(self):
        if self.exit_at is not None and self.k >= self.exit_at:
            raise SystemExit(7)  # a plant that ends the program from inside
        if self.bad_at is not None and self.k >= self.bad_at:
            return self.bad_value
        return self.s[0], self.s[2], self.s[3]

    def _flow(self, u, p):
        o = u - 5.0
        o = np.sign(o) * max(abs(o) - 0.4, 0.0)
        return self.flow * o * ((P_S - p) if o > 0 else (p - P_ATM)) / (P_S - P_ATM)

    def write(self, u1, u2):
        if self.fail_at is not None and self.k == self.fail_at:
            raise RuntimeError("the model's solver gave up")
        self.writes.append((u1, u2))
        x, v, p1, p2 = self.s
        for _ in range(4):
            h = 0.25e-3
            p1 += h * (RT * self._flow(u1, p1) - p1 * A1 * v) / (V0 + A1 * x)
            p2 += h * (RT * self._flow(u2, p2) + p2 * A2 * v) / (V0 + A2 * (L - x))
            if not self.clamped:
                v += h * (p1 * A1 - p2 * A2 - P_ATM * (A1 - A2) - 10.0 * v) / 0.1
                x += h * v
                if not 0.0 <= x <= L:
                    x, v = min(max(x, 0.0), L), 0.0
        self.s[:] = x, v, p1, p2
        self.k += 1

    def close(self):
        self.closed = True
        if self.fail_close:
            raise OSError("the model's log file could not be flushed")


#: the plants the factory made, newest last (the tests look at what the runtime asked of them)
MADE = []


def make_plant(**options):
    plant = TinyPlant(**options)
    MADE.append(plant)
    return plant


def not_a_plant():
    return object()


NOT_CALLABLE = 3
