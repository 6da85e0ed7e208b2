"""Hostile inputs and faults: interrupted writes leave the old file, the outputs of
``animate`` survive a Ctrl-C, a signal while a run draws its figures keeps the run, and
large fleets get figures of a fixed size."""

from __future__ import annotations

import json
import os
import signal
import time

import numpy as np
import pytest
from hycosim.automaton import Trace, atomic
from hycosim.studies.cli import main


def test_an_interrupted_atomic_write_leaves_the_old_file(tmp_path):
    target = tmp_path / "a.gif"
    atomic.write_text(target, "old")
    with pytest.raises(KeyboardInterrupt), atomic.atomic_path(target) as tmp:
        assert tmp.parent == tmp_path and tmp.suffix == ".gif" and tmp.name.startswith(".")
        tmp.write_text("half")
        raise KeyboardInterrupt
    assert target.read_text() == "old" and os.listdir(tmp_path) == ["a.gif"]
    assert atomic.write_bytes(target, b"new") == target and target.read_bytes() == b"new"
    with pytest.raises(FileNotFoundError), atomic.atomic_path(target):
        pass  # nothing written: nothing replaced
    assert target.read_bytes() == b"new"


def test_ctrl_c_during_animate_leaves_the_old_gif(tmp_path, monkeypatch, capsys):
    from hycosim.studies import animate

    assert main(["run", "paper-nominal", "--duration", "1", "--no-figures", "--animate",
                 "--out", str(tmp_path)]) == 0
    gif = tmp_path / "animation.gif"
    old = gif.read_bytes()
    draw, drawn = animate._Scene.draw, []

    def interrupted(self, k):
        drawn.append(k)
        if len(drawn) == 5:
            raise KeyboardInterrupt
        draw(self, k)

    monkeypatch.setattr(animate._Scene, "draw", interrupted)
    capsys.readouterr()
    assert main(["animate", str(tmp_path), "--fps", "30"]) == 130
    assert capsys.readouterr().err.startswith("hycosim animate: interrupted by SIGINT")
    assert gif.read_bytes() == old  # 16 frames at 15/s, not the 4 drawn at 30/s
    assert not [p for p in os.listdir(tmp_path) if p.startswith(".animation")]


# ---------------------------------------------------------------------------- run figures

def _fleet(tmp_path, n: int, duration: float = 0.2):
    side = int(np.ceil(np.sqrt(n)))
    offs = [[-1.5 * (i // side), 1.5 * (i % side), 0.0] for i in range(n)]
    p = tmp_path / f"f{n}.toml"
    p.write_text(f'name = "f{n}"\nduration = {duration}\n[formation]\nagents = {n}\n'
                 f'topology = "ring"\nleaders = [0]\noffsets = {offs!r}\n')
    return p


def test_sigint_during_the_figures_of_300_agents_keeps_the_trace(tmp_path, monkeypatch,
                                                                 capsys):
    """The signal arrives as the first figure is saved; the run ends within 5 s with the
    trace and summary saved and no figures."""
    from hycosim.studies import figures

    save, sent = figures._write, []  # the default overview's writer

    def save_then_signal(fig, path, tight=False):
        out = save(fig, path, tight)
        if not sent:
            sent.append(time.monotonic())
            os.kill(os.getpid(), signal.SIGINT)
        return out

    monkeypatch.setattr(figures, "_write", save_then_signal)
    out = tmp_path / "o"
    rc = main(["run", str(_fleet(tmp_path, 300)), "--out", str(out)])
    assert rc == 130 and time.monotonic() - sent[0] < 5.0
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == (f"hycosim run: interrupted by SIGINT while drawing the figures; the "
                       f"trace and summary are saved in {out}, without figures")
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "ok" and summary["figures"] == "interrupted"
    assert Trace.load_npz(out / "trace.npz").t[-1] == pytest.approx(0.2)
    assert not (out / "figures").exists() and not list(out.glob(".staging-*"))


def test_large_fleets_get_summary_figures_of_a_fixed_size(tmp_path):
    from hycosim.studies.figures import MAX_AGENT_PANELS
    from PIL import Image

    out = tmp_path / "o"
    assert main(["run", str(_fleet(tmp_path, MAX_AGENT_PANELS + 1)), "--figures", "all",
                 "--out", str(out)]) == 0
    names = sorted(p.name for p in (out / "figures").iterdir())
    assert names == ["attitude_error.png", "modes.png", "overview.png", "positions.png",
                     "torque_agent0.png"]
    for name in names:
        with Image.open(out / "figures" / name) as im:
            assert im.size[0] * im.size[1] <= 900 * 700, (name, im.size)
