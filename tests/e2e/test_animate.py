"""``hycosim animate``: the frames show each agent in the colour of the mode the trace
recorded, switching at the recorded switch times; lost control, sensing-range edges,
the ``run --animate`` flag and every error path."""

from __future__ import annotations

import json
import shutil
from contextlib import nullcontext

import numpy as np
import pytest
from hycosim.automaton.exceptions import ParameterError
from hycosim.studies.animate import LOST, MODE_COLOURS, animate_run, edges_at, load_run
from hycosim.studies.cli import main
from hycosim.studies.scenario import load_scenario
from matplotlib.colors import to_rgb
from PIL import Image

FPS = 10


@pytest.fixture(scope="module")
def noise_run(tmp_path_factory):
    """paper-noise for 7 s (switches from about 5 s on), animated at 10 frames/s."""
    d = tmp_path_factory.mktemp("noise")
    assert main(["run", "paper-noise", "--duration", "7", "--no-figures", "--out", str(d)]) == 0
    return d, animate_run(d, d / "a.gif", fps=FPS)


def _frame(path, f: int) -> np.ndarray:
    with Image.open(path) as im:
        im.seek(f)
        return np.asarray(im.convert("RGB"), dtype=float)


def _colour_counts(img: np.ndarray, centre, radius: int = 9) -> dict[int, int]:
    """Pixels within ``radius`` of ``centre`` closer than 50 (of 255) to each status colour."""
    c, r = np.round(centre).astype(int)
    win = img[max(0, r - radius):r + radius + 1, max(0, c - radius):c + radius + 1]
    return {m: int(np.sum(np.linalg.norm(win - 255 * np.array(to_rgb(col)), axis=-1) < 50))
            for m, col in MODE_COLOURS.items()}


def test_frames_show_the_mode_colour_switching_at_the_recorded_switch_times(noise_run):
    d, r = noise_run
    summary = json.loads((d / "summary.json").read_text())
    with Image.open(r.path) as im:
        assert im.n_frames == r.frames == 71  # 7 s at 10 frames/s, both ends included
    assert np.allclose(r.frame_times, np.arange(71) / FPS, atol=0.006)
    code = {"MPC": 0, "TUBE": 1}
    checked = 0
    for s in summary["switches"]:
        # A switch whose agent does not switch again within 0.35 s on either side.
        others = [x["t"] for x in summary["switches"] if x["agent"] == s["agent"] and x is not s]
        if any(abs(t - s["t"]) < 0.35 for t in others):
            continue
        before = int(np.flatnonzero(r.frame_times <= s["t"] - 0.15)[-1])
        after = int(np.flatnonzero(r.frame_times >= s["t"] + 0.15)[0])
        for f, now, then in ((before, s["from"], s["to"]), (after, s["to"], s["from"])):
            n = _colour_counts(_frame(r.path, f), r.pixels[f, s["agent"]])
            assert n[code[now]] >= 10 and n[code[now]] > 3 * n[code[then]], (s, f, n)
        checked += 1
    assert checked >= 3, summary["switches"]


def test_lost_control_is_drawn_in_its_own_colour(noise_run, tmp_path):
    d, _ = noise_run
    shutil.copy(d / "trace.npz", tmp_path)
    summary = json.loads((d / "summary.json").read_text())
    # The per-agent control report of summary.json (status lost-control).
    summary["control"] = [{"agent": i, "kept": i != 1, "lost_at_s": 6.0 if i == 1 else None,
                           "reason": "attitude error" if i == 1 else None} for i in range(4)]
    (tmp_path / "summary.json").write_text(json.dumps(summary))
    v = load_run(tmp_path)
    assert np.all(v.status[1, v.t >= 6.0] == LOST) and not np.any(v.status[1, v.t < 6.0] == LOST)
    assert not np.any(v.status[[0, 2, 3]] == LOST)
    r = animate_run(tmp_path, tmp_path / "lost.gif", fps=2)
    for f, t in enumerate(r.frame_times):
        n = _colour_counts(_frame(r.path, f), r.pixels[f, 1])
        if t >= 6.0:
            assert n[LOST] >= 10 and n[LOST] > 3 * max(n[0], n[1]), (t, n)
        else:
            assert n[LOST] < 3, (t, n)


