"""``pneuservo bench --transfer DIR``: option checking, and the Measurements of a chain's result.

The real chain (``tests/transfer/chain.py``) takes over a minute even in quick mode, so here DIR is a
stand-in folder whose ``chain.py`` returns a made-up result after one real CLI step; the real chain's
own tests are in ``tests/transfer``.
"""

import json
import math
import textwrap

from cli_runner import run_cli
from pneuservo.bench.report import TARGETS
from pneuservo.bench.transfer import transfer_measurements
from pneuservo.tuning.objective import chatter_limit

SCENARIOS = ("position_adaptive", "position_sine_5hz")


def _run(rms, chatter, saturation=0.0, verdict=None):
    return {"rms_mm": rms, "max_mm": 3 * rms, "chatter": chatter, "saturation": saturation, "samples": 5000,
            "completed": True, "summary_rms_mm": rms, "prediction_verdict": verdict, "prediction_line": None}


def fake_result():
    """A result shaped like ``run_chain``'s, with an extra gain label and an extra top-level key."""
    pred = {sc: {"rms_error_mm": {"fitted": 1.0, "low": 0.8, "high": high}, "amplitude_m": 0.02, "offset_m": 0.05}
            for sc, high in zip(SCENARIOS, (1.2, 4.0))}
    return {
        "steps": [{"command": ["pneuservo", "excitation"], "exit_code": 0, "seconds": 0.1, "tail": ""},
                  {"command": ["pneuservo", "run", "position_sine_5hz"], "exit_code": 1, "seconds": 0.2,
                   "tail": "error: the plant stopped"}],
        "failures": [{"command": ["pneuservo", "run", "position_sine_5hz"], "exit_code": 1, "seconds": 0.2,
                      "tail": "error: the plant stopped"}],
        "identify": {"verdict": {"tunable": False, "level": "not good enough", "reason": "..."},
                     "unexplained": 1234.5, "nrmse_worst": {"fit": 0.01, "held": 0.03}, "fields": {}},
        "tune": {"summary": {}, "prediction": {"scenarios": pred}},
        "runs": {"position_adaptive": {"plant_options": {}, "default": _run(0.10, 0.02),
                                       "tuned": _run(0.12, 0.05, verdict="inside"),
                                       "commissioned": _run(0.08, 0.01)},
                 "position_sine_5hz": {"plant_options": {}, "default": _run(2.0, 0.1), "tuned": None,
                                       "commissioned": _run(1.0, 0.1, verdict="above")}},
        "something_new": [1, 2, 3],
    }


def test_the_measurements_of_a_chain_result():
    res = fake_result()
    ms = {m.name: m for m in transfer_measurements("x", res, 12.5)}
    assert ms["transfer_x_chain_wall"].value == 12.5
    # 1 Hz RMS as % of the reference's peak-to-peak (2 × amplitude), per gain set, against 0.5 %
    pp_mm = 2 * 0.02 * 1e3
    for label, key in (("shipped", "default"), ("tuned", "tuned"), ("commissioned", "commissioned")):
        m = ms[f"transfer_x_1hz_rms_pct_{label}"]
        assert math.isclose(m.value, 100 * res["runs"]["position_adaptive"][key]["rms_mm"] / pp_mm)
        assert (m.target, m.direction) == TARGETS["transfer_*_1hz_rms_pct*"][::2]
    # per scenario and gain set, RMS / shipped RMS; a failed run is a NaN row (no margin), not a missing one
    assert math.isclose(ms["transfer_x_adaptive_rms_ratio_tuned"].value, 0.12 / 0.10)
    assert math.isclose(ms["transfer_x_sine_5hz_rms_ratio_commissioned"].value, 0.5)
    assert ms["transfer_x_adaptive_rms_ratio_tuned"].met is False  # 1.2 > 1.10
    failed = ms["transfer_x_sine_5hz_rms_ratio_tuned"]
    assert math.isnan(failed.value) and failed.met is None and "the tuned run failed" in failed.description
    # chatter against the tuning's own limit from the shipped gains' chatter, worst scenario
    tuned_chatter = ms["transfer_x_chatter_ratio_tuned"]
    assert math.isclose(tuned_chatter.value, 0.05 / chatter_limit(0.02, 0.0))
    both = [0.01 / chatter_limit(0.02, 0.0), 0.1 / chatter_limit(0.1, 0.0)]
    assert math.isclose(ms["transfer_x_chatter_ratio_commissioned"].value, max(both))
    # chatter against the shipped gains' own, worst scenario: the tuned gains chatter 2.5× at 1 Hz
    vs = ms["transfer_x_chatter_vs_shipped_tuned"]
    assert math.isclose(vs.value, 0.05 / 0.02) and vs.met is False and vs.target == 1.0
    assert math.isclose(ms["transfer_x_chatter_vs_shipped_commissioned"].value, max(0.01 / 0.02, 0.1 / 0.1))
    assert ms["transfer_x_chatter_vs_shipped_commissioned"].met is True
    # the runtime's verdicts against the prediction; the widest predicted range
    assert (ms["transfer_x_prediction_inside_tuned"].value, ms["transfer_x_prediction_inside_tuned"].target) == (1, 1)
    assert (ms["transfer_x_prediction_inside_commissioned"].value,
            ms["transfer_x_prediction_inside_commissioned"].met) == (0, False)
    assert math.isclose(ms["transfer_x_prediction_width_ratio"].value, 4.0 / 0.8)
    assert ms["transfer_x_prediction_width_ratio"].met is False
    assert ms["transfer_x_identify_tunable"].value == 0 and "not good enough" in ms["transfer_x_identify_tunable"].description
    assert ms["transfer_x_identify_unexplained"].value == 1234.5
    step = ms["transfer_x_failed_step"]
    assert step.met is False and "pneuservo run position_sine_5hz" in step.description
    assert "the plant stopped" in step.description
    assert not any(n.endswith("_default") for n in ms)  # the shipped runs are the reference, labelled "shipped"


