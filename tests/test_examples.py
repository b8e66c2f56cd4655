"""Every example runs (and does what it says)."""

import re
import runpy
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text(encoding="utf-8")
#: examples that serve until stopped, and the tests that run them against a client
SERVERS = {"hil_plant_server": ROOT / "tests" / "rt" / "test_hil_check.py"}
EXAMPLES = sorted(p for p in (ROOT / "examples").glob("*.py") if p.stem not in SERVERS)


@pytest.mark.parametrize("stem", sorted(SERVERS))
def test_every_server_example_is_run_by_a_test(stem):
    assert (ROOT / "examples" / f"{stem}.py").is_file()
    assert f"{stem}.py" in SERVERS[stem].read_text()


@pytest.mark.parametrize("path", EXAMPLES, ids=[p.stem for p in EXAMPLES])
def test_example_runs(path, capsys):
    module = runpy.run_path(str(path), run_name="example")
    result = module["main"]()
    out = capsys.readouterr().out
    assert out.strip(), "an example should print what it did"
    if path.stem == "own_loop":
        # the hand-written loop tracks at the RMS error the README states for it (two decimals, mm)
        stated = re.search(r"`examples/own_loop\.py`.*?([0-9.]+) mm RMS", README, flags=re.S)
        assert stated, "README: the own_loop sentence with its RMS error"
        assert abs(result * 1e3 - float(stated.group(1))) <= 0.0051, (result, stated.group(0))
    if path.stem == "batch_sweep":
        # 4 leakage levels × 2 seeds × 2 controllers; the adaptive controller, calibrated
        # per rig, tracks better than PID at every leakage level (by 7–18 % here)
        assert len(result) == 16
        for leak in {r["leakage"] for r in result}:
            mean = {c: sum(r["rms_error"] for r in result if r["leakage"] == leak and r["controller"] == c) / 2
                    for c in ("apc", "pid")}
            assert mean["apc"] < mean["pid"], (leak, mean)
