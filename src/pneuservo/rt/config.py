"""The ``[io]`` table: which backend drives the rig, its channels, sensor scaling, limits and timing.

Every field is a :func:`pneuservo.params.spec` field with a unit and a range, in frozen
dataclasses read through :func:`pneuservo.params.from_dict`, so a bad value gives one
:class:`~pneuservo.params.ParameterError` line naming the field (``io.safety.p_max``) and the
allowed range. :func:`load_io_config` reads a file with :func:`pneuservo.params.load_toml`.

Sensor scaling is affine per channel: ``x = offset + gain · V`` (m, Pa); the valve outputs
are the inverse, ``V_device = (u − offset) / gain`` with ``u`` the valve command 0–10 V
(``gain = 2`` for a ×2 amplifier behind a 0–5 V DAC). The defaults describe the paper's
rig (§3): a potentiometer giving 5 V over the 50.8 mm stroke, pressure sensors giving
0–5 V over 0–690 kPa absolute, and a 0–10 V DAC wired straight to the valves.
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path

from ..params import ParameterError, from_dict, load_toml, spec, validate
from .faults import parse_fault

__all__ = ["BackendName", "TimingStrategy", "UdpMode", "ComediReference", "NiTerminal", "PositionScale",
           "PressureScale", "ValveScale", "IoScaling", "IoChannels", "SafetyConfig", "TimingConfig", "SimIo",
           "PlantIo", "FmuIo", "UdpIo", "FeedIo", "NidaqmxIo", "ComediIo", "LabjackIo", "IoConfig", "load_io_config", "io_config_from_dict",
           "plant_target_parts", "position_limits", "POSITION_LIMIT_MARGIN"]


class BackendName(str, Enum):
    """The I/O backends (:mod:`pneuservo.rt.io` registers them by these names)."""

    SIM = "sim"          #: pneuservo's own simulated rig, in process
    PLANT = "plant"      #: the user's plant written in Python, in process (:mod:`pneuservo.rt.backends.plant`)
    FMU = "fmu"          #: the user's plant as an FMI 2.0 co-simulation FMU, in process (:mod:`pneuservo.rt.backends.fmu`)
    UDP = "udp"          #: hardware in the loop: a plant server over UDP (:mod:`pneuservo.rt.hil`)
    NIDAQMX = "nidaqmx"  #: National Instruments DAQ (NI-DAQmx driver + the nidaqmx package)
    COMEDI = "comedi"    #: Linux comedi cards, such as the paper's PCI-DAS1200 (python3-comedilib)
    LABJACK = "labjack"  #: LabJack T4/T7/T8 (LJM library + the labjack-ljm package)


class TimingStrategy(str, Enum):
    """How the loop waits for each period's deadline (docs/realtime.md, "Timing")."""

    AUTO = "auto"              #: device if the backend paces, free for the unpaced sim, else sleep_spin
    DEVICE = "device"          #: no waiting: the backend's read blocks on the device clock
    SLEEP_SPIN = "sleep_spin"  #: absolute clock_nanosleep to ``spin`` before the deadline, then spin
    SLEEP = "sleep"            #: absolute clock_nanosleep to the deadline
    SPIN = "spin"              #: spin the whole period (never with realtime = true: RT throttling)
    FREE = "free"              #: no waiting at all: as fast as the backend answers (simulation, tests)


class UdpMode(str, Enum):
    """How the HIL plant server advances (:mod:`pneuservo.rt.hil`)."""

    LOCKSTEP = "lockstep"  #: one control period per command: deterministic
    FREE = "free"          #: on the server's own 1 kHz clock: the controller is paced by it


class ComediReference(str, Enum):
    """Analog reference of the comedi input channels (comedi's AREF_*)."""

    GROUND = "ground"
    COMMON = "common"
    DIFF = "diff"
    OTHER = "other"


class NiTerminal(str, Enum):
    """NI-DAQmx input terminal configuration (nidaqmx.constants.TerminalConfiguration)."""

    DEFAULT = "default"
    RSE = "rse"
    NRSE = "nrse"
    DIFF = "diff"
    PSEUDO_DIFF = "pseudo_diff"


