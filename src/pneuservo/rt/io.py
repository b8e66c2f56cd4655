"""One I/O interface for every backend, and the registry that finds a backend by name.

The lifecycle follows ros2_control's hardware interface: :meth:`IOBackend.open` (connect,
configure channels, arm a device watchdog, both valves to 5 V), :meth:`~IOBackend.start`
(start the sample clock or the session), then once per period :meth:`~IOBackend.read` →
controller → :meth:`~IOBackend.write`, and :meth:`~IOBackend.stop` / :meth:`~IOBackend.close`.
:meth:`~IOBackend.safe` sets both valves to :data:`~pneuservo.constants.SAFE_COMMAND` (5 V:
spools centred, the overlap holds the air); it is idempotent, never raises, and every
failure path calls it.

Backends are registered by name as ``"module:Class"`` strings and imported only when
asked for (:func:`backend_class`), so a vendor package (``nidaqmx``, ``labjack-ljm``,
comedilib) is needed only by the user of that backend: each is an optional extra. Third
parties add backends through the ``pneuservo.io_backends`` entry-point group.
"""

from __future__ import annotations

import importlib
import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from ..constants import SAFE_COMMAND
from ..params import ParameterError

__all__ = ["Sample", "Capabilities", "BackendError", "SampleMissed", "IOBackend", "StatusFlag", "N_TRUTH",
           "TRUTH_NAMES", "register_backend", "backend_class", "backend_names", "create_backend", "import_vendor",
           "clip_valve", "RunContext", "report_safe_failure", "describe_error", "reported_step", "SteppedPlantBackend",
           "DeviceBackend",            "PERIOD_TOLERANCE"]

#: how far (s) a simulated plant's period may lie from the loop's control period
PERIOD_TOLERANCE = 1e-12

#: plant-truth signals a simulated backend can report with each sample, in this order (SimResult names, units)
TRUTH_NAMES: tuple[tuple[str, str], ...] = (("x", "m"), ("v", "m/s"), ("p1", "Pa"), ("p2", "Pa"), ("z1", "V"),
                                            ("z2", "V"), ("f_ext", "N"), ("p_supply", "Pa"))
N_TRUTH = len(TRUTH_NAMES)


class StatusFlag:
    """Bits of :attr:`Sample.status` (a backend's report on the sample it returns)."""

    OK = 0
    PLANT_WATCHDOG = 1  #: the plant side's own watchdog fired (it holds 5 V after silent periods)
    PLANT_FAULT = 2     #: the plant side reports a fault (simulated plant diverged, device error)
    PLANT_END = 4       #: the simulated plant ran past the end of its scenario tables
    RETRANSMITTED = 8   #: the sample was sent again after a lost or late command
    PLANT_STOPPED = 16  #: Stop was pressed in pneuservo view on the plant side (HIL): it holds 5 V


