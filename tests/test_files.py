"""Safe output files: atomic, never overwrite unless asked, usual permissions."""

import os
import stat
from pathlib import Path

import pytest

from pneuservo.files import OutputExistsError, atomic_path, write_text


def test_write_refuses_existing_file_and_keeps_it(tmp_path):
    p = tmp_path / "a.txt"
    write_text(p, "first")
    with pytest.raises(OutputExistsError, match="already exists"):
        write_text(p, "second")
    assert p.read_text() == "first"
    write_text(p, "second", overwrite=True)
    assert p.read_text() == "second"
    assert [f.name for f in tmp_path.iterdir()] == ["a.txt"]  # no temporary files left


def test_output_files_get_umask_permissions(tmp_path):
    old = os.umask(0o022)
    try:
        p = write_text(tmp_path / "b.txt", "x")
    finally:
        os.umask(old)
    assert stat.S_IMODE(p.stat().st_mode) == 0o644


def test_atomic_path_leaves_nothing_on_error(tmp_path):
    with pytest.raises(RuntimeError):
        with atomic_path(tmp_path / "c.png") as tmp:
            tmp.write_bytes(b"partial")
            raise RuntimeError("writer failed")
    assert list(tmp_path.iterdir()) == []


def test_temporaries_of_a_killed_writer_are_removed_by_the_next_write(tmp_path):
    import subprocess
    import sys

    from pneuservo.files import TEMP_SUFFIX, write_text

    # a writer killed with SIGKILL between creating its temporary file and publishing it
    code = ("import os, signal, tempfile, sys; from pathlib import Path; p = Path(sys.argv[1]);"
            f"tempfile.mkstemp(prefix=f'.{{p.name}}.{{os.getpid()}}.', suffix='{TEMP_SUFFIX}', dir=p.parent);"
            "os.kill(os.getpid(), signal.SIGKILL)")
    target = tmp_path / "report.md"
    subprocess.run([sys.executable, "-c", code, str(target)])
    left = list(tmp_path.glob(f".report.md.*{TEMP_SUFFIX}"))
    assert len(left) == 1
    other = tmp_path / f".other.md.1.x{TEMP_SUFFIX}"  # another target's temporary: not touched
    other.write_text("")
    mine = tmp_path / f".report.md.{__import__('os').getpid()}.live{TEMP_SUFFIX}"  # a live writer's: kept
    mine.write_text("")
    write_text(target, "hello", overwrite=True)
    assert target.read_text() == "hello"
    assert not left[0].exists() and other.exists() and mine.exists()