def _nonzero_gain(obj, smallest: float, unit: str, signed: bool = True) -> None:
    """``obj.gain`` (checked against its spec range) must also be at least ``smallest`` in magnitude
    (a gain of 1e-300 makes every reading zero and every output infinite) and, unless ``signed``,
    positive."""
    validate(obj)
    name = f"{type(obj).__name__}.gain"
    if obj.gain == 0.0:
        raise ParameterError(f"{name} = 0: must not be zero (the scaling must be invertible)")
    if not signed and obj.gain < 0.0:
        raise ParameterError(f"{name} = {obj.gain!r} {unit}: must be positive, in [{smallest:g}, 100] {unit} (a "
                             "higher device voltage must open the valve further; 5 V stays the centre)")
    if abs(obj.gain) < smallest:
        raise ParameterError(f"{name} = {obj.gain!r} {unit}: its magnitude must be at least {smallest:g} {unit} "
                             "(no sensor or amplifier scales this little; a unit mix-up?)")


@dataclass(frozen=True)
class PositionScale:
    """Position sensor: ``x = offset + gain · V``."""

    gain: float = spec(0.0508 / 5.0, "m/V", -10.0, 10.0, "metres per volt (paper: 5 V over the 50.8 mm stroke)")
    offset: float = spec(0.0, "m", -10.0, 10.0, "position at 0 V")

    def __post_init__(self) -> None:
        _nonzero_gain(self, 1e-5, "m/V")  # negative: a sensor mounted the other way round


@dataclass(frozen=True)
class PressureScale:
    """Pressure sensor: ``p = offset + gain · V`` (absolute pressure)."""

    gain: float = spec(690e3 / 5.0, "Pa/V", -1e8, 1e8, "pascals per volt (paper: 0-690 kPa abs over 0-5 V)")
    offset: float = spec(0.0, "Pa", -1e8, 1e8, "absolute pressure at 0 V")

    def __post_init__(self) -> None:
        _nonzero_gain(self, 100.0, "Pa/V")


@dataclass(frozen=True)
class ValveScale:
    """Valve output: the valve sees ``u = offset + gain · V_device``."""

    gain: float = spec(1.0, "V/V", -100.0, 100.0, "valve volts per device volt (2 for a x2 amplifier)")
    offset: float = spec(0.0, "V", -100.0, 100.0, "valve volts at 0 V from the device")

    def __post_init__(self) -> None:
        _nonzero_gain(self, 0.1, "V/V", signed=False)

    def device_volts(self, u: float) -> float:
        """Device output (V) that gives the valve command ``u`` (V)."""
        return (u - self.offset) / self.gain

    def valve_volts(self, v: float) -> float:
        """Valve command (V) that the device output ``v`` (V) gives."""
        return self.offset + self.gain * v


@dataclass(frozen=True)
class IoScaling:
    """Scaling of the three sensors and the two valve outputs."""

    position: PositionScale = field(default_factory=PositionScale)
    p1: PressureScale = field(default_factory=PressureScale)
    p2: PressureScale = field(default_factory=PressureScale)
    valve1: ValveScale = field(default_factory=ValveScale)
    valve2: ValveScale = field(default_factory=ValveScale)


@dataclass(frozen=True)
class IoChannels:
    """Physical channels: comedi channel numbers, NI names (``Dev1/ai0``) or LabJack names (``AIN0``, ``DAC0``)."""

    position: str | int = "0"
    p1: str | int = "1"
    p2: str | int = "2"
    valve1: str | int = "0"
    valve2: str | int = "1"

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (str, int)):
                raise ParameterError(f"IoChannels.{f.name} = {value!r}: expected a channel name or number")
            object.__setattr__(self, f.name, str(value).strip())
            if not getattr(self, f.name):
                raise ParameterError(f"IoChannels.{f.name}: empty channel name")

    @property
    def inputs(self) -> tuple[str, str, str]:
        """``(position, p1, p2)``."""
        return self.position, self.p1, self.p2  # type: ignore[return-value]

    @property
    def outputs(self) -> tuple[str, str]:
        """``(valve1, valve2)``."""
        return self.valve1, self.valve2  # type: ignore[return-value]


