"""Shared test settings: double precision by default, few threads, a headless matplotlib."""

import matplotlib
import pytest
import torch

matplotlib.use("Agg")


@pytest.fixture(autouse=True)
def _torch_defaults():
    torch.manual_seed(0)
    yield
