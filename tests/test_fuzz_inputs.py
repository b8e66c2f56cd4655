"""Fuzzing what a user hands pneuservo: scenario files, ``--set``, rig files, calibration files, CLI numbers.

Every input is either accepted or refused with one :class:`~pneuservo.params.ParameterError`
line (at the CLI: one red line, exit code 2, no file written); never a traceback. Inputs
that are bad by construction (a number outside its declared range, NaN, a wrong type, an
unknown key) are always refused, and the message names the field. Rigs drawn from the
allowed ranges either run to a finite result or stop with a message naming the time; a
non-finite run is never returned.
"""

from __future__ import annotations

import dataclasses
import math
import typing

import numpy as np
import pytest
import tomli_w
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from cli_runner import run_cli
from pneuservo.control import ApcGains, ApcSettings, CalibrationError, load_calibration
from pneuservo.params import ParameterError
from pneuservo.plant import RigParams, default_rig, load_rig
from pneuservo.runs import run
from pneuservo.sim.plan import prepare
from pneuservo.sim.run import check_scenario
from pneuservo.sim.scenario import (
    apply_overrides,
    builtin_scenario,
    builtin_scenario_names,
    load_scenario,
    scenario_to_dict,
)


def fuzz(max_examples: int) -> settings:
    """Hypothesis settings of these tests: no deadline (first calls compile kernels), fixtures allowed."""
    return settings(max_examples=max_examples, deadline=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
SCENARIOS = builtin_scenario_names()


# --------------------------------------------------------------------------- the declared fields


def _spec_fields(cls: type, prefix: str) -> list[tuple[str, dict, type]]:
    """(dotted key, spec metadata, type) of every numeric field with a declared range, nested dataclasses included."""
    hints = typing.get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        hint = hints[f.name]
        if dataclasses.is_dataclass(hint):
            out += _spec_fields(hint, f"{prefix}{f.name}.")
        elif "unit" in f.metadata and hint in (int, float):
            out.append((f"{prefix}{f.name}", dict(f.metadata), hint))
    return out


RIG_FIELDS = _spec_fields(RigParams, "")
APC_FIELDS = _spec_fields(ApcGains, "apc.gains.") + _spec_fields(ApcSettings, "apc.settings.")


def _bad_values(meta: dict, kind: type) -> list:
    """Values that the declared range and type rule out."""
    lo, hi = meta["lo"], meta["hi"]
    bad: list = [math.nan, math.inf, -math.inf, "3", [1.0], {"a": 1.0}, True]
    if math.isfinite(lo):
        bad.append(lo - max(1.0, abs(lo)))
        if meta["lo_open"]:
            bad.append(lo)
    if math.isfinite(hi):
        bad.append(hi + max(1.0, abs(hi)))
        if meta["hi_open"]:
            bad.append(hi)
    if kind is int:
        bad.append(1.5)
    return [v for v in bad if not (kind is int and isinstance(v, float) and not math.isfinite(v))] + (
        [math.nan] if kind is float else [])


def _cases(fields):
    return [(key, value) for key, meta, kind in fields for value in _bad_values(meta, kind)]


RIG_CASES = _cases(RIG_FIELDS)
APC_CASES = _cases(APC_FIELDS)


def _one_line(exc: BaseException) -> str:
    text = str(exc)
    assert "\n" not in text and "Traceback" not in text, text
    return text


def _nested(key: str, value) -> dict:
    out: dict = {}
    node = out
    parts = key.split(".")
    for p in parts[:-1]:
        node = node.setdefault(p, {})
    node[parts[-1]] = value
    return out


# --------------------------------------------------------------------------- random TOML documents

_scalars = st.one_of(
    st.integers(min_value=-(2**63), max_value=2**63 - 1),
    st.floats(allow_nan=True, allow_infinity=True),
    st.booleans(),
    st.text(max_size=12),
)
_keys = st.one_of(st.sampled_from(["kind", "name", "time", "value", "duration", "rig", "apc", "gains", "reference",
                                   "frequency", "mechanics", "moving_mass", "d_n", "schema_version", "valve1"]),
                  st.text(min_size=1, max_size=8))
toml_values = st.recursive(_scalars, lambda inner: st.lists(inner, max_size=4) | st.dictionaries(_keys, inner, max_size=3),
                           max_leaves=8)


def _paths(doc, prefix=()):
    yield prefix
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            yield from _paths(v, prefix + (i,))


@st.composite
def mutated(draw, doc: dict):
    """``doc`` with one to three random edits: a value replaced, a key removed or added, a table made a value."""
    import copy

    doc = copy.deepcopy(doc)
    for _ in range(draw(st.integers(1, 3))):
        paths = [p for p in _paths(doc) if p]
        if not paths:
            break
        path = draw(st.sampled_from(paths))
        parent = doc
        for k in path[:-1]:
            parent = parent[k]
        action = draw(st.sampled_from(["replace", "delete", "add", "wrap"]))
        last = path[-1]
        if action == "replace":
            parent[last] = draw(toml_values)
        elif action == "delete" and isinstance(parent, dict):
            del parent[last]
        elif action == "add" and isinstance(parent, dict):
            parent[draw(_keys)] = draw(toml_values)
        elif action == "wrap":
            parent[last] = [parent[last]]
    return doc


def _toml(doc: dict) -> str | None:
    try:
        return tomli_w.dumps(doc)
    except (TypeError, ValueError):  # a document TOML cannot hold (a top-level array of mixed types, say)
        return None


# --------------------------------------------------------------------------- scenario files


@fuzz(600)
@given(data=st.data(), name=st.sampled_from(SCENARIOS))
def test_mutated_scenario_files_are_loaded_or_refused_in_one_line(tmp_path_factory, data, name):
    doc = data.draw(mutated(scenario_to_dict(builtin_scenario(name))))
    text = _toml(doc)
    assume(text is not None)
    path = tmp_path_factory.mktemp("sc") / "s.toml"
    path.write_text(text)
    try:
        sc = load_scenario(path)
    except ParameterError as exc:
        assert str(path) in _one_line(exc)
        return
    check_scenario_or_refuse(sc)


def check_scenario_or_refuse(sc) -> None:
    try:
        check_scenario(sc)
    except ParameterError as exc:
        _one_line(exc)


SCENARIO_FIELD_CASES = [
    ("duration", v) for v in (0.0, -1.0, 4e4, math.nan, math.inf, "10", True)
] + [("seed", v) for v in (-1, 2**64, 1.5, "4")] + [
    ("metrics_start", v) for v in (-1.0, 1e9, math.nan)
] + [("reference.frequency", v) for v in (0.0, -2.0, math.nan, "1")] + [
    ("name", v) for v in ("../x", "/abs/path", "a/b", "", ".hidden", "x" * 101, 5, ["a"])
] + [("mode", v) for v in ("speed", 3, ["position"])] + [("controller", v) for v in ("lqr", 1)] + [
    ("reference.kind", v) for v in ("triangle", ["sine"], 7)
] + [("calibration", v) for v in ("maybe", 0)]


@pytest.mark.parametrize("key, value", SCENARIO_FIELD_CASES)
def test_bad_scenario_fields_are_refused_naming_the_field(tmp_path, key, value):
    doc = scenario_to_dict(builtin_scenario("position_adaptive"))
    node = doc
    parts = key.split(".")
    for p in parts[:-1]:
        node = node[p]
    node[parts[-1]] = value
    path = tmp_path / "s.toml"
    path.write_text(tomli_w.dumps(doc))
    with pytest.raises(ParameterError) as info:
        load_scenario(path)
    assert parts[-1] in _one_line(info.value)


# --------------------------------------------------------------------------- --set


_set_keys = st.one_of(
    st.sampled_from(["rig", "apc", "apc.gains", "apc.settings", "baseline", "reference", "reference.kind",
                     "reference.frequency", "disturbances", "disturbances.0", "disturbances.0.time",
                     "disturbances.-1.time", "disturbances.99.time", "disturbances.x.time", "duration", "seed",
                     "name", "rig.mechanics", "rig.mechanics.moving_mass", "rig.valve_base.overlap_negative",
                     "apc.gains.k", "apc.settings.leakage_model", "baseline.kp", "rig.nosuch.field", "nosuch",
                     "reference.time", "mode", "controller", "calibration_file", ".", "a..b", "=", ""]),
    st.lists(_keys, min_size=1, max_size=4).map(".".join),
)
_set_values = st.one_of(
    st.sampled_from(["5", "-1", "nan", "inf", "1e308", "true", "'text'", "[1, 2]", "[1, 'a']", "{a = 1}",
                     "{kind = 'sine'}", "[[[1]]]", "", "'../../x'", "0", "1.5", "'sine'", "[]"]),
    st.text(max_size=15),
)


@fuzz(800)
@given(pairs=st.lists(st.tuples(_set_keys, _set_values), min_size=1, max_size=3),
       name=st.sampled_from(["position_step_load", "position_impacts", "force_sine_1hz", "deadband_learning"]))
def test_set_overrides_are_applied_or_refused_in_one_line(pairs, name):
    try:
        sc = apply_overrides(builtin_scenario(name), [f"{k}={v}" for k, v in pairs])
    except ParameterError as exc:
        _one_line(exc)
        return
    check_scenario_or_refuse(sc)


@pytest.mark.parametrize("key, value", APC_CASES)
def test_out_of_range_controller_settings_are_refused_naming_the_field(key, value):
    text = tomli_w.dumps({"v": value})[4:].strip()
    with pytest.raises(ParameterError) as info:
        sc = apply_overrides(builtin_scenario("position_adaptive"), [f"{key}={text}"])
        check_scenario(sc)
    assert key.split(".")[-1] in _one_line(info.value)


# --------------------------------------------------------------------------- rig files


@pytest.mark.parametrize("key, value", RIG_CASES)
def test_out_of_range_rig_values_are_refused_naming_the_field(tmp_path, key, value):
    path = tmp_path / "rig.toml"
    path.write_text(tomli_w.dumps(_nested(key, value)))
    with pytest.raises(ParameterError) as info:
        load_rig(path)
    message = _one_line(info.value)
    assert key.split(".")[-1] in message and "rig.toml" in message


@fuzz(500)
@given(data=st.data())
def test_mutated_rig_files_are_loaded_or_refused_in_one_line(tmp_path_factory, data):
    from pneuservo.params import to_dict

    doc = data.draw(mutated(to_dict(default_rig())))
    text = _toml(doc)
    assume(text is not None)
    path = tmp_path_factory.mktemp("rig") / "r.toml"
    path.write_text(text)
    try:
        load_rig(path)
    except ParameterError as exc:
        assert str(path) in _one_line(exc)


# --------------------------------------------------------------------------- calibration files


@pytest.fixture(scope="module")
def calibration_doc():
    import tomllib

    from pneuservo.control import AdaptiveController

    ctrl = AdaptiveController()
    ctrl.set_deadband(1, 0.515, 0.354, 0.012)
    ctrl.set_deadband(2, 0.389, 0.549, -0.02)
    return tomllib.loads(ctrl.calibration().to_toml())


@fuzz(500)
@given(data=st.data())
def test_mutated_calibration_files_are_loaded_or_refused_in_one_line(tmp_path_factory, calibration_doc, data):
    doc = data.draw(mutated(calibration_doc))
    text = _toml(doc)
    assume(text is not None)
    path = tmp_path_factory.mktemp("cal") / "c.toml"
    path.write_text(text)
    try:
        load_calibration(path)
    except CalibrationError as exc:
        assert str(path) in _one_line(exc)


@pytest.mark.parametrize("key, value", [
    ("schema_version", v) for v in (1.0, True, "1", 2, [1])
] + [("schema", v) for v in ("other", 1)] + [
    (f"valve{i}.{f}", v) for i in (1, 2) for f in ("d_n", "d_p") for v in (0.0, -0.5, 9.0, math.nan, "x", True)
] + [("spline_power", v) for v in (4, 5.0, True, "5", 11)] + [
    (t, v) for t in ("cylinder", "gains", "settings", "valve1") for v in (5, "x", [1, 2])
] + [("rig_id", v) for v in (5, ["a"])])
def test_bad_calibration_fields_are_refused_naming_the_field(tmp_path, calibration_doc, key, value):
    import copy

    doc = copy.deepcopy(calibration_doc)
    node = doc
    parts = key.split(".")
    for p in parts[:-1]:
        node = node[p]
    node[parts[-1]] = value
    path = tmp_path / "c.toml"
    path.write_text(tomli_w.dumps(doc))
    with pytest.raises(CalibrationError) as info:
        load_calibration(path)
    assert parts[-1] in _one_line(info.value)


# --------------------------------------------------------------------------- files that are not TOML at all


@fuzz(300)
@given(raw=st.one_of(
    st.binary(max_size=200),
    st.integers(33, 400).map(lambda n: ("a = " + "[" * n + "]" * n).encode()),
    st.integers(33, 400).map(lambda n: ("a = " + "{b = " * n + "1" + "}" * n).encode()),
    st.text(max_size=100).map(lambda s: s.encode("utf-16")),
))
def test_files_that_are_not_toml_are_refused_by_every_loader(tmp_path_factory, raw):
    path = tmp_path_factory.mktemp("raw") / "f.toml"
    path.write_bytes(raw)
    for load in (load_scenario, load_rig, load_calibration):
        try:
            load(path)
        except ParameterError as exc:
            assert str(path) in _one_line(exc)


def test_devices_folders_and_huge_files_are_refused(tmp_path):
    huge = tmp_path / "huge.toml"
    huge.write_bytes(b"# " + b"x" * 2_000_000 + b"\n")
    for path in ("/dev/zero", "/dev/null", str(tmp_path), str(huge), str(tmp_path / "missing.toml")):
        for load in (load_scenario, load_rig, load_calibration):
            with pytest.raises(ParameterError) as info:
                load(path)
            assert path in _one_line(info.value)


# --------------------------------------------------------------------------- the command line


def _no_files(folder) -> bool:
    return not folder.exists() or not any(folder.rglob("*"))


@fuzz(150)
@given(data=st.data(), name=st.sampled_from(SCENARIOS))
def test_cli_refuses_bad_scenario_files_in_one_line_and_writes_nothing(tmp_path_factory, data, name):
    tmp = tmp_path_factory.mktemp("cli")
    doc = scenario_to_dict(builtin_scenario(name))
    if data.draw(st.booleans()):
        key, value = data.draw(st.sampled_from(SCENARIO_FIELD_CASES))
    else:
        key, value = data.draw(st.sampled_from([k for k, *_ in RIG_FIELDS])), None
        meta = dict((k, m) for k, m, _ in RIG_FIELDS)[key]
        value = data.draw(st.sampled_from(_bad_values(meta, float)))
        key = "rig." + key
    node = doc
    parts = key.split(".")
    for p in parts[:-1]:
        node = node.setdefault(p, {})
    node[parts[-1]] = value
    path = tmp / "s.toml"
    path.write_text(tomli_w.dumps(doc))
    out = tmp / "out"
    res = run_cli(["simulate", str(path), "--out", str(out)])
    assert res.exit_code == 2, res.output
    assert res.stderr.startswith("error:") and res.stderr.count("\n") == 1, res.stderr
    assert parts[-1] in res.stderr and "Traceback" not in res.output
    assert _no_files(out)


BAD_NUMBERS = ["nan", "inf", "-inf", "-1", "1e308", "abc", "", "0x10", "1,5", "--", "11", "-0.5"]


@fuzz(200)
@given(option=st.sampled_from(["--u1", "--u2", "--duration", "--seed"]), value=st.sampled_from(BAD_NUMBERS))
def test_cli_refuses_bad_openloop_numbers_in_one_line_and_writes_nothing(tmp_path_factory, option, value):
    assume((option, value) not in {("--duration", "11"), ("--seed", "11")})  # the two valid pairs
    tmp = tmp_path_factory.mktemp("ol")
    other = ["--duration", "0.01"] if option != "--duration" else ["--seed", "0"]
    res = run_cli(["openloop", option, value, *other, "--out", str(tmp / "o")])
    assert res.exit_code == 2, (option, value, res.output)
    assert res.stderr.startswith("error:") and res.stderr.count("\n") == 1, res.stderr
    assert "Traceback" not in res.output and _no_files(tmp / "o")


@fuzz(150)
@given(args=st.sampled_from([["--n", v] for v in ("0", "-3", "1e3", "x", "200000")]
                            + [["--seed", v] for v in ("-1", "nan", "1.5")]
                            + [["--workers", v] for v in ("0", "-2", "many")]
                            + [["--backend", v] for v in ("spark", "", "LOCAL")]
                            + [["--scheduler", "tcp://nowhere:1"]]))
def test_cli_refuses_bad_robustness_options_in_one_line_and_writes_nothing(tmp_path_factory, args):
    tmp = tmp_path_factory.mktemp("rb")
    res = run_cli(["robustness", *args, "--out", str(tmp / "o")])
    assert res.exit_code == 2, (args, res.output)
    assert res.stderr.startswith("error:") and res.stderr.count("\n") == 1, res.stderr
    assert _no_files(tmp / "o")


def test_cli_never_writes_outside_the_out_folder(tmp_path):
    for name in ("../escape", "/tmp/escape", "a/b"):
        path = tmp_path / "s.toml"
        doc = scenario_to_dict(builtin_scenario("position_adaptive"))
        doc["name"] = name
        path.write_text(tomli_w.dumps(doc))
        res = run_cli(["simulate", str(path), "--out", str(tmp_path / "out")])
        assert res.exit_code == 2 and "name" in res.stderr
    assert _no_files(tmp_path / "out") and not (tmp_path / "escape.parquet").exists()


def test_cli_out_that_is_a_file_is_refused(tmp_path):
    f = tmp_path / "afile"
    f.write_text("keep me")
    for args in (["openloop", "--duration", "0.01"], ["reproduce", "--only", "force_sine_1hz"],
                 ["simulate", "position_adaptive"], ["robustness", "--n", "1"]):
        res = run_cli([*args, "--out", str(f)])
        assert res.exit_code == 2 and "is a file, not a folder" in res.stderr, (args, res.output)
    assert f.read_text() == "keep me"


# --------------------------------------------------------------------------- physics from allowed values


def _log_uniform(lo: float, hi: float):
    lo_pos = max(lo, 1e-12) if lo <= 0 else lo
    hi = min(hi, 1e12)
    return st.floats(math.log10(lo_pos), math.log10(hi)).map(lambda e: 10.0 ** e)


#: rig values the issue names as making the plant non-finite, drawn over their whole allowed range
EXTREME_FIELDS = {
    "mechanics.moving_mass": (1e-6, 1000.0),
    "mechanics.load_force": (1.0, 1e5),
    "mechanics.viscous_friction": (1e-3, 1e5),
    "mechanics.coulomb_friction": (1e-3, 1000.0),
    "mechanics.spring_stiffness": (1.0, 1e8),
    "valve_base.sonic_conductance": (1e-15, 1e-5),
    "cylinder.dead_volume_base": (1e-9, 1e-2),
}


@fuzz(120)
@given(data=st.data())
def test_allowed_rigs_run_to_a_finite_result_or_stop_with_the_time(data):
    changes = {}
    for key in data.draw(st.lists(st.sampled_from(sorted(EXTREME_FIELDS)), min_size=1, max_size=3, unique=True)):
        lo, hi = EXTREME_FIELDS[key]
        changes[key] = data.draw(_log_uniform(lo, hi))
    overrides = [f"rig.{k}={v!r}" for k, v in changes.items()] + ["calibration='none'", "duration=0.05",
                                                                   "metrics_start=0.01"]
    try:
        sc = apply_overrides(builtin_scenario("position_adaptive"), overrides)
        result = run(prepare(sc))
    except ParameterError as exc:
        message = _one_line(exc)
        assert "non-finite" not in message or " at t = " in message
        return
    for name, values in result.signals.items():
        assert np.all(np.isfinite(values)), f"{name} is not finite for {changes}"


# --------------------------------------------------------------------------- the newer commands' files and options
#
# tune, identify, run --io (io files, valve programmes), --gains and --calibration files: every case is
# refused with exit code 2, one line naming the option or field, no traceback, nothing written (no
# output folder, and an input file such as a --storage journal keeps its bytes).


@pytest.fixture(scope="module")
def inputs(tmp_path_factory, calibration_doc):
    """A folder of input files, good and bad, that the cases below name."""
    import os

    import pyarrow as pa
    import pyarrow.parquet as pq

    from pneuservo.sim.open_loop import simulate_open_loop
    from pneuservo.sim.programme import Programme, Segment

    d = tmp_path_factory.mktemp("inputs")
    (d / "garbage.log").write_bytes(b"{bad}\n")
    (d / "image.png").write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(range(256)) * 8)
    (d / "half.log").write_bytes(b'{"op_code":0,"worker_id":"w","study_name":"s","directions":[1]}\n{"op_co')
    (d / "settings.toml").write_text("[rig]\nname = 'mine'\n")
    os.mkfifo(d / "fifo.csv")
    (d / "bad_rig.toml").write_text("[mechanics]\nmoving_mass = -1.0\n")
    (d / "rig.toml").write_text("[mechanics]\nmoving_mass = 0.3\n")
    (d / "deep.json").write_text("[" * 200_000)  # within the size limit; deeper than json's recursion
    # a log, and the same log with text in u1
    n = 1500
    u1 = np.full(n, 5.0)
    u1[200:600], u1[900:1300] = 6.0, 4.0
    log = simulate_open_loop(default_rig(), u1, 10.0 - u1, 1.5, seed=3).save(d / "log.parquet")
    table = pq.read_table(log)
    i = table.column_names.index("u1")
    field = pa.field("u1", pa.string(), metadata=table.schema.field("u1").metadata)
    text = table.set_column(i, field, pa.array([repr(v) for v in table.column("u1").to_pylist()]))
    pq.write_table(text.replace_schema_metadata(table.schema.metadata), d / "text.parquet")
    (d / "log.csv").write_text(",".join(["t [s]", "u1 [V]", "u2 [V]", "x_meas [m]", "p1_meas [Pa]", "p2_meas [Pa]"])
                               + "\n" + "".join(f"{k / 1000},5,5,0.02,2e5,2e5\n" for k in range(1200)))
    (d / "units.toml").write_text('[units]\nf_ext = "kN"\n')
    # I/O files
    (d / "io_tiny_gain.toml").write_text('[io]\nbackend = "comedi"\n[io.scaling.position]\ngain = 1e-300\n')
    (d / "io_negative_valve.toml").write_text('[io]\nbackend = "comedi"\n[io.scaling.valve1]\ngain = -1.0\n')
    (d / "io_sim_scaled.toml").write_text('[io]\nbackend = "sim"\n[io.scaling.p1]\ngain = 2e5\n')
    (d / "io_unknown.toml").write_text('[io]\nbackend = "sim"\nspeed = 3\n')
    (d / "io.toml").write_text('[io]\nbackend = "sim"\n[io.feed]\nenabled = false\n')
    # valve programmes
    long = Programme("long", "", False, tuple(Segment("hold", 3600.0) for _ in range(100)))
    (d / "long.toml").write_text(long.to_toml())
    short = Programme("short", "", False, (Segment("hold", 1.0),)).to_toml()
    (d / "negative.toml").write_text(short.replace("duration = 1.0", "duration = -1.0"))
    (d / "unknown_kind.toml").write_text(short.replace('kind = "hold"', 'kind = "jump"'))
    # gains files
    (d / "gains_controller.toml").write_text('schema = "pneuservo.gains"\nschema_version = 1\ncontroller = "lqr"\n')
    (d / "gains_k.toml").write_text('schema = "pneuservo.gains"\nschema_version = 1\ncontroller = "apc"\n'
                                    "[gains]\nk = -3.0\n")
    (d / "gains_none.toml").write_text('controller = "apc"\n')
    (d / "gains_apc.toml").write_text('schema = "pneuservo.gains"\nschema_version = 1\ncontroller = "apc"\n'
                                      "[gains]\nk = 3.0\n")
    # calibration files, each with one learned value missing
    import copy

    for valve in ("valve1", "valve2"):
        for key in ("d_n", "d_p", "b0"):
            doc = copy.deepcopy(calibration_doc)
            del doc[valve][key]
            (d / f"cal_{valve}_{key}.toml").write_text(tomli_w.dumps(doc))
    return d


