"""The runtime: the library takes what it is given (a thread count restored after the block, nothing chosen,
no environment variable written), and the command line's choice: requested counts win, small work gets one
thread, busy cores are not used, the compile cache is persistent and the user's folder wins."""

from __future__ import annotations

import os

import pytest
import torch

from neural_ras.cli import runtime as threads
from neural_ras.runtime import Runtime


@pytest.fixture()
def four_cores(monkeypatch):
    """Four usable cores, no CPU use of this process and no ``/proc/stat``; the test sets the load average."""
    monkeypatch.setattr(threads, "usable_cores", lambda: 4)
    monkeypatch.setattr(threads, "busy_cores", lambda: None)
    monkeypatch.setattr(threads, "_own_cpu_use", lambda: 0.0)
    monkeypatch.setattr(threads, "running_now", lambda: 0)

    def set_load(load: float) -> None:
        monkeypatch.setattr(threads.os, "getloadavg", lambda: (load, load, load))

    return set_load


@pytest.mark.parametrize(("load", "free"), [(0.0, 4), (0.4, 4), (1.0, 3), (2.6, 1), (3.5, 1), (9.0, 1)])
def test_free_cores_leave_the_busy_ones_out(four_cores, load, free):
    four_cores(load)
    assert threads.free_cores() == free


def test_this_process_s_own_load_does_not_count_against_it(four_cores, monkeypatch):
    four_cores(3.0)
    monkeypatch.setattr(threads, "_own_cpu_use", lambda: 2.0)  # two of the three are this process's threads
    assert threads.free_cores() == 3


def test_a_process_that_just_started_counts_before_the_load_average_shows_it(four_cores, monkeypatch):
    four_cores(0.1)
    monkeypatch.setattr(threads, "running_now", lambda: 2)
    assert threads.free_cores() == 2


def test_the_cpu_use_now_wins_over_a_load_average_that_still_counts_a_finished_process(four_cores, monkeypatch):
    four_cores(1.6)  # a process that ended a moment ago
    monkeypatch.setattr(threads, "busy_cores", lambda: 0.1)
    assert threads.free_cores() == 4
    monkeypatch.setattr(threads, "busy_cores", lambda: 2.2)
    assert threads.free_cores() == 2


def test_busy_cores_reads_the_ticks_of_this_process_s_cores(monkeypatch):
    ticks = iter([(100, 400), (100 + 30, 400 + 60)])  # half of 60 ticks busy on the usable cores
    monkeypatch.setattr(threads, "_usable_cpu_ticks", lambda: next(ticks))
    monkeypatch.setattr(threads, "usable_cores", lambda: 2)
    assert threads.busy_cores(window=0.05) == pytest.approx(1.0, abs=0.3)  # less this process's own (tiny) use


def test_usable_cpu_ticks_sum_only_the_cores_this_process_may_use(monkeypatch, tmp_path):
    stat = "cpu  9 0 9 9 0 0 0 0 0 0\ncpu0 10 0 0 30 0 0 0 0 0 0\ncpu1 50 0 10 0 0 0 0 0 0 0\nintr 5\n"
    original = threads.Path
    monkeypatch.setattr(threads, "Path", lambda name: tmp_path / "stat" if name == "/proc/stat" else original(name))
    (tmp_path / "stat").write_text(stat)
    monkeypatch.setattr(threads.os, "sched_getaffinity", lambda _: {0}, raising=False)
    assert threads._usable_cpu_ticks() == (10, 40)
    monkeypatch.setattr(threads.os, "sched_getaffinity", lambda _: {0, 1}, raising=False)
    assert threads._usable_cpu_ticks() == (70, 100)


def test_choose_threads_small_work_gets_one_and_a_request_wins(four_cores):
    four_cores(1.0)
    assert threads.choose_threads(None, work=10, parallel_work=1000) == 1
    assert threads.choose_threads(None, work=5000, parallel_work=1000) == 3
    assert threads.choose_threads(2, work=10, parallel_work=1000) == 2


def test_the_tool_chooses_once_from_the_work_and_a_request_wins(four_cores, monkeypatch, tmp_path):
    four_cores(0.0)
    monkeypatch.setenv("TORCHINDUCTOR_CACHE_DIR", str(tmp_path / "mine"))
    node = {"threads": None, "compile": "auto", "cache_dir": None}
    assert threads.build_runtime(node, threads.PARALLEL_WORK - 1).threads == 1
    assert threads.build_runtime(node, threads.PARALLEL_WORK).threads == 4
    assert threads.build_runtime(node, None).threads is None  # training: torch's own count
    assert threads.build_runtime({**node, "threads": 2}, 10**9).threads == 2
    assert threads.build_runtime({**node, "compile": False}, 1).compile is False


def test_the_tool_s_compile_cache_is_persistent_and_the_user_s_folder_wins(monkeypatch, tmp_path):
    node = {"threads": 1, "compile": "auto", "cache_dir": None}
    monkeypatch.delenv("TORCHINDUCTOR_CACHE_DIR", raising=False)
    monkeypatch.delenv("NEURAL_RAS_CACHE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert threads.build_runtime(node, 1).cache_dir == str(tmp_path / "xdg" / "neural_ras" / "inductor")
    assert os.environ["TORCHINDUCTOR_CACHE_DIR"] == str(tmp_path / "xdg" / "neural_ras" / "inductor")
    monkeypatch.delenv("TORCHINDUCTOR_CACHE_DIR")
    monkeypatch.setenv("NEURAL_RAS_CACHE", str(tmp_path / "nr"))
    assert threads.build_runtime(node, 1).cache_dir == str(tmp_path / "nr" / "inductor")
    monkeypatch.delenv("TORCHINDUCTOR_CACHE_DIR")
    assert threads.build_runtime({**node, "cache_dir": str(tmp_path / "cfg")}, 1).cache_dir == str(tmp_path / "cfg")
    monkeypatch.setenv("TORCHINDUCTOR_CACHE_DIR", str(tmp_path / "mine"))
    assert threads.build_runtime(node, 1).cache_dir == str(tmp_path / "mine")


def test_a_runtime_is_validated_and_takes_nothing_from_the_machine():
    for bad in ({"threads": 0}, {"threads": 1.5}, {"compile": "yes"}, {"compile": 1}, {"cache_dir": ""}):
        with pytest.raises(ValueError, match="runtime"):
            Runtime(**bad)
    before = dict(os.environ), torch.get_num_threads()
    with Runtime().in_effect() as count:
        assert count == torch.get_num_threads() == before[1]
    assert (dict(os.environ), torch.get_num_threads()) == before


def test_the_machine_readings_are_sane():
    assert threads._own_cpu_use() >= 0.0
    assert threads.running_now() is None or threads.running_now() >= 0
    assert 1 <= threads.free_cores() <= threads.usable_cores()


def test_a_runtime_s_threads_hold_for_its_block_only():
    before = torch.get_num_threads()
    with Runtime(threads=1).in_effect() as count:
        assert count == 1 and torch.get_num_threads() == 1
    assert torch.get_num_threads() == before