@dataclass(frozen=True)
class SafetyConfig:
    """When the runtime sends both valves to 5 V (the safe state, latched for the rest of the run)."""

    x_min: float = spec(-0.002, "m", -1.0, 1.0, "lowest allowed measured position")
    x_max: float = spec(0.0528, "m", -1.0, 1.0, "highest allowed measured position (stroke + 2 mm)")
    p_min: float = spec(50e3, "Pa", 0.0, 1e8, "lowest allowed measured absolute pressure (a dead sensor reads ~0)")
    p_max: float = spec(680e3, "Pa", 0.0, 1e8, "highest allowed measured absolute pressure (sensor full scale 690 kPa)")
    max_consecutive_misses: int = spec(3, "-", 1, 1_000_000, "missed periods in a row that trip")
    max_miss_fraction: float = spec(0.01, "-", 0.0, 1.0, "trip when more than this fraction of the periods in any miss_window is missed")
    miss_window: float = spec(1.0, "s", 0.001, 3600.0, "length of the sliding window of the miss-rate and link-fault rules")
    link_fault_limit: int = spec(3, "-", 1, 1_000_000, "duplicate, out-of-order or malformed packets within miss_window that trip")
    controller_fault_samples: int = spec(3, "-", 1, 1_000_000, "consecutive samples with the controller's fault flag that trip")
    post_fault_time: float = spec(0.05, "s", 0.0, 60.0, "time the loop keeps reading and logging (valves at 5 V) after a trip")

    def __post_init__(self) -> None:
        validate(self)
        if not self.x_min < self.x_max:
            raise ParameterError(f"SafetyConfig.x_min = {self.x_min!r} m: must be below x_max = {self.x_max!r} m")
        if not self.p_min < self.p_max:
            raise ParameterError(f"SafetyConfig.p_min = {self.p_min!r} Pa: must be below p_max = {self.p_max!r} Pa")


@dataclass(frozen=True)
class TimingConfig:
    """Waiting for deadlines and the optional real-time process settings."""

    strategy: TimingStrategy = TimingStrategy.AUTO
    spin: float = spec(200e-6, "s", 0.0, 0.1, "sleep_spin: stop sleeping this long before the deadline and spin")
    late_limit: float = spec(0.5, "-", 0.0, 100.0, "periods a wake-up may be late before its deadline counts as missed")
    realtime: bool = spec(False, "-", doc="apply the real-time settings below (each reported as applied or not)")
    priority: int = spec(80, "-", 1, 99, "SCHED_FIFO priority")
    cpu: int = spec(-1, "-", -1, 4095, "CPU to pin the loop to (-1: do not pin)")
    lock_memory: bool = spec(True, "-", doc="mlockall(MCL_CURRENT | MCL_FUTURE)")
    timer_slack: float = spec(1e-9, "s", 1e-9, 0.1, "PR_SET_TIMERSLACK: how late the kernel may wake a sleep")
    freeze_gc: bool = spec(True, "-", doc="gc.collect(), gc.freeze(), gc.disable() for the run")

    def __post_init__(self) -> None:
        validate(self)
        if self.realtime and self.strategy is TimingStrategy.SPIN:
            # SCHED_FIFO + a whole-period spin: RT throttling stalls the loop ~50 ms each second
            raise ParameterError("TimingConfig.strategy = 'spin': not allowed with realtime = true "
                                 "(a SCHED_FIFO busy-wait is throttled by the kernel); use 'sleep_spin'")


@dataclass(frozen=True)
class SimIo:
    """``sim`` backend: pneuservo's rig in process."""

    realtime: bool = spec(False, "-", doc="pace the loop at the control period (false: as fast as possible)")


_IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_MODULE = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*")


def plant_target_parts(target: str) -> tuple[str, str, bool]:
    """``(where, callable name, is_file)`` of an ``[io.plant] target``: ``"my_plant.py:make_plant"``
    (a Python file) or ``"package.module:make_plant"`` (an importable module).

    Raises
    ------
    ParameterError
        The target has no ``:callable`` part, or names neither a ``.py`` file nor a module.
    """
    where, sep, name = target.rpartition(":")
    if not sep or not where or not _IDENTIFIER.fullmatch(name):
        raise ParameterError(f"io.plant.target = {target!r}: expected 'FILE.py:callable' (a file relative to the "
                             "I/O file's folder) or 'package.module:callable'")
    is_file = where.endswith(".py") or "/" in where or "\\" in where
    if not is_file and not _MODULE.fullmatch(where):
        raise ParameterError(f"io.plant.target = {target!r}: {where!r} is neither a .py file nor a module name "
                             "('package.module')")
    return where, name, is_file


