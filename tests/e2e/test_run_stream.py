"""``hycosim run --stream``: a streamed run folder equals the in-memory one (trace, array
for array; summary, key for key) and its summary says it streamed; auto keeps a small
run in memory; a stream with no npz format leaves no trace.npz behind."""

from __future__ import annotations

import json

import numpy as np
from hycosim.automaton import Trace
from hycosim.studies.cli import main


def _run(tmp_path, name: str, *extra: str) -> tuple[dict, Trace | None]:
    out = tmp_path / name
    assert main(["run", "paper-noise", "--duration", "0.5", "--no-figures", "--out",
                 str(out), *extra]) == 0
    summary = json.loads((out / "summary.json").read_text())
    path = out / "trace.npz"
    return summary, Trace.load_npz(path) if path.exists() else None


def test_a_streamed_run_folder_equals_the_in_memory_one(tmp_path):
    s_mem, t_mem = _run(tmp_path, "mem", "--stream", "never")
    s_str, t_str = _run(tmp_path, "str", "--stream", "always")
    s_auto, _ = _run(tmp_path, "auto")  # 4 agents x 0.5 s: far below 64 MiB
    assert (s_mem["recording"]["streamed"], s_str["recording"]["streamed"],
            s_auto["recording"]["streamed"]) == (False, True, False)
    assert s_str["recording"]["chunk_samples"] == 51
    drop = {"wall_time_s", "recording", "provenance"}
    assert {k: v for k, v in s_mem.items() if k not in drop} == \
        {k: v for k, v in s_str.items() if k not in drop}
    assert t_mem is not None and t_str is not None
    assert list(t_mem.signals) == list(t_str.signals) and np.array_equal(t_mem.t, t_str.t)
    for n in t_mem.signals:
        assert np.array_equal(t_mem[n], t_str[n]), n
    for n in t_mem.modes:
        assert np.array_equal(t_mem.modes[n], t_str.modes[n])
    assert t_mem.jumps == t_str.jumps and t_mem.labels == t_str.labels
    assert t_mem.fleets == t_str.fleets and t_mem.units == t_str.units


def test_a_stream_read_back_for_csv_only_leaves_no_npz(tmp_path):
    s, t = _run(tmp_path, "csv", "--stream", "always", "--format", "csv")
    assert s["recording"]["streamed"] and t is None
    back = Trace.load_csv(tmp_path / "csv" / "trace.csv")
    assert back["state"].shape == (51, 4, 12)


def test_an_isolated_run_streams_in_its_child_and_the_parent_saves_the_file(tmp_path):
    s_iso, t_iso = _run(tmp_path, "iso", "--stream", "always", "--isolate")
    s_mem, t_mem = _run(tmp_path, "mem", "--stream", "never")
    assert s_iso["recording"]["streamed"] and t_iso is not None and t_mem is not None
    for n in t_mem.signals:  # the child's trace reached the parent as arrays in the file
        assert np.array_equal(t_mem[n], t_iso[n]), n
    assert t_mem.jumps == t_iso.jumps and t_mem.labels == t_iso.labels
