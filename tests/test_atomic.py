"""atomic_output: the destination is the complete new file or the untouched old one."""

import os

import pytest

from mi_hypertex.atomic import (OutputPathError, atomic_output, atomic_outputs,
                                check_output_path, write_text)


def test_success_replaces_and_leaves_no_temp(tmp_path):
    dest = tmp_path / "a.exr"
    dest.write_bytes(b"old")
    with atomic_output(dest) as tmp:
        assert tmp.parent == dest.parent and tmp.suffix == ".exr" and tmp != dest
        tmp.write_bytes(b"new")
        assert dest.read_bytes() == b"old"
    assert dest.read_bytes() == b"new"
    assert sorted(os.listdir(tmp_path)) == ["a.exr"]


def test_failure_keeps_old_file_and_removes_temp(tmp_path):
    dest = tmp_path / "a.exr"
    dest.write_bytes(b"old")
    with pytest.raises(RuntimeError):
        with atomic_output(dest) as tmp:
            tmp.write_bytes(b"half")
            raise RuntimeError("disk full")
    assert dest.read_bytes() == b"old"
    assert sorted(os.listdir(tmp_path)) == ["a.exr"]


def test_group_renames_only_when_all_written(tmp_path):
    exr, png = tmp_path / "o.exr", tmp_path / "o.png"
    exr.write_bytes(b"old-exr")
    with pytest.raises(OutputPathError):
        with atomic_outputs(exr, png) as (te, tp):
            te.write_bytes(b"new-exr")      # the PNG is never written
    assert exr.read_bytes() == b"old-exr" and not png.exists()
    with atomic_outputs(exr, png) as (te, tp):
        te.write_bytes(b"E")
        tp.write_bytes(b"P")
    assert exr.read_bytes() == b"E" and png.read_bytes() == b"P"
    assert sorted(os.listdir(tmp_path)) == ["o.exr", "o.png"]


def test_directory_in_the_way_fails_before_writing(tmp_path):
    exr, png = tmp_path / "o.exr", tmp_path / "o.png"
    exr.write_bytes(b"old")
    png.mkdir()
    with pytest.raises(OutputPathError, match="directory"):
        with atomic_outputs(exr, png):
            pass
    assert exr.read_bytes() == b"old"


def test_check_output_path(tmp_path):
    assert check_output_path(tmp_path / "x.png") == tmp_path / "x.png"
    with pytest.raises(OutputPathError, match="does not exist"):
        check_output_path(tmp_path / "nope" / "x.png")
    check_output_path(tmp_path / "made" / "x.png", make_parents=True)
    assert (tmp_path / "made").is_dir()
    with pytest.raises(OutputPathError, match="directory"):
        check_output_path(tmp_path)
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        if os.access(ro, os.W_OK):      # running as root: permissions do not bind
            pytest.skip("root ignores folder permissions")
        with pytest.raises(OutputPathError, match="writable"):
            check_output_path(ro / "x.png")
    finally:
        ro.chmod(0o700)
    assert os.listdir(tmp_path / "made") == []


def test_write_text(tmp_path):
    p = tmp_path / "r.json"
    write_text(p, "{}")
    assert p.read_text() == "{}"
