"""The README's tables of `pneuservo reproduce` results are generated: its marked blocks equal
the rendering of a fresh run of the whole programme (the session's, over the default seeds)."""

import math
import re
from pathlib import Path

import pytest

from pneuservo.experiments.report import README_BLOCKS, readme_block, render_readme_blocks, update_readme_blocks
from pneuservo.params import ParameterError

README = Path(__file__).resolve().parents[2] / "README.md"


_NUMBER = re.compile(r"[-+−]?\d+(?:\.\d+)?(?:e[-+]?\d+)?")


def _same_block(written: str, fresh: str) -> bool:
    """The same text with the same numbers, each to 5 % (or 0.05 absolute): another CPU's last bits may move a
    figure of a chattering baseline in its third digit, not the block's words, order or counts much."""
    a, b = _NUMBER.split(written), _NUMBER.split(fresh)
    if a != b:
        return False
    return all(math.isclose(float(x.replace("−", "-")), float(y.replace("−", "-")), rel_tol=0.05, abs_tol=0.05)
               for x, y in zip(_NUMBER.findall(written), _NUMBER.findall(fresh)))


@pytest.mark.parametrize("name", README_BLOCKS)
def test_readme_block_equals_a_fresh_run(programme, name):
    fresh = render_readme_blocks(programme)[name]
    assert _same_block(readme_block(README.read_text(encoding="utf-8"), name), fresh), (
        f"README.md's reproduce:{name} block is stale: run `pneuservo reproduce --readme README.md`")


def test_a_block_with_another_figure_or_word_is_stale():
    block = "| claim (Fig. 7) | 5.5 [5.48 – 5.52] | > 1 | 10/10 | pass |"
    assert _same_block(block, block.replace("5.52", "5.53"))  # the last digit of another CPU
    assert not _same_block(block, block.replace("5.5 [", "6.5 ["))
    assert not _same_block(block, block.replace("pass", "**not reproduced**"))
    assert not _same_block(block, block.replace("10/10", "9/10"))


def test_the_claims_block_shows_every_claim_and_the_count(programme):
    block = render_readme_blocks(programme)["claims"]
    passed = sum(c.passed for c in programme.claims)
    assert block.startswith(f"**{passed} of the {len(programme.claims)} checks pass** over {programme.n_seeds}")
    for c in programme.claims:
        assert f"{c.text} ({c.figure})" in block
        assert f"| {sum(c.holds)}/{programme.n_seeds} |" in block
    assert block.count("**not reproduced**") == len(programme.claims) - passed


def test_blocks_are_replaced_in_place_and_malformed_ones_refused():
    text = "intro\n<!-- reproduce:claims:begin -->\nold\n<!-- reproduce:claims:end -->\nrest\n"
    new = update_readme_blocks(text, {"claims": "new | table"})
    assert new == "intro\n<!-- reproduce:claims:begin -->\nnew | table\n<!-- reproduce:claims:end -->\nrest\n"
    assert readme_block(new, "claims") == "new | table"
    for bad in ("no markers", text + text, "<!-- reproduce:claims:end --><!-- reproduce:claims:begin -->"):
        with pytest.raises(ParameterError, match="reproduce:claims:begin"):
            update_readme_blocks(bad, {"claims": "x"})
