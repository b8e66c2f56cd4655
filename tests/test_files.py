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
