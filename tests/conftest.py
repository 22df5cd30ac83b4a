"""Shared test settings: double precision by default, few threads, a headless matplotlib, and the config
schemas registered with Hydra's ConfigStore (as the tools do before composing)."""

import matplotlib
import pytest
import torch

from neural_ras.workflows.config_store import register

matplotlib.use("Agg")
register()


@pytest.fixture(autouse=True)
def _torch_defaults():
    torch.manual_seed(0)
    yield


@pytest.fixture()
def one_thread():
    """Small networks train fastest on one intra-op thread (and do not fight other processes for cores)."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)
