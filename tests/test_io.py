"""Atomic writes: a failed write leaves the previous file intact and no temporary behind; files get the
permissions a plain open() gives; a killed writer's stale temporaries are cleaned up; unwritable folders named."""

from __future__ import annotations

import json
import os
import time

import numpy as np
import pytest

from neural_ras.io import atomic_path, save_npz_atomic, write_json_atomic


def test_failed_write_keeps_the_old_file(tmp_path) -> None:
    target = tmp_path / "report.json"
    write_json_atomic(target, {"accepted": 3})
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_text("{half")
        raise RuntimeError("killed mid-write")
    assert json.loads(target.read_text()) == {"accepted": 3}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report.json"]


def test_npz_round_trip_and_numpy_json(tmp_path) -> None:
    values = np.arange(6.0).reshape(2, 3)
    save_npz_atomic(tmp_path / "a.npz", values=values, flags=np.array([True, False]))
    with np.load(tmp_path / "a.npz") as data:
        assert sorted(data.files) == ["flags", "values"]
        assert np.array_equal(data["values"], values) and data["values"].dtype == values.dtype
        assert data["flags"].tolist() == [True, False]
    write_json_atomic(tmp_path / "b.json", {"n": np.int64(4), "x": np.array([1.5])})
    assert json.loads((tmp_path / "b.json").read_text()) == {"n": 4, "x": [1.5]}


@pytest.mark.parametrize("umask", [0o022, 0o077, 0o002])
def test_written_files_get_the_permissions_of_a_plain_open(tmp_path, umask) -> None:
    previous = os.umask(umask)
    try:
        (tmp_path / "plain.txt").write_text("x")
        write_json_atomic(tmp_path / "report.json", {"a": 1})
        save_npz_atomic(tmp_path / "ras.npz", a=np.zeros(2))
    finally:
        os.umask(previous)
    expected = (tmp_path / "plain.txt").stat().st_mode & 0o777
    assert expected == 0o666 & ~umask
    for name in ("report.json", "ras.npz"):
        assert (tmp_path / name).stat().st_mode & 0o777 == expected, name


def test_a_write_removes_the_stale_temporaries_of_its_target_only(tmp_path) -> None:
    old = time.time() - 86400.0  # a day: older than STALE_TEMP_SECONDS
    stale = [tmp_path / ".report.json.k3x9a_2m.json", tmp_path / ".report.json.5f2a9c01be7d.json"]
    for path in stale:  # a killed writer's leftovers: mkstemp's names and this module's, empty or not
        path.write_bytes(b"" if path is stale[0] else b'{"half')
        os.utime(path, (old, old))
    filling = tmp_path / ".report.json.0a1b2c3d4e5f.json"  # another writer is filling it right now
    filling.write_bytes(b"")
    other_target = tmp_path / ".ras.npz.0a1b2c3d4e5f.npz"
    other_target.write_bytes(b"")
    os.utime(other_target, (old, old))
    unrelated = tmp_path / ".report.json.notes"
    unrelated.write_text("mine")
    os.utime(unrelated, (old, old))
    write_json_atomic(tmp_path / "report.json", {"accepted": 3})
    assert not any(p.exists() for p in stale)
    assert filling.exists() and other_target.exists() and unrelated.exists()
    assert json.loads((tmp_path / "report.json").read_text()) == {"accepted": 3}


def test_check_writable_names_the_folder(tmp_path) -> None:
    from neural_ras.io import check_writable

    assert check_writable(tmp_path / "new" / "folder", "output_dir").is_dir()
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    with pytest.raises(OSError, match=r"output_dir .*a_file/out is not a writable folder"):
        check_writable(blocker / "out", "output_dir")
    if os.geteuid() != 0:  # root writes into read-only folders
        locked = tmp_path / "locked"
        locked.mkdir(mode=0o500)
        with pytest.raises(PermissionError, match=r"grid_dir .*locked is not a writable folder"):
            check_writable(locked, "grid_dir")
