"""mvsgeom.io.atomic_write: all or nothing."""

from __future__ import annotations

import os

import pytest

from mvsgeom.io import atomic_write


def test_failure_mid_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path):
    target = tmp_path / "data.bin"
    target.write_bytes(b"old")
    with pytest.raises(RuntimeError, match="disk on fire"):
        with atomic_write(target) as f:
            f.write(b"new, but only half")
            raise RuntimeError("disk on fire")
    assert target.read_bytes() == b"old"
    assert os.listdir(tmp_path) == ["data.bin"]


def test_success_replaces_and_uses_the_usual_permissions(tmp_path):
    target = tmp_path / "sub" / "data.bin"
    with atomic_write(target) as f:
        f.write(b"new")
    assert target.read_bytes() == b"new"
    umask = os.umask(0)
    os.umask(umask)
    assert target.stat().st_mode & 0o777 == 0o666 & ~umask


def test_stale_temporaries_of_a_killed_write_are_removed_and_nothing_else(tmp_path):
    """A write killed mid-way (here: its temporary left as a kill would leave it) is cleaned up;
    the target, other names' temporaries and other files stay."""
    import tempfile

    from mvsgeom.io import remove_stale_temporaries

    (tmp_path / "data.bin").write_bytes(b"old")
    fd, stale = tempfile.mkstemp(
        prefix=".data.bin.", suffix=".tmp", dir=tmp_path
    )  # atomic_write's naming
    os.close(fd)
    keep = [
        tmp_path / ".other.bin.abc.tmp",
        tmp_path / "data.bin.tmp",
        tmp_path / ".data.bin.abc.txt",
    ]
    for p in keep:
        p.write_bytes(b"x")
    assert remove_stale_temporaries(tmp_path, ("data.bin",)) == [tmp_path / os.path.basename(stale)]
    assert sorted(os.listdir(tmp_path)) == sorted(["data.bin", *(p.name for p in keep)])
    assert remove_stale_temporaries(tmp_path / "missing", ("data.bin",)) == []
