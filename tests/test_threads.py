"""Thread counts from the free cores: requested counts win, small work gets one thread, busy cores are not used,
and the previous count comes back after a block."""

from __future__ import annotations

import pytest
import torch

from neural_ras import threads
from neural_ras.domain import Grid
from neural_ras.grid.settings import PARALLEL_NODES, SolverSettings
from neural_ras.propagation.settings import PARALLEL_STATES, PropagationSettings


@pytest.fixture()
def four_cores(monkeypatch):
    """Four usable cores, no CPU use of this process; the test sets the load average."""
    monkeypatch.setattr(threads, "usable_cores", lambda: 4)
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


def test_choose_threads_small_work_gets_one_and_a_request_wins(four_cores):
    four_cores(1.0)
    assert threads.choose_threads(None, work=10, parallel_work=1000) == 1
    assert threads.choose_threads(None, work=5000, parallel_work=1000) == 3
    assert threads.choose_threads(2, work=10, parallel_work=1000) == 2


def test_settings_choose_for_grids_and_candidates(four_cores):
    four_cores(0.0)
    small, large = Grid((0.0,), (1.0,), (PARALLEL_NODES - 1,)), Grid((0.0,), (1.0,), (PARALLEL_NODES,))
    assert SolverSettings().threads(small) == 1 and SolverSettings().threads(large) == 4
    assert SolverSettings(num_threads=2).threads(small) == 2
    ras = PropagationSettings()
    assert ras.threads(PARALLEL_STATES - 1) == 1 and ras.threads(PARALLEL_STATES) == 4
    assert PropagationSettings(num_threads=3).threads(10) == 3
    with pytest.raises(ValueError, match="num_threads"):
        SolverSettings(num_threads=0)


def test_the_machine_readings_are_sane():
    assert threads._own_cpu_use() >= 0.0
    assert threads.running_now() is None or threads.running_now() >= 0
    assert 1 <= threads.free_cores() <= threads.usable_cores()


def test_intra_op_threads_restores_the_previous_count():
    before = torch.get_num_threads()
    with threads.intra_op_threads(1) as count:
        assert count == 1 and torch.get_num_threads() == 1
    assert torch.get_num_threads() == before
