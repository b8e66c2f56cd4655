"""The [io] table: examples load, bad values give one line naming the field, the registry imports lazily."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from pneuservo.params import ParameterError
from pneuservo.rt.config import BackendName, IoChannels, IoConfig, load_io_config
from pneuservo.rt.io import backend_class, backend_names, clip_valve

EXAMPLES = sorted((Path(__file__).resolve().parents[2] / "examples").glob("io_*.toml"))


def test_the_issue_names_both_example_files():
    names = {p.name for p in EXAMPLES}
    assert {"io_comedi_pci_das1200.toml", "io_nidaqmx_usb6211.toml"} <= names


@pytest.mark.parametrize("path", EXAMPLES, ids=[p.stem for p in EXAMPLES])
def test_every_example_loads(path):
    cfg = load_io_config(path)
    assert isinstance(cfg, IoConfig)
    assert cfg.backend.value == path.stem.split("_")[1]


def test_paper_rig_example_describes_the_paper_hardware():
    cfg = load_io_config(next(p for p in EXAMPLES if "comedi" in p.name))
    assert cfg.scaling.position.gain == pytest.approx(0.0508 / 5)  # 5 V over the 50.8 mm stroke
    assert cfg.scaling.p1.gain * 5 == pytest.approx(690e3)  # 0-690 kPa abs over 0-5 V
    assert cfg.channels.inputs == ("0", "1", "2") and cfg.channels.outputs == ("0", "1")


def write(tmp_path, text: str) -> Path:
    p = tmp_path / "io.toml"
    p.write_text(text)
    return p


@pytest.mark.parametrize("text, words", [
    ('[io]\nbackend = "ethercat"', "io.backend = 'ethercat': allowed values are"),
    ('[io]\n[io.safety]\nmax_consecutive_misses = 0', "io.safety.max_consecutive_misses = 0: allowed range is [1,"),
    ('[io]\n[io.safety]\np_max = 1e3', "io.safety.p_min = 50000.0 Pa: must be below p_max = 1000.0 Pa"),
    ('[io]\n[io.scaling.position]\ngain = 0.0', "gain = 0: must not be zero"),
    ('[io]\n[io.timing]\nstrategy = "spin"\nrealtime = true', "not allowed with realtime = true"),
    ('[io]\n[io.udp]\nport = 70000', "io.udp.port = 70000: allowed range is [1, 65535]"),
    ('[io]\nbackend = "comedi"\n[io.channels]\nposition = "Dev1/ai0"', "io.channels.position = 'Dev1/ai0': comedi channels"),
    ('[io]\nbackend = "labjack"\n[io.channels]\nposition = "AIN0"\np1 = "AIN1"\np2 = "AIN2"\nvalve1 = "AIN3"\n'
     'valve2 = "DAC1"', "io.channels.valve1 = 'AIN3': LabJack channels"),
    ('[io]\nbackend = "comedi"\n[io.channels]\np1 = 0', "every input and every output needs its own channel"),
    ('[io]\nbogus = 1', "io: unknown key 'bogus'"),
    ('[rig]\nx = 1', "unknown table 'rig'"),
    ('backend = "sim"', "unknown table 'backend'"),
    ('', "no [io] table"),
    ('[io\n', "invalid TOML"),
])
def test_bad_values_are_one_line_naming_the_field(tmp_path, text, words):
    path = write(tmp_path, text)
    with pytest.raises(ParameterError) as info:
        load_io_config(path)
    message = str(info.value)
    assert words in message, message
    assert "\n" not in message and message.startswith(str(path))


def test_missing_file_is_a_parameter_error(tmp_path):
    with pytest.raises(ParameterError, match="no such I/O configuration file"):
        load_io_config(tmp_path / "nope.toml")


def test_rig_path_is_relative_to_the_io_file(tmp_path):
    cfg = load_io_config(write(tmp_path, '[io]\nrig = "rigs/mine.toml"'))
    assert Path(cfg.rig) == tmp_path / "rigs" / "mine.toml"


def test_registry_imports_vendor_backends_only_when_asked():
    # importing a vendor backend's module needs no vendor package (it imports nidaqmx etc. in open())
    for name in ("nidaqmx", "labjack", "comedi"):
        cls = backend_class(name)
        assert cls.name == name
    assert "labjack.ljm" not in sys.modules and "comedi.comedi" not in sys.modules
    assert set(backend_names()) >= {"sim", "udp", "nidaqmx", "comedi", "labjack"}


def test_missing_vendor_package_says_what_to_install(monkeypatch):
    from pneuservo.rt.io import RunContext, create_backend

    monkeypatch.setitem(sys.modules, "nidaqmx", None)  # an import of it fails
    cfg = IoConfig(backend=BackendName.NIDAQMX, channels=IoChannels(position="Dev1/ai0", p1="Dev1/ai1", p2="Dev1/ai2",
                                                                    valve1="Dev1/ao0", valve2="Dev1/ao1"))
    backend = create_backend(cfg, RunContext(None))
    with pytest.raises(ParameterError, match=r"pip install 'pneuservo\[nidaqmx\]'"):
        backend.open()


def test_clip_valve_never_passes_nan():
    assert clip_valve(float("nan")) == 5.0 and clip_valve(-1.0) == 0.0 and clip_valve(11.0) == 10.0
    assert clip_valve(6.5) == 6.5


@pytest.mark.parametrize("channel, gain, words", [
    ("position", 1e-300, "io.scaling.position.gain = 1e-300 m/V: its magnitude must be at least 1e-05 m/V"),
    ("p1", -1e-300, "io.scaling.p1.gain = -1e-300 Pa/V: its magnitude must be at least 100 Pa/V"),
    ("valve1", 1e-300, "io.scaling.valve1.gain = 1e-300 V/V: its magnitude must be at least 0.1 V/V"),
    ("valve2", -1.0, "io.scaling.valve2.gain = -1.0 V/V: must be positive, in [0.1, 100] V/V"),
    ("valve1", 1e3, "io.scaling.valve1.gain = 1000.0"),
    ("position", float("nan"), "io.scaling.position.gain"),
])
def test_scaling_gains_outside_a_sensible_magnitude_are_refused(tmp_path, channel, gain, words):
    for backend in ("comedi", "sim"):
        path = write(tmp_path, f"[io]\nbackend = \"{backend}\"\n[io.scaling.{channel}]\ngain = {gain!r}\n")
        with pytest.raises(ParameterError) as info:
            load_io_config(path)
        assert words in str(info.value) and "\n" not in str(info.value), str(info.value)


def test_a_reversed_sensor_is_allowed_on_hardware(tmp_path):
    cfg = load_io_config(write(tmp_path, '[io]\nbackend = "comedi"\n[io.scaling.position]\ngain = -0.01016\n'
                                         'offset = 0.0508\n'))
    assert cfg.scaling.position.gain == -0.01016


@pytest.mark.parametrize("backend", ["sim", "udp"])
def test_a_simulated_backend_refuses_a_scaling_it_would_ignore(tmp_path, backend):
    path = write(tmp_path, f'[io]\nbackend = "{backend}"\n[io.scaling.p2]\ngain = 100000.0\n')
    with pytest.raises(ParameterError) as info:
        load_io_config(path)
    assert "io.scaling.p2" in str(info.value) and "would ignore [io.scaling]" in str(info.value)
    # the default scaling written out is no change: accepted
    load_io_config(write(tmp_path, f'[io]\nbackend = "{backend}"\n[io.scaling.valve1]\ngain = 1.0\n'))


@pytest.mark.parametrize("backend", ["sim", "udp", "plant"])
def test_a_simulated_backend_refuses_channels_it_would_ignore(tmp_path, backend):
    plant = '[io.plant]\ntarget = "my_plant.py:make_plant"\n' if backend == "plant" else ""
    path = write(tmp_path, f'[io]\nbackend = "{backend}"\n{plant}[io.channels]\nposition = "Dev1/ai0"\n')
    with pytest.raises(ParameterError) as info:
        load_io_config(path)
    assert "io.channels.position" in str(info.value) and "would ignore [io.channels]" in str(info.value)
    load_io_config(write(tmp_path, f'[io]\nbackend = "{backend}"\n{plant}[io.channels]\nvalve2 = "1"\n'))  # the default


# a field of each backend's table set to a value other than its default
_OTHER_TABLE = {"sim": "realtime = true", "plant": 'target = "my_plant.py:make_plant"', "fmu": 'path = "rig.fmu"',
                "udp": "port = 47900", "nidaqmx": "watchdog_timeout = 0.05", "comedi": 'device = "/dev/comedi1"',
                "labjack": 'identifier = "470012345"'}


@pytest.mark.parametrize("backend, table", [("sim", "nidaqmx"), ("sim", "udp"), ("udp", "sim"), ("plant", "fmu"),
                                            ("nidaqmx", "labjack"), ("comedi", "sim"), ("labjack", "comedi"),
                                            ("fmu", "plant")])
def test_a_table_of_another_backend_is_refused_in_one_line(tmp_path, backend, table):
    """A file whose backend does not read one of its backend tables is most likely set to the wrong backend
    (a run meant for the rig on the simulation, or the other way round)."""
    own = {"plant": '[io.plant]\ntarget = "my_plant.py:make_plant"\n', "fmu": '[io.fmu]\npath = "rig.fmu"\n',
           "nidaqmx": '[io.channels]\nposition = "Dev1/ai0"\np1 = "Dev1/ai1"\np2 = "Dev1/ai2"\nvalve1 = "Dev1/ao0"\n'
                      'valve2 = "Dev1/ao1"\n',
           "labjack": '[io.channels]\nposition = "AIN0"\np1 = "AIN1"\np2 = "AIN2"\nvalve1 = "DAC0"\nvalve2 = "DAC1"\n'
           }.get(backend, "")
    head = f'[io]\nbackend = "{backend}"\n{own}'
    load_io_config(write(tmp_path, head))  # the file without the other table loads
    with pytest.raises(ParameterError) as info:
        load_io_config(write(tmp_path, f"{head}[io.{table}]\n{_OTHER_TABLE[table]}\n"))
    msg = str(info.value)
    assert f"io.{table}: the {backend} backend would ignore [io.{table}]" in msg and "\n" not in msg, msg
    assert f"set backend = '{table}'" in msg


def test_the_position_limits_left_out_follow_the_rig_s_stroke(tmp_path):
    """The defaults are the paper's 50.8 mm stroke ± 2 mm: an io file naming a rig of 100 mm stroke tripped at 52.8 mm."""
    import dataclasses

    from pneuservo.plant import default_rig, save_rig
    from pneuservo.rt.config import SafetyConfig

    paper = default_rig()
    long = dataclasses.replace(paper, cylinder=dataclasses.replace(paper.cylinder, stroke=0.1))
    save_rig(long, tmp_path / "long.toml")
    cfg = load_io_config(write(tmp_path, '[io]\nrig = "long.toml"'))
    assert (cfg.safety.x_min, cfg.safety.x_max) == (-0.002, pytest.approx(0.102))
    cfg = load_io_config(write(tmp_path, '[io]\nrig = "long.toml"\n[io.safety]\nx_max = 0.09'))
    assert (cfg.safety.x_min, cfg.safety.x_max) == (-0.002, 0.09)  # what the file gives stays
    short = dataclasses.replace(paper, cylinder=dataclasses.replace(paper.cylinder, stroke=0.01),
                                mechanics=dataclasses.replace(paper.mechanics, blocked_position=0.005))
    save_rig(short, tmp_path / "short.toml")
    cfg = load_io_config(write(tmp_path, '[io]\nrig = "short.toml"'))
    assert (cfg.safety.x_min, cfg.safety.x_max) == (pytest.approx(-0.001), pytest.approx(0.011))  # 10 % of 10 mm
    assert load_io_config(write(tmp_path, "[io]\n")).safety == SafetyConfig()  # the paper's rig: the defaults
    cfg = load_io_config(write(tmp_path, '[io]\nrig = "long.toml"\n[io.safety]\nx_min = 0.06'))
    assert (cfg.safety.x_min, cfg.safety.x_max) == (0.06, pytest.approx(0.102))  # beyond the paper's 52.8 mm: fine
    with pytest.raises(ParameterError, match=r"io\.safety\.x_min = 0\.2 m: must be below x_max = 0\.102"):
        load_io_config(write(tmp_path, '[io]\nrig = "long.toml"\n[io.safety]\nx_min = 0.2'))


@pytest.mark.parametrize("rules, message", [
    ('["drop@x"]', "io.udp.faults: fault rule 'drop@x': start and count must be whole numbers, value a number"),
    ('["melt@3"]', "io.udp.faults: fault rule 'melt@3': expected kind@start[:count[:value]] with kind one of drop,"),
    ('["delay@3:1:0"]', "io.udp.faults: fault rule 'delay@3:1:0': the delay must be in (0, 60] s"),
])
def test_a_fault_rule_is_checked_when_the_io_file_loads_not_first_by_the_server(tmp_path, rules, message):
    with pytest.raises(ParameterError) as err:
        load_io_config(write(tmp_path, f'[io]\nbackend = "udp"\n[io.udp]\nfaults = {rules}\n'))
    assert message in str(err.value)


def test_well_formed_fault_rules_load():
    from pneuservo.rt.config import UdpIo

    assert UdpIo(faults=("drop@1:2", "nan@5", "delay@0:3:0.5")).faults == ("drop@1:2", "nan@5", "delay@0:3:0.5")
