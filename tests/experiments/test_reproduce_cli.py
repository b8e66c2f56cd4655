"""``pneuservo reproduce --seeds N --readme FILE``: the seed count's range, and the README blocks it writes."""

import json

import pytest

from cli_runner import run_cli
from pneuservo.experiments.report import readme_block
from pneuservo.experiments.reproduce import MAX_SEEDS

BLOCKS = ("intro\n<!-- reproduce:claims:begin -->\nold\n<!-- reproduce:claims:end -->\nmiddle\n"
          "<!-- reproduce:position-rms:begin -->\nold\n<!-- reproduce:position-rms:end -->\nend\n")


@pytest.mark.parametrize("seeds", ["0", str(MAX_SEEDS + 1), "-1"])
def test_seed_counts_outside_the_range_exit_2_in_one_line(tmp_path, seeds):
    res = run_cli(["reproduce", "--seeds", seeds, "--out", str(tmp_path)])
    assert res.exit_code == 2, res.output
    assert "--seeds" in res.output and f"[1, {MAX_SEEDS}]" in res.output and "Traceback" not in res.output
    assert not any(tmp_path.iterdir())


def test_a_readme_without_the_blocks_is_refused_before_the_run(tmp_path):
    readme = tmp_path / "README.md"
    readme.write_text("no blocks here\n")
    res = run_cli(["reproduce", "--only", "force_sine_1hz", "--seeds", "1", "--readme", str(readme),
                   "--out", str(tmp_path / "out")])
    assert res.exit_code == 2 and "reproduce:claims:begin" in res.output, res.output
    assert not (tmp_path / "out").exists() and readme.read_text() == "no blocks here\n"


def test_two_seeds_report_ranges_and_write_the_readme_blocks(tmp_path):
    readme = tmp_path / "README.md"
    readme.write_text(BLOCKS)
    out = tmp_path / "out"
    res = run_cli(["reproduce", "--only", "force_sine_1hz", "--seeds", "2", "--readme", str(readme), "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert "over 2 noise seeds" in res.output
    data = json.loads((out / "metrics.json").read_text())
    assert data["seeds"] == 2 and len(data["seed_runs"]) == 1
    phase = {c["id"]: c for c in data["claims"]}["force_phase_1hz"]
    assert len(phase["values"]) == 2 and phase["min"] <= phase["value"] <= phase["max"]
    text = readme.read_text()
    assert text.startswith("intro\n") and "\nmiddle\n" in text and text.endswith("end\n")
    claims = readme_block(text, "claims")
    assert "over 2 noise seeds" in claims and "Accurate phase at 1 Hz force tracking (Fig. 5)" in claims
    assert "/2 |" in claims and "median [min – max]" in claims
    assert "Accurate phase at 1 Hz" in (out / "report.md").read_text()