@dataclass(frozen=True)
class PlantIo:
    """``plant`` backend: the user's plant in Python (:mod:`pneuservo.rt.backends.plant`), free-running."""

    #: ``"FILE.py:callable"`` (relative to the I/O file's folder) or ``"package.module:callable"``: called with
    #: ``options`` as keyword arguments, it returns the plant (:class:`pneuservo.rt.backends.plant.UserPlant`)
    target: str = ""
    #: keyword arguments of the target callable
    options: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        validate(self)
        if not isinstance(self.target, str):
            raise ParameterError(f"io.plant.target = {self.target!r}: expected a string 'FILE.py:callable' or "
                                 "'package.module:callable'")
        if self.target:
            plant_target_parts(self.target)
        if not isinstance(self.options, dict):
            raise ParameterError(f"io.plant.options = {self.options!r}: expected a table of keyword arguments")
        for key in self.options:
            if not _IDENTIFIER.fullmatch(str(key)):
                raise ParameterError(f"io.plant.options: key {key!r} is not a Python keyword-argument name")


@dataclass(frozen=True)
class FmuIo:
    """``fmu`` backend: the user's FMU (:mod:`pneuservo.rt.backends.fmu`), free-running."""

    #: the FMU file (FMI 2.0 co-simulation), relative to the I/O file's folder
    path: str = ""
    #: the variable map (TOML: [variables], [units], [parameters]), relative to the I/O file's folder; "": the
    #: FMU's variables carry pneuservo's names (x, p1, p2, u1, u2, optional f_ext and clamp)
    map: str = ""

    def __post_init__(self) -> None:
        for name in ("path", "map"):
            if not isinstance(getattr(self, name), str):
                raise ParameterError(f"io.fmu.{name} = {getattr(self, name)!r}: expected the path of a file")


@dataclass(frozen=True)
class UdpIo:
    """``udp`` backend: the HIL plant server."""

    host: str = "127.0.0.1"
    port: int = spec(47800, "-", 1, 65535, "server UDP port")
    local_port: int = spec(0, "-", 0, 65535, "client UDP port (0: any free port)")
    mode: UdpMode = UdpMode.LOCKSTEP
    timeout: float = spec(1e-3, "s", 1e-5, 60.0, "how long a read waits for the period's measurement")
    connect_timeout: float = spec(30.0, "s", 0.01, 600.0, "how long to wait for the server to accept the session "
                                  "(its first one may compile kernels)")
    faults: tuple[str, ...] = ()  #: fault-injection rules sent to a server started with test hooks (pneuservo.rt.faults)

    def __post_init__(self) -> None:
        validate(self)
        if not self.host or not isinstance(self.host, str):
            raise ParameterError(f"UdpIo.host = {self.host!r}: expected a host name or address")
        if isinstance(self.faults, (str, bytes)) or not all(isinstance(f, str) for f in self.faults):
            raise ParameterError(f"UdpIo.faults = {self.faults!r}: expected a list of rules, as [\"drop@100:5\"]")
        for rule in self.faults:  # checked here, not first by the server at the session's start
            try:
                parse_fault(rule)
            except ParameterError as exc:
                raise ParameterError(f"UdpIo.faults: {exc}") from None


@dataclass(frozen=True)
class FeedIo:
    """``[io.feed]``: the live feed ``pneuservo view`` shows (:mod:`pneuservo.rt.feed`).

    Sent by the log writer's process, never by the loop, to one UDP address; nothing waits
    for it and nothing fails without it (nobody listening: the datagrams are dropped).
    """

    enabled: bool = spec(True, "-", doc="send the feed of runs that write a log (needs --out)")
    host: str = "127.0.0.1"
    port: int = spec(47801, "-", 1, 65535, "UDP port the view listens on (pneuservo view --feed-port)")
    rate: float = spec(100.0, "Hz", 1.0, 1000.0, "rows per second in the feed (the log keeps every period)")

    def __post_init__(self) -> None:
        validate(self)
        if not self.host or not isinstance(self.host, str):
            raise ParameterError(f"FeedIo.host = {self.host!r}: expected a host name or address")