def _tune(*args):
    return ["tune", "--trials", "2", *args]


#: (case id, arguments with {d} for the inputs folder and {out} for the output folder, words in the line)
CLI_CASES = [
    ("tune-seed-64-bit", _tune("--seed", str(2**64), "--out", "{out}"), ["--seed", "4294967295"]),
    ("tune-seed-negative", _tune("--seed", "-1", "--out", "{out}"), ["--seed"]),
    ("tune-trials-0", ["tune", "--trials", "0", "--out", "{out}"], ["--trials"]),
    ("tune-population", _tune("--population", "2000", "--out", "{out}"), ["--population"]),
    ("tune-percentile-nan", _tune("--percentile", "nan", "--out", "{out}"), ["--percentile"]),
    ("tune-weight-without-scenario", _tune("--weight", "1", "--out", "{out}"), ["--weight"]),
    ("tune-param-box", _tune("--param", "k=5:1", "--out", "{out}"), ["k"]),
    ("tune-storage-garbage", _tune("--storage", "{d}/garbage.log", "--out", "{out}"), ["--storage", "not an Optuna journal"]),
    ("tune-storage-png", _tune("--storage", "{d}/image.png", "--out", "{out}"), ["--storage", "not an Optuna journal"]),
    ("tune-storage-half-line", _tune("--storage", "{d}/half.log", "--out", "{out}"), ["--storage", "cut short"]),
    ("tune-storage-toml", _tune("--storage", "{d}/settings.toml", "--out", "{out}"), ["--storage", "not an Optuna"]),
    ("tune-storage-dev-zero", _tune("--storage", "/dev/zero", "--out", "{out}"), ["--storage", "not a regular file"]),
    ("tune-storage-fifo", _tune("--storage", "{d}/fifo.csv", "--out", "{out}"), ["--storage", "not a regular file"]),
    ("tune-scheduler-syntax", _tune("--backend", "dask", "--scheduler", "::::", "--out", "{out}"), ["--scheduler"]),
    ("tune-scheduler-port", _tune("--backend", "dask", "--scheduler", "tcp://h:0", "--out", "{out}"), ["--scheduler"]),
    ("tune-bad-rig", _tune("--rig", "{d}/bad_rig.toml", "--out", "{out}"), ["moving_mass"]),
    ("tune-scenario-twice", _tune("--scenario", "position_adaptive", "--scenario", "position_adaptive", "--out",
                                  "{out}"), ["--scenario position_adaptive", "given twice"]),
    ("tune-amplitude-nan", _tune("--amplitude", "nan", "--out", "{out}"), ["--amplitude nan m", "(0, 0.0254] m"]),
    ("identify-fit-comma", ["identify", "{d}/log.parquet", "--fit", ",", "--out", "{out}/rig.toml"],
     ["--fit ','", "names no field"]),
    ("tune-io-weight", ["tune", "--io", "{d}/io.toml", "--scenario", "position_adaptive", "--weight", "2", "--out",
                        "{out}"], ["--weight", "with --io"]),
    ("tune-io-aggregate", ["tune", "--io", "{d}/io.toml", "--aggregate", "percentile", "--out", "{out}"],
     ["--aggregate", "with --io"]),
    ("tune-io-robust-seed", ["tune", "--io", "{d}/io.toml", "--robust-seed", "3", "--out", "{out}"], ["--robust-seed", "with --io"]),
    ("tune-io-prediction-rigs", ["tune", "--io", "{d}/io.toml", "--prediction-rigs", "3", "--out", "{out}"],
     ["--prediction-rigs", "with --io"]),
    ("tune-prediction-rigs-no-fit", _tune("--prediction-rigs", "3", "--out", "{out}"), ["--prediction-rigs", "no fit"]),
    ("tune-plausible-deep", _tune("--rig", "{d}/rig.toml", "--plausible", "{d}/deep.json", "--out", "{out}"),
     ["--plausible", "nested too deeply"]),
    ("run-prediction-deep", ["run", "position_adaptive", "--io", "{d}/io.toml", "--gains", "{d}/gains_apc.toml",
                             "--prediction", "{d}/deep.json", "--out", "{out}"], ["--prediction", "nested too deeply"]),
    ("tune-plausible-fifo", _tune("--rig", "{d}/rig.toml", "--plausible", "{d}/fifo.csv", "--out", "{out}"),
     ["--plausible", "not a regular file"]),
    ("run-prediction-fifo", ["run", "position_adaptive", "--io", "{d}/io.toml", "--gains", "{d}/gains_apc.toml",
                             "--prediction", "{d}/fifo.csv", "--out", "{out}"], ["--prediction", "not a regular file"]),
    ("identify-fifo", ["identify", "{d}/fifo.csv", "--out", "{out}/rig.toml"], ["fifo.csv", "not a regular file"]),
    ("identify-device", ["identify", "/dev/zero", "--out", "{out}/rig.toml"], ["/dev/zero"]),
    ("identify-text-column", ["identify", "{d}/text.parquet", "--out", "{out}/rig.toml"], ["'u1'", "text"]),
    ("identify-unit-not-read", ["identify", "{d}/log.csv", "--columns", "{d}/units.toml", "--out", "{out}/rig.toml"],
     ["f_ext", "[units]"]),
    ("identify-out-not-toml", ["identify", "{d}/log.parquet", "--out", "{out}/rig.txt"], ["--out"]),
    ("identify-holdout", ["identify", "{d}/log.parquet", "--holdout", "0.9", "--out", "{out}/rig.toml"], ["--holdout"]),
    ("identify-starts", ["identify", "{d}/log.parquet", "--starts", "-1", "--out", "{out}/rig.toml"], ["--starts"]),
    ("identify-seed", ["identify", "{d}/log.parquet", "--seed", str(2**32), "--out", "{out}/rig.toml"], ["--seed"]),
    ("identify-workers", ["identify", "{d}/log.parquet", "--workers", "0", "--out", "{out}/rig.toml"], ["--workers"]),
    ("identify-structure", ["identify", "{d}/log.parquet", "--structure", "deep", "--out", "{out}/rig.toml"],
     ["--structure"]),
    ("identify-columns-device", ["identify", "{d}/log.csv", "--columns", "/dev/zero", "--out", "{out}/rig.toml"],
     ["/dev/zero"]),
    ("io-gain-tiny", ["run", "position_adaptive", "--io", "{d}/io_tiny_gain.toml", "--out", "{out}"],
     ["io.scaling.position.gain", "1e-05"]),
    ("io-valve-gain-negative", ["run", "position_adaptive", "--io", "{d}/io_negative_valve.toml", "--out", "{out}"],
     ["io.scaling.valve1.gain", "positive"]),
    ("io-sim-ignores-scaling", ["run", "position_adaptive", "--io", "{d}/io_sim_scaled.toml", "--out", "{out}"],
     ["io.scaling.p1", "ignore"]),
    ("io-unknown-key", ["run", "position_adaptive", "--io", "{d}/io_unknown.toml", "--out", "{out}"], ["speed"]),
    ("io-device", ["run", "position_adaptive", "--io", "/dev/zero", "--out", "{out}"], ["/dev/zero"]),
    ("programme-too-long", ["run", "{d}/long.toml", "--io", "{d}/io.toml", "--out", "{out}"],
     ["360000 s in all", "GB of memory", "at most 36000 s"]),
    ("programme-negative-segment", ["run", "{d}/negative.toml", "--io", "{d}/io.toml", "--out", "{out}"],
     ["segments[0]"]),
    ("programme-unknown-segment", ["run", "{d}/unknown_kind.toml", "--io", "{d}/io.toml", "--out", "{out}"],
     ["'hold', 'ramp', 'chirp'"]),
    ("gains-controller", ["simulate", "position_adaptive", "--gains", "{d}/gains_controller.toml", "--out", "{out}"],
     ["controller"]),
    ("gains-range", ["simulate", "position_adaptive", "--gains", "{d}/gains_k.toml", "--out", "{out}"], ["k"]),
    ("gains-no-schema", ["simulate", "position_adaptive", "--gains", "{d}/gains_none.toml", "--out", "{out}"],
     ["schema"]),
    ("gains-image", ["simulate", "position_adaptive", "--gains", "{d}/image.png", "--out", "{out}"], ["image.png"]),
    ("step-load-too-early", ["simulate", "position_step_load", "--set", "disturbances.0.time=1", "--out", "{out}"],
     ["disturbances.0.time", "[2, 13.999)"]),
] + [
    (f"calibration-{valve}-{key}", ["simulate", "position_adaptive", "--calibration", f"{{d}}/cal_{valve}_{key}.toml",
                                    "--out", "{out}"], [f"{valve}.{key}", "missing"])
    for valve in ("valve1", "valve2") for key in ("d_n", "d_p", "b0")
]