class Sample:
    """One sample as a backend returns it; the object is reused, valid until the next read.

    Attributes
    ----------
    index : int
        Sample index k (time ``k · T`` of the device or plant clock).
    t : float
        Sample time, s (``index · period``: never the host's wall time).
    x : float
        Rod position, m.
    p1, p2 : float
        Chamber pressures, Pa absolute.
    status : int
        :class:`StatusFlag` bits.
    anomalies : int
        Packets discarded since the previous read (duplicate, out of order, malformed, foreign).
    truth : ndarray or None
        Plant truth (:data:`TRUTH_NAMES`) for simulated backends, else None.
    """

    __slots__ = ("index", "t", "x", "p1", "p2", "status", "anomalies", "truth")

    def __init__(self, with_truth: bool = False):
        self.index = -1
        self.t = math.nan
        self.x = self.p1 = self.p2 = math.nan
        self.status = 0
        self.anomalies = 0
        self.truth = np.full(N_TRUTH, np.nan) if with_truth else None

    def set_measurement(self, index: int, t: float, x: float, p1: float, p2: float, status: int = 0) -> "Sample":
        """This sample set to a measurement (index, t s, x m, p1 and p2 Pa absolute, :class:`StatusFlag` bits);
        returns itself."""
        self.index = index
        self.t = t
        self.x = x
        self.p1 = p1
        self.p2 = p2
        self.status = status
        return self

    def set_sensor_volts(self, index: int, t: float, scaling: Any, v_x: float, v_p1: float, v_p2: float) -> "Sample":
        """This sample set to the three sensors' voltages (V) converted by ``scaling`` (the ``[io.scaling]``
        table: ``x = offset + gain · V`` m, ``p = offset + gain · V`` Pa absolute), status OK; returns itself."""
        return self.set_measurement(index, t, scaling.position.offset + scaling.position.gain * v_x,
                                    scaling.p1.offset + scaling.p1.gain * v_p1,
                                    scaling.p2.offset + scaling.p2.gain * v_p2)

    def __repr__(self) -> str:
        return (f"Sample(index={self.index}, t={self.t!r}, x={self.x!r}, p1={self.p1!r}, p2={self.p2!r}, "
                f"status={self.status})")


@dataclass(frozen=True)
class Capabilities:
    """What a backend can do.

    Attributes
    ----------
    paces : bool
        Its read blocks on a device or plant clock: the loop must not sleep as well.
    hw_watchdog : bool
        The device itself sets 5 V when the host stops talking (covers a killed process).
    truth : bool
        Samples carry the plant's true state (simulated plants).
    simulated : bool
        The plant is a simulation.
    deferred_write : bool
        A write reaches the valves with the next period's read (one period of latency).
    applied_later : bool
        What the plant applied during a period arrives with the next sample
        (``previous_inputs``: u1, u2 V, f_ext N, p_supply Pa).
    """

    paces: bool = False
    hw_watchdog: bool = False
    truth: bool = False
    simulated: bool = False
    deferred_write: bool = False
    applied_later: bool = False


class BackendError(RuntimeError):
    """The device or link failed: the runtime goes to the safe state and stops."""


class SampleMissed(Exception):
    """No sample this period (a timeout or a late read the device reports): counted as a miss.

    ``anomalies`` counts the packets the read discarded before it gave up (duplicate, out of
    order, malformed): they are link faults as much as those discarded by a read that succeeds.
    """

    def __init__(self, message: str = "", anomalies: int = 0):
        super().__init__(message)
        self.anomalies = int(anomalies)


@dataclass
class RunContext:
    """What a simulated backend needs to build its plant for one run.

    Attributes
    ----------
    setup : RunSetup
        The run's plan instantiated (:func:`pneuservo.sim.instance.instantiate`).
    learning : bool
        The run is the deadband-learning calibration (paper §4.1; the rod is blocked).
    rig_scenario : Scenario or None
        For a learning run done before another scenario (:func:`pneuservo.rt.session.learning_first`):
        that scenario, whose rig changes the plant keeps (the simulated run learns on the scenario's rig too).
    rig_file : str
        The rig TOML the run's rig starts from ("" for the paper's rig).
    """

    setup: Any
    learning: bool = False
    rig_scenario: Any = None
    rig_file: str = ""


def report_safe_failure(backend: "str | IOBackend", what: str, exc: BaseException) -> str:
    """One line on stderr when a step of the safe state or of closing a device failed; returns the line.

    :meth:`IOBackend.safe` never raises (every failure path calls it), so what failed is said here
    instead of swallowed: the operator must know the valves may not be at 5 V. Given the backend
    itself (not only its name), the line is also kept in its :attr:`IOBackend.safe_failures`: the
    runtime then ends with a non-zero exit code and ``safe_confirmed = false`` in the log's metadata.
    """
    import sys

    detail = describe_error(exc)
    name = backend if isinstance(backend, str) else backend.name
    line = f"{name} backend: {what} failed ({detail})"
    if not isinstance(backend, str):
        failures = backend.__dict__.setdefault("safe_failures", [])
        if line in failures:  # safe() runs on every way out: one line per distinct failure
            return line
        failures.append(line)
    print(line, file=sys.stderr, flush=True)
    return line