@dataclass(frozen=True)
class NidaqmxIo:
    """``nidaqmx`` backend: hardware-timed single point, AO clocked from the AI sample clock."""

    device: str = "Dev1"
    terminal: NiTerminal = NiTerminal.RSE
    ai_min: float = spec(0.0, "V", -100.0, 100.0, "lowest input voltage expected")
    ai_max: float = spec(10.0, "V", -100.0, 100.0, "highest input voltage expected")
    ao_min: float = spec(0.0, "V", -100.0, 100.0, "lowest output voltage")
    ao_max: float = spec(10.0, "V", -100.0, 100.0, "highest output voltage")
    watchdog_timeout: float = spec(0.01, "s", 0.0, 100.0, "device watchdog expiring the outputs to 5 V (0: none)")
    read_timeout: float = spec(0.01, "s", 1e-4, 10.0, "how long a read waits for its sample clock")

    def __post_init__(self) -> None:
        validate(self)
        if not re.fullmatch(r"[A-Za-z0-9_\-]+", self.device):
            raise ParameterError(f"NidaqmxIo.device = {self.device!r}: expected a device name such as 'Dev1'")
        for lo, hi in (("ai_min", "ai_max"), ("ao_min", "ao_max")):
            if not getattr(self, lo) < getattr(self, hi):
                raise ParameterError(f"NidaqmxIo.{lo} = {getattr(self, lo)!r} V: must be below {hi} = {getattr(self, hi)!r} V")


@dataclass(frozen=True)
class ComediIo:
    """``comedi`` backend: one instruction list per read and per write."""

    device: str = "/dev/comedi0"
    ai_subdevice: int = spec(-1, "-", -1, 255, "analog input subdevice (-1: the first AI subdevice)")
    ao_subdevice: int = spec(-1, "-", -1, 255, "analog output subdevice (-1: the first AO subdevice)")
    ai_range: int = spec(0, "-", 0, 255, "input range index (comedi_get_range)")
    ao_range: int = spec(0, "-", 0, 255, "output range index (the PCI-DAS1200's 0-10 V range on most set-ups)")
    aref: ComediReference = ComediReference.GROUND
    combined: bool = spec(False, "-", doc="one ioctl per period: the command goes out with the next period's reads")


@dataclass(frozen=True)
class LabjackIo:
    """``labjack`` backend: LJM command-response paced by startInterval / waitForNextInterval."""

    device_type: str = "T7"
    connection: str = "USB"
    identifier: str = "ANY"
    ai_range: float = spec(10.0, "V", 0.01, 10.0, "AIN range, +/- V")
    resolution_index: int = spec(0, "-", 0, 12, "AIN resolution index (0: device default; higher is slower)")
    settling: float = spec(0.0, "s", 0.0, 0.05, "AIN settling time (0: automatic)")
    watchdog_timeout: float = spec(0.0, "s", 0.0, 3600.0, "device watchdog setting DAC0/DAC1 to 5 V (0: leave unchanged)")

    def __post_init__(self) -> None:
        validate(self)
        for name in ("device_type", "connection", "identifier"):
            if not isinstance(getattr(self, name), str) or not getattr(self, name):
                raise ParameterError(f"LabjackIo.{name} = {getattr(self, name)!r}: expected a non-empty string")


_COMEDI_CHANNEL = re.compile(r"\d{1,3}")
_LJM_INPUT = re.compile(r"AIN\d{1,3}")
_LJM_OUTPUT = re.compile(r"T?DAC\d{1,2}")
_NI_INPUT = re.compile(r"[A-Za-z0-9_\-]+/ai\d+")
_NI_OUTPUT = re.compile(r"[A-Za-z0-9_\-]+/ao\d+")