def _snapshot(folder):
    return {p.name: (p.read_bytes() if p.is_file() else None) for p in folder.iterdir()}


@pytest.mark.parametrize("case, args, words", CLI_CASES, ids=[c[0] for c in CLI_CASES])
def test_newer_commands_refuse_bad_files_and_options_in_one_line_and_write_nothing(tmp_path, inputs, case, args,
                                                                                    words):
    before = {p.name: p.stat().st_mtime_ns for p in inputs.iterdir()}
    contents = {n: b for n, b in _snapshot(inputs).items() if not n.endswith(".csv") or n == "log.csv"}
    out = tmp_path / "out"
    res = run_cli([a.format(d=inputs, out=out) for a in args], cwd=tmp_path)
    assert res.exit_code == 2, (case, res.output)
    assert res.stderr.startswith("error:") and res.stderr.count("\n") == 1, (case, res.stderr)
    assert "Traceback" not in res.output
    for w in words:
        assert w in res.stderr, (case, w, res.stderr)
    assert _no_files(out) and sorted(p.name for p in tmp_path.iterdir()) in ([], ["out"]), case
    after = {p.name: p.stat().st_mtime_ns for p in inputs.iterdir()}
    assert after == before, case  # no input touched, nothing added beside them (no journal lock)
    assert {n: b for n, b in _snapshot(inputs).items() if n in contents} == contents
