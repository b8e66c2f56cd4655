"""The README's speed table is generated: ``pneuservo bench --readme FILE`` (``--from-json``: from a saved run)
writes the ``bench:speed`` block from a report, and the README's block is one the generator could have written.
No benchmark runs here: the reports are synthetic."""

from __future__ import annotations

import re
import string
from pathlib import Path

import pytest

from cli_runner import run_cli
from pneuservo.bench.report import (
    README_TAG,
    SPEED_BLOCK,
    SPEED_ROWS,
    BenchReport,
    load_bench_json,
    measurement,
    render_speed_block,
    target_of,
)
from pneuservo.files import marked_block

README = Path(__file__).resolve().parents[1] / "README.md"
MACHINE = {"cpu": "Test CPU 9000", "cpus": 2, "python": "3.11.7", "numba": "0.68.1", "platform": "Linux",
           "date": "2026-01-02 03:04 UTC", "command": "pneuservo bench --out /tmp/b.json",
           "load_before": [1.25, 1.0, 0.5], "load_after": [2.5, 1.5, 1.0], "notes": []}


def _fields(row) -> list[tuple[str, str]]:
    return [(f, unit or "") for _, f, unit, _ in string.Formatter().parse(row.measured) if f]


def _report(**overrides: float) -> BenchReport:
    """Every headline figure, each meeting its target by 2× (``overrides``: name → value)."""
    values = {}
    for row in SPEED_ROWS:
        for name, _ in _fields(row):
            target = target_of(name)
            values[name] = 3.0 if target is None else target[0] * (2.0 if target[2] == ">=" else 0.5)
    values.update(overrides)
    return BenchReport([measurement(n, v, "-", "a figure") for n, v in values.items()], dict(MACHINE), False)


def _rows(block: str) -> list[list[str]]:
    return [[c.strip() for c in line.strip("|").split(" | ")] for line in block.splitlines()
            if line.startswith("| ") and not line.startswith("| benchmark |")]


def test_every_headline_figure_with_its_unit_and_target_and_the_machine():
    block = render_speed_block(_report())
    rows = _rows(block)
    assert [r[0] for r in rows] == [row.label for row in SPEED_ROWS]
    for row, (_, measured, target, met) in zip(SPEED_ROWS, rows):
        for name, unit in _fields(row):
            assert unit in measured, (name, measured)
        for name in row.judged:
            if name is not None:
                value, unit, direction = target_of(name)
                assert f"{'≥' if direction == '>=' else '≤'} {value:g}" in target and unit.strip() in target
        assert met == ("yes" if any(row.judged) else "–") and "**" not in measured
    first = block.splitlines()[0]
    for words in ("Test CPU 9000", "2 CPUs", "2026-01-02 03:04 UTC", "`pneuservo bench --out /tmp/b.json`",
                  "1.25 before", "2.50 after"):
        assert words in first


def test_a_missed_target_is_bold_and_its_figure_agrees_with_the_mark():
    # 0.5996 would print as 0.60, which meets ≥ 0.6: the table shows enough digits to agree with its mark
    block = render_speed_block(_report(ratio_batch_2_cores_to_c_simd=0.5996, cold_start=9.0))
    rows = {r[0]: r for r in _rows(block)}
    batch = rows[SPEED_ROWS[0].label]
    assert "**0.5996×**" in batch[1] and batch[3] == "**no**"
    cold = next(r for r in rows.values() if r[0].startswith("cold start"))
    assert cold[1] == "**9.00 s**" and cold[2] == "≤ 5 s" and cold[3] == "**no**"
    assert block.count("**no**") == 2


def test_a_figure_the_report_lacks_is_not_measured():
    report = _report()
    report.measurements = [m for m in report.measurements if m.name != "memory_1000_runs"]
    row = _rows(render_speed_block(report))[-1]
    assert row[1:] == ["not measured", "≤ 1024 MB", "–"]


def _parse_block(block: str) -> BenchReport:
    """The report a block was rendered from, read back from its text (machine line and figures): a block in the
    generator's form only (the rows of SPEED_ROWS in order, numeric figures), else an AssertionError."""
    first = block.splitlines()[0]
    m = re.fullmatch(r"Measured by `(.+)` on (.+?): (.+), (\d+) CPUs, load average \(1 min\) ([\d.]+) before, "
                     r"([\d.]+) after; Python (\S+), Numba (\S+)\.", first)
    assert m, f"the machine line is not the generator's: {first!r}"
    machine = {"command": m[1], "date": m[2], "cpu": m[3], "cpus": int(m[4]), "load_before": [float(m[5])],
               "load_after": [float(m[6])], "python": m[7], "numba": m[8]}
    rows = _rows(block)
    assert [r[0] for r in rows] == [row.label for row in SPEED_ROWS], "the rows are not the generator's, in order"
    figures = []
    for row, (_, measured, _, _) in zip(SPEED_ROWS, rows):
        if measured == "not measured":
            continue
        pattern = "".join(re.escape(literal) + (rf"(?:\*\*)?(\d+(?:\.\d+)?){re.escape(unit or '')}(?:\*\*)?" if f else "")
                          for literal, f, unit, _ in string.Formatter().parse(row.measured))
        found = re.fullmatch(pattern, measured)
        assert found, f"{row.label}: {measured!r} is not the generator's form {row.measured!r}"
        figures += [measurement(name, float(v), "-", "") for (name, _), v in zip(_fields(row), found.groups())]
    by_name = {f.name: f for f in figures}  # a figure two rows show once
    return BenchReport(list(by_name.values()), machine, False)