def describe_error(exc: BaseException) -> str:
    """An exception in one line: its type and the first line of its message (``"RuntimeError: boom"``)."""
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


def reported_step(backend: "str | IOBackend", what: str, step: Callable[[], object]) -> None:
    """Call ``step()``, a step of the safe state or of closing a device; a failure is reported by
    :func:`report_safe_failure` (with ``backend`` and ``what``) instead of raised, and the next step still runs."""
    try:
        step()
    except Exception as exc:
        report_safe_failure(backend, what, exc)


def clip_valve(u: float) -> float:
    """A valve command clipped to 0-10 V; NaN becomes the safe 5 V (never send NaN to a DAC)."""
    if not u >= 0.0:  # also catches NaN
        return 0.0 if u < 0.0 else SAFE_COMMAND
    return 10.0 if u > 10.0 else u


class IOBackend(ABC):
    """The interface every backend implements (see the module docstring for the lifecycle).

    Parameters
    ----------
    config : IoConfig
        The ``[io]`` table.
    context : RunContext, optional
        The run, for simulated backends (hardware backends ignore it).
    """

    #: registry name
    name: str = ""
    caps: Capabilities = Capabilities()

    def __init__(self, config: Any, context: RunContext | None = None):
        self.config = config
        self.context = context
        self.period = 0.0
        #: what failed while setting the safe state (:func:`report_safe_failure`); empty: every 5 V write went out
        self.safe_failures: list[str] = []

    @abstractmethod
    def open(self) -> None:
        """Connect, configure the channels, arm the device watchdog; both valves to 5 V."""

    @abstractmethod
    def start(self, period: float) -> None:
        """Start the sample clock or the session; ``period`` s is the control period."""

    @abstractmethod
    def read(self, k: int) -> Sample:
        """The sample of this period.

        Parameters
        ----------
        k : int
            Index of the deadline the loop woke for; backends with their own sample clock
            ignore it and report their own index.

        Raises
        ------
        SampleMissed
            No sample this period (counted as a miss; the loop goes on).
        BackendError
            The device or link failed (the loop goes to the safe state and stops).
        """

    @abstractmethod
    def write(self, u1: float, u2: float) -> tuple[float, float]:
        """Send the two valve commands (V, 0-10); returns the voltages the valves get as far as
        the backend knows them (after DAC conversion), or NaN when it learns them later."""

    def write_safe(self) -> tuple[float, float]:
        """This period's command once the safe state latched: both valves to 5 V, as :meth:`write` does
        (raises like it). A backend whose link can say so marks the command as the safe state (HIL: the
        SAFE flag, docs/protocol.md), so that the other side knows of the trip from its first 5 V command."""
        return self.write(SAFE_COMMAND, SAFE_COMMAND)

    @abstractmethod
    def safe(self) -> None:
        """Both valves to 5 V now. Idempotent; never raises; callable from any failure path."""

    def stop(self) -> None:
        """Stop the sample clock or the session (valves to 5 V first)."""
        self.safe()

    def close(self) -> None:
        """Release the device (valves to 5 V first). Idempotent."""
        self.safe()

    def stats(self) -> dict[str, Any]:
        """Counters for the run's summary (packets, retransmissions, device errors)."""
        return {}

    def describe(self) -> dict[str, Any]:
        """The backend's settings for the log's metadata."""
        return {"backend": self.name}


