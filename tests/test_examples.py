"""Every example runs (and does what it says)."""

import runpy
from pathlib import Path

import pytest

EXAMPLES = sorted((Path(__file__).resolve().parents[1] / "examples").glob("*.py"))


@pytest.mark.parametrize("path", EXAMPLES, ids=[p.stem for p in EXAMPLES])
def test_example_runs(path, capsys):
    module = runpy.run_path(str(path), run_name="example")
    result = module["main"]()
    out = capsys.readouterr().out
    assert out.strip(), "an example should print what it did"
    if path.stem == "own_loop":
        # the hand-written loop tracks like the compiled closed loop does (sub-millimetre)
        assert result < 1e-3