def test_library_plots_leave_matplotlib_alone():
    import subprocess
    import sys

    code = ("import matplotlib; matplotlib.use('svg'); from pneuservo.sim.open_loop import simulate_open_loop;"
            "from pneuservo.experiments.figures import plot_result; from pneuservo.plant import default_rig;"
            "r = simulate_open_loop(default_rig(), 6.0, 4.0, 0.02); r.plot(); import sys;"
            "print(matplotlib.get_backend(), 'matplotlib.pyplot' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["svg", "False"]


# --------------------------------------------------------------------------- output sets, whole or absent


def _listing(folder):
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


def test_an_output_set_appears_whole_at_the_end(tmp_path):
    from pneuservo.files import PARTIAL_PREFIX, output_set

    out = tmp_path / "out"
    with output_set(out, "demo") as outputs:
        write_text(outputs.folder / "a.txt", "a")
        write_text(outputs.folder / "b.txt", "b")
        assert not (out / "a.txt").exists()  # nothing in place until the set is complete
        assert outputs.folder.name == f"{PARTIAL_PREFIX}demo-{os.getpid()}"
    assert _listing(out) == ["a.txt", "b.txt"]
    assert outputs.final(outputs.folder / "a.txt") == out / "a.txt"


def test_an_output_set_that_fails_midway_leaves_nothing(tmp_path):
    from pneuservo.files import output_set

    out = tmp_path / "out"
    with pytest.raises(RuntimeError):
        with output_set(out, "demo") as outputs:
            write_text(outputs.folder / "rig.toml", "complete")
            raise RuntimeError("the figure failed")
    assert not out.exists()  # made by the set, removed with it
    (tmp_path / "kept").mkdir()
    write_text(tmp_path / "kept" / "mine.txt", "user's")
    with pytest.raises(KeyboardInterrupt):
        with output_set(tmp_path / "kept", "demo") as outputs:
            write_text(outputs.folder / "rig.toml", "complete")
            raise KeyboardInterrupt
    assert _listing(tmp_path / "kept") == ["mine.txt"]


def test_an_output_set_never_replaces_a_file_unless_asked(tmp_path):
    from pneuservo.files import output_set

    write_text(tmp_path / "a.txt", "mine")
    with pytest.raises(OutputExistsError):
        with output_set(tmp_path, "demo") as outputs:
            write_text(outputs.folder / "a.txt", "new")
    assert (tmp_path / "a.txt").read_text() == "mine"
    with output_set(tmp_path, "demo", overwrite=True) as outputs:
        write_text(outputs.folder / "a.txt", "new")
    assert (tmp_path / "a.txt").read_text() == "new" and _listing(tmp_path) == ["a.txt"]


_KILLED_SET = """
import os, signal, sys
from pneuservo.files import output_set, write_text, atomic_path
with output_set(sys.argv[1], "demo") as outputs:
    write_text(outputs.folder / "rig.toml", "complete")
    write_text(outputs.folder / "report.md", "complete")
    with atomic_path(outputs.folder / "fig.png") as tmp:
        tmp.write_bytes(b"half a png")
        os.kill(os.getpid(), signal.SIGKILL)  # kill -9 in the middle of the figure
"""


def test_a_set_killed_while_writing_shows_nothing_complete_and_the_next_run_cleans_it(tmp_path):
    import subprocess
    import sys

    from pneuservo.files import PARTIAL_PREFIX, output_set

    out = tmp_path / "out"
    out.mkdir()
    proc = subprocess.run([sys.executable, "-c", _KILLED_SET, str(out)])
    assert proc.returncode == -9
    left = [p.name for p in out.iterdir()]
    assert len(left) == 1 and left[0].startswith(f"{PARTIAL_PREFIX}demo-")  # only the partial folder, named
    assert not (out / "rig.toml").exists()  # no file of the set looks complete
    with output_set(out, "demo") as outputs:
        write_text(outputs.folder / "rig.toml", "second run")
    assert _listing(out) == ["rig.toml"]


def test_a_set_killed_while_moving_into_place_is_finished_by_the_next_run(tmp_path):
    import json
    import subprocess
    import sys

    from pneuservo.files import PARTIAL_PREFIX, recover_partial_sets

    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    stage = tmp_path / f"{PARTIAL_PREFIX}identify-{int(dead.stdout)}"
    stage.mkdir()
    (tmp_path / "rig.toml").write_text("moved")  # moved before the kill
    (stage / "rig.report.md").write_text("complete")
    (stage / "rig.log.png").write_text("complete")
    (stage / ".publishing.json").write_text(json.dumps({"command": "identify", "overwrite": False}))
    assert recover_partial_sets(tmp_path) == [stage]
    assert _listing(tmp_path) == ["rig.log.png", "rig.report.md", "rig.toml"]


def test_stale_temporaries_beside_the_outputs_are_swept_by_the_next_set(tmp_path):
    import subprocess
    import sys

    from pneuservo.files import TEMP_SUFFIX, output_set

    dead = int(subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                              text=True).stdout)
    stale = tmp_path / f".fig04.png.{dead}.abcd1234{TEMP_SUFFIX}"
    live = tmp_path / f".fig04.png.{os.getpid()}.abcd1234{TEMP_SUFFIX}"
    stale.write_bytes(b"x")
    live.write_bytes(b"x")
    with output_set(tmp_path, "reproduce") as outputs:
        write_text(outputs.folder / "report.md", "r")
    assert not stale.exists() and live.exists()  # a running writer's temporary is never touched