@dataclass(frozen=True)
class IoConfig:
    """The whole ``[io]`` table."""

    backend: BackendName = BackendName.SIM
    #: rig TOML the controller (and the sim plant) is built for, relative to the io file ("": the paper's rig);
    #: its control_period is the loop's period (the controller integrates with it)
    rig: str = ""
    channels: IoChannels = field(default_factory=IoChannels)
    scaling: IoScaling = field(default_factory=IoScaling)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    timing: TimingConfig = field(default_factory=TimingConfig)
    sim: SimIo = field(default_factory=SimIo)
    plant: PlantIo = field(default_factory=PlantIo)
    fmu: FmuIo = field(default_factory=FmuIo)
    udp: UdpIo = field(default_factory=UdpIo)
    nidaqmx: NidaqmxIo = field(default_factory=NidaqmxIo)
    comedi: ComediIo = field(default_factory=ComediIo)
    labjack: LabjackIo = field(default_factory=LabjackIo)
    feed: FeedIo = field(default_factory=FeedIo)

    def __post_init__(self) -> None:
        validate(self)
        if not isinstance(self.rig, str):
            raise ParameterError(f"IoConfig.rig = {self.rig!r}: expected the path of a rig TOML file")
        backend = getattr(self.backend, "value", self.backend)
        for table, kind in (("scaling", IoScaling), ("channels", IoChannels)):
            if self.simulated and getattr(self, table) != kind():
                changed = next(f"IoConfig.{table}.{f.name}" for f in dataclasses.fields(kind)
                               if getattr(getattr(self, table), f.name) != getattr(kind(), f.name))
                raise ParameterError(f"{changed}: the {backend} backend's plant is simulated (its sensors in SI units, "
                                     f"its valves in volts) and would ignore [io.{table}]; remove the table (it is for "
                                     "the hardware backends: comedi, nidaqmx, labjack)")
        for table in _BACKEND_TABLES:  # a table of another backend is left unused: most likely a wrong backend
            if table != backend and getattr(self, table) != _DEFAULT_TABLES[table]:
                raise ParameterError(f"IoConfig.{table}: the {backend} backend would ignore [io.{table}] (it configures "
                                     f"backend = '{table}'); remove the table, or set backend = '{table}'")
        if self.backend is BackendName.PLANT and not self.plant.target:
            raise ParameterError("io.plant.target: required with backend = 'plant' ('my_plant.py:make_plant', a "
                                 "file relative to the I/O file's folder, or 'package.module:make_plant')")
        if self.backend is BackendName.FMU and not self.fmu.path:
            raise ParameterError("io.fmu.path: required with backend = 'fmu' (the FMU file, relative to the I/O "
                                 "file's folder; docs/fmi.md)")
        checks = {
            BackendName.COMEDI: (_COMEDI_CHANNEL, _COMEDI_CHANNEL, "comedi channels are numbers (0, 1, ...)"),
            BackendName.LABJACK: (_LJM_INPUT, _LJM_OUTPUT, "LabJack channels are AIN0, AIN1, ... in and DAC0, DAC1 or TDACn out"),
            BackendName.NIDAQMX: (_NI_INPUT, _NI_OUTPUT, "NI channels are 'Dev1/ai0', ... in and 'Dev1/ao0', ... out"),
        }
        if self.backend in checks:
            inp, out, hint = checks[self.backend]
            names = ("position", "p1", "p2", "valve1", "valve2")
            for name, value, pattern in zip(names, (*self.channels.inputs, *self.channels.outputs), (inp,) * 3 + (out,) * 2):
                if not pattern.fullmatch(value):
                    raise ParameterError(f"IoConfig.channels.{name} = {value!r}: {hint}")
            if len(set(self.channels.inputs)) != 3 or len(set(self.channels.outputs)) != 2:
                raise ParameterError(f"IoConfig.channels: every input and every output needs its own channel "
                                     f"(inputs {list(self.channels.inputs)}, outputs {list(self.channels.outputs)})")

    @property
    def simulated(self) -> bool:
        """True for the backends whose plant is a simulation (sim, udp, plant, fmu): they can learn a deadband on
        their own (the plant clamps its own rod when told to)."""
        return self.backend in (BackendName.SIM, BackendName.UDP, BackendName.PLANT, BackendName.FMU)