class DeviceBackend(IOBackend):
    """The base of the backends on one device handle (``comedi``, ``labjack``): the shared safe state and close.

    :meth:`safe` writes 5 V to both valves (:meth:`_write_5v`) while the device is open; :meth:`close`
    stops, then closes the device once (:meth:`_close_device`). A failure of either is reported
    (:func:`report_safe_failure`), never raised: a failed 5 V write leaves the safe state not confirmed.
    """

    @abstractmethod
    def _device_open(self) -> bool:
        """The device is open (a handle to it is held)."""

    @abstractmethod
    def _write_5v(self) -> None:
        """Both valves to 5 V on the device now (may raise: the failure is reported)."""

    @abstractmethod
    def _close_device(self) -> None:
        """Close the device and forget its handle (may raise: the failure is reported, the handle forgotten)."""

    def safe(self) -> None:
        if self._device_open():
            reported_step(self, "writing 5 V to both valves (the valves may not be at 5 V)", self._write_5v)

    def close(self) -> None:
        if not self._device_open():
            return
        self.stop()
        reported_step(self.name, "closing the device", self._close_device)


class SteppedPlantBackend(IOBackend):
    """The base of the backends whose plant runs in this process, one control period per write (``plant``, ``fmu``).

    Free-running: the loop does not wait; :meth:`write` clips the commands (0-10 V), holds them and
    advances the plant one period (:meth:`_advance`); a paced loop that missed deadlines finds the plant
    advanced through them with the held command at its next :meth:`read`. :meth:`safe` holds 5 V for
    every further period; :meth:`close` hands the plant one more period at 5 V if its last one had other
    commands (a plant that is a gateway to real valves keeps the last command it was given), then releases
    it once (:meth:`_release`); a failure of either is reported (:func:`report_safe_failure`: the run then
    ends non-zero, the safe state not confirmed).
    Subclasses set :attr:`label` (for messages) and implement :meth:`_advance`, :meth:`_measurement`,
    :meth:`_release`.
    """

    caps = Capabilities(paces=False, hw_watchdog=False, truth=False, simulated=True)

    def __init__(self, config: Any, context: RunContext | None = None):
        super().__init__(config, context)
        if context is None:
            raise ValueError(f"the {self.name} backend needs the run's RunContext (its rig and whether the rod is "
                             "clamped)")
        #: the name of the plant in messages
        self.label = self.name
        self.rig_period = float(context.setup.rig.control_period)
        # a run on a blocked rod: the deadband learning, a force scenario, a clamped-rod programme
        self.clamped = bool(context.learning or context.setup.rig.mechanics.blocked)
        self.sample = Sample(with_truth=False)
        #: the plant's sample index (periods it advanced since open)
        self.k = 0
        self._held = (SAFE_COMMAND, SAFE_COMMAND)
        #: the commands of the plant's last period (V); None: it has had none since it opened
        self._applied: tuple[float, float] | None = None
        self._closed = False
        self.catch_up_periods = 0

    @abstractmethod
    def _advance(self, u1: float, u2: float) -> None:
        """Apply ``u1``, ``u2`` (V, clipped) for one control period and advance the plant; ``self.k += 1``
        (raises :class:`BackendError` naming the plant)."""

    @abstractmethod
    def _measurement(self) -> tuple[float, float, float]:
        """The measurement of sample ``self.k``: x m, p1 and p2 Pa absolute, finite (else raises
        :class:`BackendError` naming the plant)."""

    @abstractmethod
    def _release(self) -> None:
        """Release the plant (called once, by :meth:`close`; may raise: the failure is reported)."""

    def start(self, period: float) -> None:
        if abs(period - self.rig_period) > PERIOD_TOLERANCE:
            raise BackendError(f"{self.label}: the loop's period {period} s differs from the rig's control_period "
                               f"{self.rig_period} s")
        self.period = period

    def read(self, k: int) -> Sample:
        while self.k < k:  # a paced loop that missed deadlines: the plant lived through them, command held
            self._applied = self._held
            self._advance(*self._held)
            self.catch_up_periods += 1
        x, p1, p2 = self._measurement()
        return self.sample.set_measurement(self.k, self.k * self.rig_period, x, p1, p2)

    def write(self, u1: float, u2: float) -> tuple[float, float]:
        u1 = clip_valve(u1)
        u2 = clip_valve(u2)
        self._held = (u1, u2)
        self._applied = (u1, u2)  # before the call: a plant that raised may have taken them
        self._advance(u1, u2)
        return u1, u2

    def safe(self) -> None:
        # the plant gets 5 V for any further period (a write after a trip is 5 V from the loop too)
        self._held = (SAFE_COMMAND, SAFE_COMMAND)

    def close(self) -> None:
        self.safe()
        if self._closed:
            return
        self._closed = True
        if self._applied is not None and self._applied != (SAFE_COMMAND, SAFE_COMMAND):
            reported_step(self, f"5 V to both valves of {self.label}", self._end_at_safe_command)
        reported_step(self, f"closing {self.label}", self._release)

    def _end_at_safe_command(self) -> None:
        """One more period at 5 V: the last commands the plant is given (raises as :meth:`_advance` does)."""
        self._applied = (SAFE_COMMAND, SAFE_COMMAND)
        self._advance(SAFE_COMMAND, SAFE_COMMAND)

    def stats(self) -> dict[str, Any]:
        return {"plant_samples": self.k, "catch_up_periods": self.catch_up_periods}


