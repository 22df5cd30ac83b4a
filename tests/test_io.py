"""Atomic writes: a failed write leaves the previous file intact and no temporary behind."""

from __future__ import annotations

import json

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