#: the tables of ``[io]`` that configure one backend each, named as the backend
_BACKEND_TABLES = ("sim", "plant", "fmu", "udp", "nidaqmx", "comedi", "labjack")
_DEFAULT_TABLES = {f.name: f.default_factory() for f in dataclasses.fields(IoConfig) if f.name in _BACKEND_TABLES}

#: the position limits' margin beyond each end of the stroke, m (10 % of a stroke shorter than 20 mm)
POSITION_LIMIT_MARGIN = 0.002


def position_limits(stroke: float) -> dict[str, float]:
    """``x_min``, ``x_max`` (m) of ``[io.safety]`` for a rig of this stroke (m): :data:`POSITION_LIMIT_MARGIN` beyond
    each end (the defaults of :class:`SafetyConfig` are the paper's 50.8 mm stroke's)."""
    margin = min(POSITION_LIMIT_MARGIN, 0.1 * stroke)
    return {"x_min": -margin, "x_max": stroke + margin}


def _stroke_of(rig_path: str, io_path: Path) -> float:
    """The stroke (m) of the rig file an I/O file names (its errors name the I/O file)."""
    from ..plant.rig_params import load_rig

    try:
        return float(load_rig(rig_path).cylinder.stroke)
    except ParameterError as exc:
        raise ParameterError(f"{io_path}: io.rig: {exc}") from None


def io_config_from_dict(data: dict, source: str = "io") -> IoConfig:
    """An :class:`IoConfig` from the contents of an ``[io]`` table (errors name ``io.<field>``)."""
    try:
        return from_dict(IoConfig, data, path="io")
    except ParameterError as exc:
        raise ParameterError(f"{source}: {exc}" if source != "io" else str(exc)) from None


def load_io_config(path: str | Path) -> IoConfig:
    """Read an I/O configuration file: a TOML file with one ``[io]`` table.

    A relative ``rig`` path, a relative file in ``[io.plant] target`` and the ``[io.fmu]`` files are taken
    relative to the file's folder.

    Raises
    ------
    ParameterError
        The file is missing or unreadable, has no ``[io]`` table, or a field is unknown, of the
        wrong type or out of range (one line naming the file, the field and the allowed range).
    """
    p = Path(path)
    data = load_toml(p, "I/O configuration file")
    extra = sorted(set(data) - {"io"})
    if extra:
        raise ParameterError(f"{p}: unknown table {extra[0]!r}; an I/O configuration file has one [io] table")
    if "io" not in data:
        raise ParameterError(f"{p}: no [io] table (an I/O configuration file starts with [io] and backend = ...)")
    table = data["io"]
    rig_entry = table.get("rig") if isinstance(table, dict) else None
    safety = table.get("safety", {}) if isinstance(table, dict) else {}
    if isinstance(rig_entry, str) and rig_entry and isinstance(safety, dict):
        rig_path = Path(rig_entry) if Path(rig_entry).is_absolute() else p.parent / rig_entry
        unset = [k for k in ("x_min", "x_max") if k not in safety]
        if unset and rig_path.is_file():  # the position limits left out follow its rig's stroke, not the paper's
            # (a rig file that is missing is refused where the run loads it)
            limits = position_limits(_stroke_of(str(rig_path), p))
            table = {**table, "safety": {**safety, **{k: limits[k] for k in unset}}}
    cfg = io_config_from_dict(table, source=str(p))
    if cfg.rig:
        rig = Path(cfg.rig)
        cfg = dataclasses.replace(cfg, rig=str(rig if rig.is_absolute() else (p.parent / rig)))
    if cfg.plant.target:
        where, name, is_file = plant_target_parts(cfg.plant.target)
        if is_file and not Path(where).is_absolute():
            cfg = dataclasses.replace(cfg, plant=dataclasses.replace(cfg.plant, target=f"{p.parent / where}:{name}"))
    for name in ("path", "map"):  # the fmu backend's files, relative to the I/O file
        value = getattr(cfg.fmu, name)
        if value and not Path(value).is_absolute():
            cfg = dataclasses.replace(cfg, fmu=dataclasses.replace(cfg.fmu, **{name: str(p.parent / value)}))
    return cfg
