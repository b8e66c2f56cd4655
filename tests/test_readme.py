"""The README's Quick start stays true: CI runs its test command verbatim; its commands exist."""

import re
from pathlib import Path

from cli_runner import run_cli

ROOT = Path(__file__).resolve().parents[1]


def _quick_start_commands() -> list[str]:
    text = (ROOT / "README.md").read_text()
    section = text.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```bash\n(.+?)\n```", section)


def test_quick_start_has_two_commands():
    cmds = _quick_start_commands()
    assert len(cmds) == 2
    assert "pneuservo reproduce" in cmds[0]
    assert "pytest" in cmds[1]


def test_ci_runs_the_readme_test_command_verbatim():
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    assert _quick_start_commands()[1] in ci


def test_every_command_in_the_readme_table_exists():
    text = (ROOT / "README.md").read_text()
    names = set(re.findall(r"^\| `pneuservo ([a-z]+)", text, flags=re.M))
    assert {"reproduce", "simulate", "calibrate", "scenarios", "rig", "openloop"} <= names
    for name in names:
        res = run_cli([name, "--help"])
        assert res.exit_code == 0, (name, res.output)
