"""A live API: ``create_app`` served by uvicorn on a loopback port, spoken to over real HTTP.

The helpers (``serve_app``, ``stop_app``, ``wait_for_state``) are in ``harness/api.py``.
"""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from harness.api import LiveAPI, serve_app, stop_app


@pytest.fixture(scope="module")
def api(service_settings) -> Iterator[LiveAPI]:
    live = serve_app(service_settings)
    yield live
    stop_app(live)
