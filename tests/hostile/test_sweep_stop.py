"""A sweep stopped from another thread (a :class:`~studies.sweep.StopRequest`, as the study
stops its sweeps on a signal): it ends at once whatever its workers do, keeps its finished
rows, and ``--resume`` finishes it with the rows of an uninterrupted sweep."""

from __future__ import annotations

import json
import signal
import threading
from pathlib import Path

from hycosim.studies.sweep import StopRequest, run_sweep

from tests.helpers import serial_pool as _serial
from tests.helpers import wait_until


def _spec(tmp_path: Path, cases: str) -> Path:
    p = tmp_path / "spec.toml"
    p.write_text(f'base = "paper-noise"\nseeds = [1, 2]\n[set]\nduration = 0.2\n{cases}')
    return p


def _stored(out: Path) -> list[dict]:
    path = out / "runs.jsonl"
    return [json.loads(x) for x in path.read_text().splitlines()] if path.is_file() else []


def _same(rows: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in ("wall_time_s", "cpu_time_s")}
            for r in rows]


def test_a_stop_request_ends_the_sweep_at_a_run_and_resume_finishes_it(tmp_path):
    spec = _spec(tmp_path, '[vary]\n"controller.kind" = ["hybrid", "mpc"]\n')
    stop = StopRequest()
    res = run_sweep(spec, tmp_path / "o", workers=1, progress=False, figures=False,
                    on_row=lambda row: stop.set(signal.SIGTERM), stop=stop)
    assert res.interrupted and res.signal == "SIGTERM" and 1 <= res.done < res.total == 4
    assert len(_stored(tmp_path / "o")) == res.done
    rest = run_sweep(spec, tmp_path / "o", workers=1, progress=False, figures=False,
                     resume=True)
    whole = run_sweep(spec, tmp_path / "w", executor=_serial, progress=False, figures=False)
    assert rest.complete and _same(rest.rows) == _same(whole.rows)


def test_a_stop_request_ends_the_sweep_while_its_worker_is_in_a_long_run(tmp_path):
    """One short case, then a 10-minute run: stopped once the first row is stored, the
    sweep returns with that row and its worker is gone."""
    spec = _spec(tmp_path, '[[cases]]\n"duration" = 0.2\n[[cases]]\n"duration" = 600.0\n')
    out, stop, got = tmp_path / "o", StopRequest(), {}

    def sweep():
        got["res"] = run_sweep(spec, out, workers=1, batch=2, progress=False,
                               figures=False, stop=stop)

    t = threading.Thread(target=sweep)
    t.start()
    wait_until(lambda: len(_stored(out)) == 2 or not t.is_alive(), 300, "the short case done")
    stop.set()
    t.join(30)
    assert not t.is_alive()
    res = got["res"]
    assert res.interrupted and res.signal == "SIGINT" and res.done == 2 and res.total == 4
    assert len(_stored(out)) == 2 and not (out / "sweep.json").exists()  # at once: no report