def test_edges_follow_the_sensing_range_frame_by_frame(noise_run):
    """With a sensing range at the slot spacing (1.414 m) the noisy run's edges come and
    go; each frame's edges are the topology's pairs within range, computed here directly."""
    d, _ = noise_run
    sc = load_scenario("paper-noise", {"formation.sensing_range": 1.414, "duration": 7.0})
    with pytest.raises(ParameterError, match=r"differs from the run's own .*scenario.toml' in "
                                             r"`formation.sensing_range`; drop --scenario"):
        load_run(d, sc)
    with pytest.warns(UserWarning, match="which differs from the run's own scenario.toml in "
                                         "`formation.sensing_range`"):
        v = load_run(d, sc, scenario_override=True)
    base = {(0, 1), (0, 3), (1, 2), (1, 3), (2, 3)}  # the paper's graph, eq. (22)
    counts = set()
    for k in range(0, len(v.t), 7):
        p = v.pos[:, k]
        want = sorted(e for e in base if np.linalg.norm(p[e[0]] - p[e[1]]) <= 1.414)
        assert edges_at(v, p) == want
        counts.add(len(want))
    assert len(counts) > 1, counts  # edges did appear and disappear
    assert edges_at(load_run(d), v.pos[:, 0]) == sorted(base)  # no range: all edges


def test_run_animate_flag_writes_the_gif(tmp_path, capsys):
    assert main(["run", "paper-nominal", "--duration", "1", "--no-figures", "--animate",
                 "--out", str(tmp_path)]) == 0
    assert capsys.readouterr().out.strip().splitlines()[-1] == \
        f"animation: {tmp_path / 'animation.gif'}"
    with Image.open(tmp_path / "animation.gif") as im:
        assert im.n_frames == 16  # 1 s at the default 15 frames/s, both ends included


@pytest.mark.skipif(shutil.which("ffmpeg") is None, reason="ffmpeg is not installed")
def test_mp4_with_ffmpeg(noise_run, tmp_path):
    r = animate_run(noise_run[0], tmp_path / "a.mp4", fps=2)
    assert r.path.stat().st_size > 1000 and r.frames == 15


def test_mp4_without_ffmpeg_is_one_clear_line(noise_run, tmp_path, monkeypatch, capsys):
    from matplotlib import animation

    monkeypatch.setattr(animation.writers, "is_available", lambda name: False)
    assert main(["animate", str(noise_run[0]), "--out", str(tmp_path / "a.mp4")]) == 2
    err = capsys.readouterr().err.splitlines()
    assert err == [("hycosim animate: error: writing .mp4 needs ffmpeg, which is not on the "
                    "PATH; install it (e.g. apt-get install ffmpeg) or write a .gif.")]
    assert not (tmp_path / "a.mp4").exists()


def _copy_run(src, dst, **changes):
    shutil.copy(src / "trace.npz", dst)
    s = json.loads((src / "summary.json").read_text())
    (dst / "summary.json").write_text(json.dumps({**s, **changes}))
    return dst


@pytest.mark.parametrize("kwargs, match", [
    ({"out": "x.avi"}, r"`out` must end in .gif or .mp4; got '.*x.avi'"),
    ({"fps": 0}, r"`fps` must be a positive int; got 0"),
    ({"speed": -1.0}, r"`speed` must be a positive number; got -1.0"),
    ({"scenario": "studies/benchmarks/formation64.toml"},
     r"`scenario` 'studies/benchmarks/formation64.toml' differs from the run's own "
     r"'.*scenario.toml' in `disturbance.constant_start`, .*, \.\.\.; drop --scenario"),
    ({"scenario": "studies/benchmarks/formation64.toml", "scenario_override": True},
     r"`scenario` has 64 agents but the run has 4"),
])
def test_bad_arguments_raise(noise_run, kwargs, match):
    with pytest.raises(ParameterError, match=match), \
            pytest.warns(UserWarning) if kwargs.get("scenario_override") else nullcontext():
        animate_run(noise_run[0], **kwargs)


def test_bad_run_directories_raise(noise_run, tmp_path):
    with pytest.raises(ParameterError, match=r"must hold a run written by `hycosim run`; "
                                             r"missing trace.npz, summary.json"):
        animate_run(tmp_path)
    d = noise_run[0]
    (tmp_path / "a").mkdir()
    with pytest.raises(ParameterError, match=r"scenario 'mine' is not a built-in one; pass its "
                                             r"file with --scenario"):
        load_run(_copy_run(d, tmp_path / "a", scenario="mine"))
    (tmp_path / "b").mkdir()
    with pytest.raises(ParameterError, match=r"summary.json key `control` must be a list of 4 "
                                             r"dicts with `lost_at_s`; got 'yes'"):
        load_run(_copy_run(d, tmp_path / "b", control="yes"))
    assert not np.any(load_run(_copy_run(d, tmp_path / "b", control=[])).status == LOST)


def test_cli_error_is_one_line(tmp_path, capsys):
    assert main(["animate", str(tmp_path), "--fps", "0"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert err == ["hycosim animate: error: `fps` must be a positive int; got 0."]