def test_the_readme_block_is_one_the_generator_wrote():
    block = marked_block(README.read_text(encoding="utf-8"), README_TAG, SPEED_BLOCK)
    assert render_speed_block(_parse_block(block)) == block, (
        "README.md's bench:speed block is not the generator's: run "
        "`pneuservo bench --from-json BENCH.json --readme README.md`")


@pytest.mark.parametrize("edit", [
    lambda b: b.replace("≤ 5 s", "≤ 4 s"),  # another target
    lambda b: b.replace("| **no** |", "| yes |", 1),  # a missed target marked met
    lambda b: b.replace(" ns |", " ns (about) |", 1),  # words in a figure's cell
    lambda b: "\n".join(line for line in b.splitlines() if "--help" not in line),  # a row dropped
])
def test_a_hand_edit_of_a_generated_block_is_caught(edit):
    block = render_speed_block(_report(cold_start=9.0))
    assert render_speed_block(_parse_block(block)) == block
    edited = edit(block)
    assert edited != block
    try:
        reread = render_speed_block(_parse_block(edited))
    except AssertionError:
        return
    assert reread != edited


def _readme(tmp_path: Path) -> Path:
    path = tmp_path / "README.md"
    path.write_text("# Title\n\nintro, kept as it is\n\n<!-- bench:speed:begin -->\nold table\n"
                    "<!-- bench:speed:end -->\n\ntrailing text\n", encoding="utf-8")
    return path


def test_from_json_writes_the_block_and_nothing_else(tmp_path):
    report = _report(warm_start=1.5)
    saved = report.save_json(tmp_path / "bench.json")
    again = load_bench_json(saved)
    assert render_speed_block(again) == render_speed_block(report)  # the JSON round trip keeps every figure
    readme = _readme(tmp_path)
    res = run_cli(["bench", "--from-json", saved, "--readme", readme])
    assert res.exit_code == 0, res.output
    text = readme.read_text(encoding="utf-8")
    assert marked_block(text, README_TAG, SPEED_BLOCK) == render_speed_block(report)
    before, after = text.split("<!-- bench:speed:begin -->")[0], text.split("<!-- bench:speed:end -->")[1]
    assert before == "# Title\n\nintro, kept as it is\n\n" and after == "\n\ntrailing text\n"
    assert "**1.50 s**" in text
    assert sorted(p.name for p in tmp_path.iterdir()) == ["README.md", "bench.json"]  # no temporary left behind


def _one_line_exit_2(res, words: str) -> None:
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert res.exit_code == 2 and len(lines) == 1 and words in lines[0], res.output


def test_a_file_without_the_block_or_no_file_is_one_line_and_exit_2(tmp_path):
    saved = _report().save_json(tmp_path / "bench.json")
    plain = tmp_path / "plain.md"
    plain.write_text("no markers here\n", encoding="utf-8")
    res = run_cli(["bench", "--from-json", saved, "--readme", plain])
    _one_line_exit_2(res, "<!-- bench:speed:begin -->")
    assert plain.read_text(encoding="utf-8") == "no markers here\n"
    twice = _readme(tmp_path)
    twice.write_text(twice.read_text(encoding="utf-8") * 2, encoding="utf-8")
    _one_line_exit_2(run_cli(["bench", "--from-json", saved, "--readme", twice]), "needs exactly one")
    _one_line_exit_2(run_cli(["bench", "--from-json", saved, "--readme", tmp_path / "missing.md"]),
                     "missing.md: no such file")
    _one_line_exit_2(run_cli(["bench", "--from-json", saved, "--readme", tmp_path]), "a folder, not a Markdown file")
    binary = tmp_path / "binary.md"
    binary.write_bytes(b"\xff\xfe<!-- bench:speed:begin -->")
    _one_line_exit_2(run_cli(["bench", "--from-json", saved, "--readme", binary]), "cannot read it as UTF-8 text")
    # checked before a run: a full run is never started for a file it could not write
    _one_line_exit_2(run_cli(["bench", "--out", tmp_path / "new.json", "--readme", plain]), "bench:speed:begin")
    assert not (tmp_path / "new.json").exists()


@pytest.mark.parametrize("args, words", [
    (["--quick"], "--readme: the speed table needs a full run's figures; not with --quick"),
    (["--only", "view"], "not with --only"),
])
def test_readme_needs_a_full_run(tmp_path, args, words):
    res = run_cli(["bench", "--out", tmp_path / "b.json", "--readme", _readme(tmp_path), *args])
    _one_line_exit_2(res, words)
    assert not (tmp_path / "b.json").exists()


def test_from_json_refuses_bad_files_and_run_options(tmp_path):
    readme = _readme(tmp_path)
    original = readme.read_text(encoding="utf-8")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json", encoding="utf-8")
    _one_line_exit_2(run_cli(["bench", "--from-json", bad, "--readme", readme]), "--from-json")
    bad.write_text('{"rows": []}', encoding="utf-8")
    _one_line_exit_2(run_cli(["bench", "--from-json", bad, "--readme", readme]), "not a pneuservo bench JSON")
    _one_line_exit_2(run_cli(["bench", "--from-json", tmp_path / "none.json"]), "no such file")
    quick = _report()
    quick.quick = True
    saved = quick.save_json(tmp_path / "quick.json")
    _one_line_exit_2(run_cli(["bench", "--from-json", saved, "--readme", readme]), "a --quick run")
    _one_line_exit_2(run_cli(["bench", "--from-json", saved, "--only", "view"]), "--only: not with --from-json")
    _one_line_exit_2(run_cli(["bench", "--from-json", saved, "--out", tmp_path / "o.json"]), "--out: not with")
    assert readme.read_text(encoding="utf-8") == original