def test_simulate_failing_at_its_figure_writes_none_of_its_files(tmp_path, monkeypatch):
    import errno

    import pneuservo.files
    from cli_runner import run_cli

    def full_disk(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device", "position_adaptive.png")

    monkeypatch.setattr(pneuservo.files, "save_figure", full_disk)
    out = tmp_path / "out"
    res = run_cli(["simulate", "position_adaptive", "--set", "duration=0.3", "--set", "metrics_start=0.1",
                   "--out", out])
    assert res.exit_code == 1 and "No space left" in res.stderr and "Traceback" not in res.output
    assert not out.exists()  # not the Parquet, CSV and metrics without the figure


def test_reproduce_failing_at_its_second_figure_writes_none_of_its_files(tmp_path, monkeypatch):
    import errno

    import pneuservo.files
    from cli_runner import run_cli

    real = pneuservo.files.save_figure
    calls = []

    def second_fails(fig, path, *args, **kwargs):
        calls.append(path)
        if len(calls) == 2:
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        return real(fig, path, *args, **kwargs)

    monkeypatch.setattr(pneuservo.files, "save_figure", second_fails)
    out = tmp_path / "out"
    res = run_cli(["reproduce", "--only", "force_sine_1hz", "--out", out])
    assert res.exit_code == 1 and "No space left" in res.stderr, res.output
    assert len(calls) == 2 and calls[0].name == "fig04_deadband_learning.png"  # one figure was complete
    assert not out.exists()


def test_a_folder_still_to_be_made_is_probed_and_left_unmade(tmp_path):
    from pneuservo.files import check_folder_writable

    target = tmp_path / "a" / "b" / "out"
    assert check_folder_writable(target) == target
    assert list(tmp_path.iterdir()) == []  # the folders made for the probe are gone again


@pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="needs Linux's /proc, where mkdir fails whatever the permission bits say")
def test_a_folder_that_cannot_be_made_is_refused_in_one_line_even_where_permission_bits_allow_it():
    from pneuservo.files import check_folder_writable

    # /proc passes os.access(W_OK) for root, but no folder can be made in it
    with pytest.raises(OutputExistsError, match=r"^--out /proc/pneuservo-nope/x: cannot write files there "
                                                r"\(/proc/pneuservo-nope: No such file or directory\)$"):
        check_folder_writable("/proc/pneuservo-nope/x")


def test_the_probe_keeps_what_is_in_a_folder_that_exists(tmp_path):
    from pneuservo.files import check_folder_writable

    (tmp_path / "keep.txt").write_text("keep")
    check_folder_writable(tmp_path, "--log-dir")
    assert [f.name for f in tmp_path.iterdir()] == ["keep.txt"]


def test_a_path_through_a_folder_still_to_be_made_and_back_is_probed(tmp_path, monkeypatch):
    from pneuservo.files import check_folder_writable

    monkeypatch.chdir(tmp_path)
    assert check_folder_writable("x/../y") == Path("x/../y")  # x made, x/.. exists then, y made: all removed again
    assert list(tmp_path.iterdir()) == []


def test_a_symbolic_link_to_nothing_on_the_way_is_named(tmp_path):
    from pneuservo.files import check_folder_writable

    (tmp_path / "gone").symlink_to(tmp_path / "nowhere")
    with pytest.raises(OutputExistsError, match=r"cannot write files there \(.*gone: a symbolic link to nothing\)$"):
        check_folder_writable(tmp_path / "gone" / "out")


