"""Fixtures of the worker tests: webhook receivers on loopback."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from harness.webhook_receiver import Listener, Receiver


@pytest.fixture
def receiver() -> Iterator[Receiver]:
    """An HTTP server on loopback that records what it is sent."""
    r = Receiver().start()
    yield r
    r.stop()


@pytest.fixture
def listener() -> Iterator[Listener]:
    """A socket on loopback that only counts connections."""
    sock = Listener()
    yield sock
    sock.close()
