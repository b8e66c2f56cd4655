"""The README's tables of `pneuservo reproduce` results are generated: its marked blocks equal
the rendering of a fresh run of the whole programme (the session's, over the default seeds)."""

from pathlib import Path

import pytest

from pneuservo.experiments.reproduce import README_BLOCKS, readme_block, render_readme_blocks, update_readme_blocks
from pneuservo.params import ParameterError

README = Path(__file__).resolve().parents[2] / "README.md"


@pytest.mark.parametrize("name", README_BLOCKS)
def test_readme_block_equals_a_fresh_run(programme, name):
    fresh = render_readme_blocks(programme)[name]
    assert readme_block(README.read_text(encoding="utf-8"), name) == fresh, (
        f"README.md's reproduce:{name} block is stale: run `pneuservo reproduce --readme README.md`")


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