@pytest.mark.parametrize("args", [
    ["simulate", "position_adaptive", "--out", ""],
    ["simulate", "position_adaptive", "--out="],
    ["tune", "--rig", "", "--trials", "1"],
    ["calibrate", "--out", ""],
    ["run", "position_adaptive", "--io", ""],
    ["identify", "log.parquet", "--start", "k.toml", "--out", ""],
    ["excitation", "--out", ""],
    ["reproduce", "--out", ""],
    ["hil", "check", "--rig", ""],
], ids=lambda a: " ".join(a[:1] + [x for x in a if x.startswith("--")][:1]))
def test_an_empty_path_is_refused_in_one_line_and_nothing_is_written_where_the_command_runs(tmp_path, args):
    """A path option given an empty value (a script's unset variable: ``--out "$OUT"``) would be read as ``.``, the
    folder the command runs in: refused (exit 2, one line naming the option), before anything runs or is written."""
    from cli_runner import run_cli

    res = run_cli(args, cwd=tmp_path)
    option = next(a.split("=")[0] for i, a in enumerate(args) if a.startswith("--") and
                  (a.endswith("=") or (i + 1 < len(args) and args[i + 1] == "")))
    lines = res.stderr.strip().splitlines()
    assert res.exit_code == 2 and len(lines) == 1 and f"{option}: an empty path" in lines[0], res.output
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("args", [
    ["simulate", "position_adaptive", "--set", ""],  # an empty value of an option that takes no path
    ["simulate", "position_adaptive", "--", "--out", ""],  # after --, positional
    ["rig", "show", "file", ""],  # an argument is not an option of that name
])
def test_an_empty_value_that_is_not_a_path_option_s_goes_to_the_command(tmp_path, args):
    from cli_runner import run_cli

    res = run_cli(args, cwd=tmp_path)
    assert res.exit_code == 2 and "an empty path" not in res.output, res.output
    assert list(tmp_path.iterdir()) == []


_LONG = "n" * 300  # one name longer than Linux's NAME_MAX (255 bytes)


@pytest.mark.parametrize("args", [
    ["simulate", "position_adaptive", "--out", _LONG],
    ["openloop", "--duration", "0.05", "--out", _LONG],
    ["calibrate", "--out", f"{_LONG}.toml"],
    ["fmu", "export", "rig", "--out", f"{_LONG}.fmu"],
    ["view", f"{_LONG}.parquet"],
], ids=lambda a: " ".join(a[:1] + [x for x in a if x.startswith("--")][:1]))
def test_a_name_longer_than_the_file_system_allows_is_refused_in_one_line(tmp_path, args):
    """The operating system's own refusal (ENAMETOOLONG), raised where a command first looks at the path, is the
    user's to fix: one line naming the path (its middle elided) and the limit, exit 2, nothing written."""
    from cli_runner import run_cli

    res = run_cli(args, cwd=tmp_path)
    lines = res.stderr.strip().splitlines()
    assert res.exit_code == 2 and len(lines) == 1, res.output
    assert "File name too long" in lines[0] and "(3" in lines[0] and "at most 255 bytes" in lines[0], lines[0]
    assert "Traceback" not in res.output and list(tmp_path.iterdir()) == []


@pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="needs Linux's /proc, where no file can be made")
def test_calibrate_refuses_a_figure_folder_it_cannot_write_before_the_learning(tmp_path):
    """``--plot`` into a folder that cannot be written was found only when the figure was saved, after the
    learning, and the calibration file was not written either."""
    from cli_runner import run_cli

    res = run_cli(["calibrate", "--out", str(tmp_path / "cal.toml"), "--plot", "/proc/pneuservo-nope/learning.png"])
    assert res.exit_code == 2 and "--plot /proc/pneuservo-nope: cannot write files there" in res.stderr, res.output
    assert "learned deadband" not in res.output and list(tmp_path.iterdir()) == []  # refused before it ran


@pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="needs Linux's /proc, where no file can be made")
def test_a_write_that_fails_names_the_file_asked_for_not_its_temporary():
    with pytest.raises(OSError) as info:
        write_text("/proc/pneuservo-out.txt", "x")
    assert info.value.filename == "/proc/pneuservo-out.txt" and "pneuservo-tmp" not in str(info.value)
    assert "cannot write pneuservo-out.txt in /proc" in str(info.value)
