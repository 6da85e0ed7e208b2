"""The one progress helper: plain lines off a terminal (rate-limited, a last line at the end),
the ETA from the mean rate since the start, and silence when disabled."""

from __future__ import annotations

import io

import pytest
from hycosim.automaton import progress as P


class _Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


@pytest.fixture
def clock(monkeypatch):
    c = _Clock()
    monkeypatch.setattr(P.time, "perf_counter", c)
    return c


def test_plain_lines_are_rate_limited_and_end_with_the_total(clock):
    out = io.StringIO()
    with P.progress(10, "study", "run", stream=out, tty=False, interval=5.0) as bar:
        for _ in range(10):
            clock.t += 1.0          # one run a second
            bar.update(1, note="x")
    lines = out.getvalue().splitlines()
    # a line at 5 s (5 runs) and the last at 10 s: not one per run
    assert lines == ["study: 5/10 runs, 0:00:05 elapsed, ETA 0:00:05 (x)",
                     "study: 10/10 runs, 0:00:10 elapsed (x)"]


def test_eta_is_the_mean_rate_since_start_and_ignores_resumed_items(clock):
    bar = P.Progress(100, "sweep", "run", stream=io.StringIO(), tty=False, done=40)
    assert bar.eta() is None
    clock.t = 2.0
    bar.update(4)            # 4 new runs in 2 s: 0.5 s each, 56 left
    assert bar.eta() == pytest.approx(28.0)
    bar.close()


def test_disabled_writes_nothing(clock):
    out = io.StringIO()
    with P.progress(3, "x", stream=out, tty=False, enabled=False, interval=0) as bar:
        bar.update(3)
        bar.write("hello")
    assert out.getvalue() == ""


def test_bar_on_a_terminal_draws_through_tqdm():
    out = io.StringIO()
    with P.progress(4, "frames", "frame", stream=out, tty=True) as bar:
        bar.update(4)
    assert "frames" in out.getvalue() and "4/4" in out.getvalue()


@pytest.mark.parametrize("s,text", [(0, "0:00:00"), (59.6, "0:01:00"), (3725, "1:02:05"),
                                    (-3, "0:00:00")])
def test_hms(s, text):
    assert P.hms(s) == text
