"""Fixtures of the engine tests. Their synthetic clouds are in ``harness/shapes.py``."""

from __future__ import annotations

import pytest
import torch


@pytest.fixture(autouse=True)
def _one_thread():
    """Tests run beside each other on 2 cores; one torch thread each keeps
    timings sane and results identical across machines."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
