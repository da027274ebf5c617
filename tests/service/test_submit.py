"""``selfsample submit``'s own parts (:mod:`service.submit`); the command end to end, against a
running ``selfsample serve``, is in test_serve_submit.py."""

from __future__ import annotations

import io

from service.submit import _ProgressBar


def test_the_progress_bar_shows_the_share_done_and_the_servers_time_left():
    out = io.StringIO()
    with _ProgressBar(disabled=False, file=out) as bar:
        bar.update(
            {
                "state": "training",
                "progress": {"iteration": 14, "max_iterations": 20000, "fraction": 0.77, "remaining": 70.0},
            }
        )
    shown = out.getvalue()
    assert "77%" in shown and "left=70s" in shown and "it=14" in shown
    assert "20000" not in shown
