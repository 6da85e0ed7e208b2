"""One pool of worker processes for several sweeps at once (the study's regimes): each
sweep gets its own batches' rows, the costliest batch of any sweep goes first, a dying
worker fails its batch only, a stop ends every sweep; and a sweep on the shared pool stores
the rows it stores on its own pool."""

from __future__ import annotations

import json
import os
import threading

import pytest
from hycosim.studies.sweep import SharedPool, StopRequest, run_batch, run_sweep
from hycosim.studies.sweep.pool import _Queue


def echo(batch: list[dict]) -> list[dict]:
    """A worker's run: each task's row, with the worker's pid; a task ``die`` kills it."""
    if any(t.get("die") for t in batch):
        os._exit(3)
    return [{"key": t["key"], "case": t["case"], "seed": t["seed"], "status": "ok",
             "pid": os.getpid()} for t in batch]


def _batches(name: str, n: int, size: int = 2, **extra) -> list[list[dict]]:
    return [[{"key": f"{name}{b}-{s}", "case": b, "seed": s, "values": {}, **extra}
             for s in range(size)] for b in range(n)]


def test_the_queue_gives_the_costliest_batch_of_any_sweep_first():
    q = _Queue()
    try:
        a, b = _batches("a", 3), _batches("b", 2)
        cost = {id(x): c for x, c in zip(a + b, (1.0, 5.0, 2.0, 9.0, 0.5), strict=True)}
        q.push(a, lambda x: cost[id(x)])
        q.push(b, lambda x: cost[id(x)])
        order = []
        while q:
            order.append(q.take()[0]["key"])
            assert q.take()[0]["key"] == order[-1]  # taken only once given out
            q.taken()
        assert order == ["b0-0", "a1-0", "a2-0", "a0-0", "b1-0"]
        q.push(a, lambda x: cost[id(x)])
        q.drop({id(x) for x in a[:2]})
        assert q.take() is a[2]
    finally:
        q.release()


def test_each_sweep_gets_its_own_rows_from_one_pool():
    sweeps = {n: _batches(n, 4) for n in ("a", "b", "c")}
    got: dict[str, list[dict]] = {}
    with SharedPool(2, run=echo) as pool:
        def one(name):
            with pool.rows(sweeps[name]) as results:
                got[name] = [r for rows in results for r in rows]

        threads = [threading.Thread(target=one, args=(n,)) for n in sweeps]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    for name, bs in sweeps.items():
        assert sorted(r["key"] for r in got[name]) == sorted(t["key"] for b in bs for t in b)
    assert len({r["pid"] for rs in got.values() for r in rs}) <= 2  # started once


def test_a_dying_worker_fails_its_batch_only_and_the_pool_goes_on():
    bad = _batches("x", 1, die=True)
    good = _batches("y", 3)
    with SharedPool(1, run=echo) as pool:
        with pool.rows(bad) as results:
            (rows,) = list(results)
        with pool.rows(good) as results:
            ok = [r for rs in results for r in rs]
    assert [r["status"] for r in rows] == ["failed", "failed"]
    assert "WorkerDied" in rows[0]["error"] and "exited with code 3" in rows[0]["error"]
    assert len(ok) == 6 and {r["status"] for r in ok} == {"ok"}


def test_a_stop_ends_every_sweeps_rows():
    stop = StopRequest()
    stop.set()
    with SharedPool(1, run=echo, stop=stop) as pool:
        with pytest.raises(KeyboardInterrupt), pool.rows(_batches("a", 2)) as results:
            list(results)
        with pytest.raises(KeyboardInterrupt), pool.rows(_batches("b", 1)):
            pass  # refused at once: the pool has stopped


def test_halt_ends_the_rows_of_a_sweep_under_way():
    with SharedPool(1, run=echo) as pool, pool.rows(_batches("a", 3)) as results:
        pool.halt()
        with pytest.raises(KeyboardInterrupt):
            list(results)


def test_the_workers_must_be_a_positive_int():
    with pytest.raises(ValueError, match=r"`workers` must be an int >= 1; got 0"):
        SharedPool(0, run=echo)


def test_a_sweep_on_the_shared_pool_stores_its_own_pools_rows(tmp_path):
    spec = {"name": "s", "base": "paper-noise", "seeds": [1, 2], "set": {"duration": 0.3},
            "cases": [{"controller.kind": "mpc"}, {"controller.kind": "pd"}],
            "metrics": ["rms_attitude_error_after_onset_rad"]}
    own = run_sweep(spec, tmp_path / "own", workers=1, progress=False, figures=False, batch=2)
    with SharedPool(2, run=run_batch) as pool:
        shared = run_sweep(spec, tmp_path / "shared", workers=2, progress=False,
                           figures=False, batch=2, executor=pool.rows)

    def same(rows):
        return [json.dumps({k: v for k, v in r.items() if k not in ("wall_time_s",
                                                                       "cpu_time_s")},
                           sort_keys=True) for r in rows]

    assert own.complete and shared.complete
    assert same(shared.rows) == same(own.rows)