def test_a_saturated_shipped_run_gives_no_chatter_ratio():
    res = fake_result()
    res["runs"] = {"position_adaptive": {"default": _run(0.1, 0.02, saturation=0.9), "tuned": _run(0.1, 0.5)}}
    m = {m.name: m for m in transfer_measurements("x", res, 1.0)}["transfer_x_chatter_ratio_tuned"]
    assert math.isnan(m.value) and m.met is None  # no limit: not a met 0
    vs = {m.name: m for m in transfer_measurements("x", res, 1.0)}["transfer_x_chatter_vs_shipped_tuned"]
    assert math.isnan(vs.value) and vs.met is None  # a saturated shipped run sets no chatter bar


FAKE_CHAIN = '''
"""A stand-in for tests/transfer/chain.py: one real CLI step, then a made-up result."""
import json
from pathlib import Path

RESULT = json.loads(Path(__file__).with_name("result.json").read_text())


def known_rig(plant):
    return {"cylinder": {"stroke": plant.stroke}}


def run_chain(plant_target, options, known_rig, workdir, short=True, tune_trials=32, stop_on_failure=True, **kw):
    from cli_runner import run_cli

    Path(workdir).mkdir(parents=True, exist_ok=True)
    assert run_cli(["excitation", "--help"], cwd=workdir).exit_code == 0
    (Path(workdir) / "called.json").write_text(json.dumps({"target": plant_target, "options": options,
                                                           "short": short, "trials": tune_trials}))
    return RESULT
'''

FAKE_RIG = '''
class Plant:
    stroke = 0.1


def make_plant(**options):
    return Plant()
'''


def _fake_dir(tmp_path):
    folder = tmp_path / "tests" / "transfer"
    folder.mkdir(parents=True)
    (tmp_path / "tests" / "cli_runner.py").write_text("# chain.py imports run_cli from here\n")
    (folder / "chain.py").write_text(textwrap.dedent(FAKE_CHAIN))
    (folder / "result.json").write_text(json.dumps(fake_result()))
    for name in ("rig_p.py", "rig_q.py"):
        (folder / name).write_text(FAKE_RIG)
    return folder


def test_bench_transfer_quick_runs_one_plant_and_reports_its_measurements(tmp_path):
    folder = _fake_dir(tmp_path)
    out, keep = tmp_path / "bench.json", tmp_path / "keep"
    res = run_cli(["bench", "--quick", "--transfer", folder, "--transfer-out", keep, "--out", out])
    assert res.exit_code == 0, res.output
    assert "… transfer: rig_p.py" in res.output and "pneuservo excitation --help" in res.output  # progress per step
    names = {m["name"] for m in json.loads(out.read_text())["measurements"]}
    assert {"transfer_p_chain_wall", "transfer_p_1hz_rms_pct_tuned", "transfer_p_failed_step"} <= names
    assert not any(n.startswith("transfer_q_") for n in names)  # quick: the first plant only
    assert not any(n.startswith("plant_substep") for n in names)  # --transfer runs the transfer benchmark alone
    called = json.loads((keep / "rig_p" / "called.json").read_text())
    assert called["short"] is True and called["trials"] == 16 and called["target"].endswith("rig_p.py:make_plant")
    assert (keep / "rig_p" / "chain.json").is_file()
    assert not (folder / "__pycache__").exists()  # nothing written into the plants' folder
    res = run_cli(["bench", "--quick", "--transfer", folder, "--transfer-out", keep, "--out", tmp_path / "b2.json"])
    assert res.exit_code == 2 and "--transfer-out" in res.output and "--force" in res.output


def test_bench_transfer_option_errors_exit_2(tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    fake = _fake_dir(tmp_path)
    (tmp_path / "a_file").write_text("")
    for args, named in ((["--transfer", empty], "--transfer"), (["--transfer", tmp_path / "missing"], "--transfer"),
                        (["--transfer-out", tmp_path / "o"], "--transfer-out"),
                        (["--transfer-trials", "3"], "--transfer-trials"),
                        (["--transfer", fake, "--transfer-trials", "0"], "--transfer-trials"),
                        (["--transfer", fake, "--transfer-trials", "99999999999"], "--transfer-trials = 99999999999"),
                        (["--transfer", fake, "--transfer-out", tmp_path / "a_file"], f"--transfer-out {tmp_path / 'a_file'}: ")):
        res = run_cli(["bench", "--quick", "--out", tmp_path / "b.json", *map(str, args)])
        assert res.exit_code == 2, (args, res.output)
        assert named in res.output and "Traceback" not in res.output
        assert len(res.output.strip().splitlines()) == 1, res.output
