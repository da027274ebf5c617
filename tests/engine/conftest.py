"""Fixtures of the engine tests. Their synthetic clouds are in ``harness/shapes.py``.

A margin sweep (``python -m tests.engine.margins --sweep``) runs these tests again
with other shapes and thread counts; the two environment variables below are how
it asks. In the suite neither is set: seed offset 0, one torch thread.
"""

from __future__ import annotations

import os
from collections.abc import Callable

import pytest
import torch

SEED_ENV = "SELFSAMPLE_TEST_SEED"
THREADS_ENV = "SELFSAMPLE_TEST_THREADS"


@pytest.fixture(autouse=True)
def _one_thread():
    """Tests run beside each other on 2 cores; one torch thread each keeps
    timings sane and results identical across machines."""
    before = torch.get_num_threads()
    torch.set_num_threads(int(os.environ.get(THREADS_ENV, "1")))
    yield
    torch.set_num_threads(before)


@pytest.fixture
def seed_of() -> Callable[[int], int]:
    """The seed of a test's k-th random draw: k in the suite, so each test keeps the
    shapes its bounds were measured on; k + 1000 s when a sweep sets seed offset s."""
    offset = int(os.environ.get(SEED_ENV, "0"))
    return lambda k: k + 1000 * offset
