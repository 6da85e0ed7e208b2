"""Hostile inputs and faults: interrupted writes leave the old file, and the outputs of
``animate`` survive a Ctrl-C."""

from __future__ import annotations

import os

import pytest

from automaton import atomic
from studies.cli import main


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
    from studies import animate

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