#: name → "module:Class" (imported on first use)
_REGISTRY: dict[str, str] = {
    "sim": "pneuservo.rt.backends.sim:SimBackend",
    "plant": "pneuservo.rt.backends.plant:PlantBackend",
    "fmu": "pneuservo.rt.backends.fmu:FmuBackend",
    "udp": "pneuservo.rt.backends.udp:UdpBackend",
    "nidaqmx": "pneuservo.rt.backends.ni:NidaqmxBackend",
    "comedi": "pneuservo.rt.backends.comedi_card:ComediBackend",
    "labjack": "pneuservo.rt.backends.ljm:LabjackBackend",
}

def register_backend(name: str, target: str) -> None:
    """Register a backend class under ``name``; ``target`` is ``"module:Class"`` (imported on first use)."""
    if ":" not in target:
        raise ValueError(f"register_backend: target {target!r} must be 'module:Class'")
    _REGISTRY[name] = target


def _entry_points() -> dict[str, str]:
    from importlib.metadata import entry_points

    return {ep.name: ep.value for ep in entry_points(group="pneuservo.io_backends")}


def backend_names() -> list[str]:
    """Every registered backend name (built-in and plug-ins)."""
    return sorted({*_REGISTRY, *_entry_points()})


def backend_class(name: str) -> type[IOBackend]:
    """The backend class registered as ``name`` (its module is imported now)."""
    target = _REGISTRY.get(name) or _entry_points().get(name)
    if target is None:
        raise ParameterError(f"io.backend = {name!r}: allowed values are {', '.join(map(repr, backend_names()))}")
    module, _, cls = target.partition(":")
    return getattr(importlib.import_module(module), cls)


def create_backend(config: Any, context: RunContext | None = None) -> IOBackend:
    """The backend ``config.backend`` names, constructed (nothing is opened yet)."""
    name = getattr(config.backend, "value", config.backend)
    return backend_class(name)(config, context)


def import_vendor(module: str, backend: str, install: str) -> Any:
    """Import a vendor module for ``backend``; a missing one is a :class:`ParameterError` saying what to install.

    Parameters
    ----------
    module : str
        Module to import (``"nidaqmx"``, ``"labjack.ljm"``, ``"comedi.comedi"``).
    backend : str
        Backend name, for the message.
    install : str
        What the user must install, for the message.
    """
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise ParameterError(f"io.backend = {backend!r}: cannot import {module} ({exc}); {install} "
                             "(docs/realtime.md)") from None
