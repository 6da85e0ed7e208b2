"""Work is estimated before it starts and refused above a limit, with the estimate and how
to lift it: a sweep of too many runs, a stability report of too many agents, an animation
of too many frames; a truncated summary.json is one line for animate (issue 35)."""

from __future__ import annotations

import re
import time
from pathlib import Path

import pytest
from hycosim.automaton.exceptions import ParameterError
from hycosim.studies.cli import main
from hycosim.studies.sweep.spec import MAX_RUNS, load_spec


def _err(capsys) -> list[str]:
    return capsys.readouterr().err.splitlines()


def test_a_seed_range_of_a_hundred_million_is_refused_before_it_is_made(tmp_path, capsys):
    spec = tmp_path / "big.toml"
    spec.write_text('base = "paper-noise"\nseeds = { start = 0, stop = 100000000 }\n')
    t0 = time.process_time()
    assert main(["sweep", str(spec), "--out", str(tmp_path / "o")]) == 2
    assert time.process_time() - t0 < 5  # no list of 1e8 seeds was made
    assert _err(capsys) == [
        "hycosim sweep: error: spec key `seeds` = {'start': 0, 'stop': 100000000} means 1e+08 "
        f"seeds, more runs than the limit of {MAX_RUNS} (--max-runs); narrow it or raise the "
        "limit."]
    assert not (tmp_path / "o").exists()


def test_a_sweep_of_too_many_runs_is_refused_with_its_estimate(tmp_path):
    spec = tmp_path / "grid.toml"
    spec.write_text('base = "paper-noise"\nseeds = { start = 1, stop = 2000 }\n[vary]\n'
                    '"formation.k2" = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]\n'
                    '"controller.hybrid.eps" = [0.0005, 0.001, 0.002, 0.003, 0.004, 0.005, '
                    '0.006, 0.007, 0.008, 0.009]\n')
    # 60 cases x 2000 seeds of 3000 steps x 4 agents at 2 us an agent-step
    with pytest.raises(ParameterError, match=re.escape(
            "the sweep has 60 cases x 2000 seeds = 1.2e+05 runs, about 0.8 CPU hours "
            "(1.44e+09 agent-steps at ~2 us each); the limit is 100000 (--max-runs)")):
        load_spec(spec)
    assert len(load_spec(spec, max_runs=120_000)["seeds"]) == 2000


def test_a_stability_report_of_a_hundred_million_agents_is_refused(tmp_path, capsys):
    assert main(["stability", "--topology", "ring", "--agents", "100000000", "--out",
                 str(tmp_path / "o")]) == 2
    assert _err(capsys) == [
        "hycosim stability: error: `--agents` = 100000000: the spectrum of G is a dense "
        "100000000 x 100000000 eigenvalue problem, about 2.24e+08 GiB and 1.3e+24 "
        "floating-point operations; the limit is 2 GiB (--allow-large lifts it)."]
    assert not (tmp_path / "o").exists()


def test_the_stability_limit_is_the_dense_problems_memory():
    from hycosim.studies.stability_report import MAX_DENSE_BYTES, check_size

    n = int((MAX_DENSE_BYTES / 24) ** 0.5)  # 3 N^2 doubles, undirected
    check_size(n, False)
    with pytest.raises(ParameterError, match=rf"`--agents` = {n + 1}: "):
        check_size(n + 1, False)
    with pytest.raises(ParameterError, match=r"eigenvalue problem, about 2 GiB"):
        check_size(int((MAX_DENSE_BYTES / 40) ** 0.5) + 1, True)  # 5 N^2 directed
    check_size(10 * n, False, allow=True)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("anim") / "run"
    assert main(["run", "paper-nominal", "--duration", "0.5", "--no-figures", "--out",
                 str(out)]) == 0
    return out


def test_an_animation_of_too_many_frames_is_refused_with_its_estimate(run_dir, tmp_path,
                                                                      capsys):
    gif = tmp_path / "a.gif"
    assert main(["animate", str(run_dir), "--out", str(gif), "--speed", "1e-6"]) == 2
    assert _err(capsys) == [
        "hycosim animate: error: `speed` = 1e-06 at `fps` = 15 means 7.5e+06 frames for 0.5 s "
        "of flight, about 1.75e+03 GiB of GIF frames in memory; the limit is 5000 frames: a "
        "`--speed` of at least 0.0015, a lower `--fps`, or a larger `--max-frames`."]
    assert not gif.exists()
    # the suggested speed fits
    assert main(["animate", str(run_dir), "--out", str(gif), "--speed", "0.05",
                 "--max-frames", "151"]) == 0
    assert main(["animate", str(run_dir), "--out", str(gif), "--speed", "0.05",
                 "--max-frames", "150"]) == 2


def test_animate_says_a_truncated_summary_in_one_line(run_dir, tmp_path, capsys):
    import shutil

    cut = tmp_path / "cut"
    shutil.copytree(run_dir, cut)
    text = (cut / "summary.json").read_text()
    (cut / "summary.json").write_text(text[: len(text) // 2])
    assert main(["animate", str(cut)]) == 2
    (line,) = _err(capsys)
    assert line.startswith(f"hycosim animate: error: `run_dir` {str(cut)!r}: its summary.json "
                           f"is not a run's summary (") and line.endswith(
        "); run the scenario again.")
