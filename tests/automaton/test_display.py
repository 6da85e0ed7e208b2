"""Things to look at: ``Diagram.draw()`` on the tutorials' diagrams and the formation (every
block, port and wire drawn, SVG and PNG written), the rich displays of diagrams and traces
in Jupyter (``_repr_svg_``, ``_repr_html_``)."""

from __future__ import annotations

import runpy
import sys
from pathlib import Path

import control
import numpy as np
import pytest
from hycosim.automaton import Diagram, Master, StateSpace, Step
from hycosim.components.control.pid_block import PIDController
from matplotlib.patches import FancyArrowPatch

from tests.helpers import ROOT


def _texts(fig) -> list[str]:
    return [t.get_text() for ax in fig.axes for t in ax.texts]


def _check_drawing(d: Diagram, tmp_path: Path, stem: str) -> None:
    fig = d.draw(tmp_path / f"{stem}.svg")
    texts = _texts(fig)
    for name, b in d.blocks.items():
        assert name in texts, name
        for p in (*b.inputs, *b.outputs):  # a port's name, with its size when not 1
            assert any(t == p or t.startswith(p + " ") for t in texts), (name, p)
    wires = [p for ax in fig.axes for p in ax.patches if isinstance(p, FancyArrowPatch)]
    assert len(wires) == len(d.connections)
    svg = (tmp_path / f"{stem}.svg").read_text()
    assert svg.lstrip().startswith("<?xml") and "</svg>" in svg
    d.draw(tmp_path / f"{stem}.png")
    assert (tmp_path / f"{stem}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.fixture
def diagrams_run(monkeypatch):
    """Every diagram a Master is built on while the fixture is active."""
    seen: list[Diagram] = []
    init = Master.__init__

    def spy(self, diagram, *args, **kwargs):
        seen.append(diagram)
        init(self, diagram, *args, **kwargs)

    monkeypatch.setattr(Master, "__init__", spy)
    return seen


@pytest.mark.parametrize("script, argv", [("mpc_switch.py", []),
                                          ("fast_block.py", ["--steps", "20"])])
def test_draw_on_the_tutorials_diagrams(script, argv, diagrams_run, tmp_path, monkeypatch,
                                        capsys):
    monkeypatch.setattr(sys, "argv", [script, *argv])
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    runpy.run_path(str(ROOT / "docs" / "tutorials" / script), run_name="__main__")
    capsys.readouterr()
    assert diagrams_run, f"{script} built no diagram"
    for i, d in enumerate({id(d): d for d in diagrams_run}.values()):
        _check_drawing(d, tmp_path, f"{Path(script).stem}-{i}")


def test_draw_on_the_formation_diagram(tmp_path):
    from hycosim.studies.builder import build
    from hycosim.studies.scenario import load_scenario

    for layout in ("fleet", "agents"):
        d, _ = build(load_scenario("paper-noise"), layout=layout)
        _check_drawing(d, tmp_path, f"formation-{layout}")


def _pid_loop() -> Diagram:
    d = Diagram([StateSpace("plant", control.tf([1.0], [1.0, 0.6, 1.0])),
                 PIDController("pid", 2.0, 1.5, 0.6, period=0.05), Step("ref", 0.0, after=[1.0])])
    d.connect("ref.out", "pid.r")
    d.connect("plant.out", "pid.y")
    d.connect("pid.u", "plant.in", transform=lambda v: 0.5 * v)
    return d


def test_loops_are_drawn_back_beneath_and_fixed_inputs_show_their_values(tmp_path):
    d = _pid_loop()
    d2 = Diagram([StateSpace("plant", control.tf([1.0], [1.0, 1.0]))])
    d2.set_input("plant.in", [0.25])
    fig = d2.draw()
    assert "=[0.25]" in _texts(fig)
    fig = d.draw()
    (ax,) = fig.axes
    wires = [p for p in ax.patches if isinstance(p, FancyArrowPatch)]
    back = [w for w in wires if np.allclose(w.get_facecolor()[:3], (0xa3 / 255, 0x3b / 255,
                                                                     0x3b / 255))]
    assert len(back) == 1  # plant.out -> pid.y closes the loop: the plant has no feedthrough
    assert "~" in _texts(fig)  # the wire with a transform


def test_rich_displays_of_a_diagram_and_a_trace():
    d = _pid_loop()
    svg = d._repr_svg_()
    assert svg.lstrip().startswith("<?xml") and "</svg>" in svg
    page = d._repr_html_()
    assert page.startswith("<div>") and "<svg" in page and "<?xml" not in page
    assert "3 blocks, 3 wires" in page
    assert "evaluation order: plant &rarr; ref &rarr; pid" in page  # declaration order
    broken = Diagram([StateSpace("plant", control.tf([1.0], [1.0, 1.0]))])
    assert "not runnable</b>: input plant.in is not connected" in broken._repr_html_()
    tr = Master(d, 0.05).run(1.0)
    page = tr._repr_html_()
    assert "21 samples, t = 0 .. 1 s; 3 signals" in page and page.count("<svg") == 1
    for name in tr.signals:
        assert f"<td>{name}</td>" in page
    final = f"{tr['plant.out'][-1, 0]:.4g}"
    assert final in page
