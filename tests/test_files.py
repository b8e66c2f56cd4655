"""Safe output files: atomic, never overwrite unless asked, usual permissions."""

import os
import stat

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
