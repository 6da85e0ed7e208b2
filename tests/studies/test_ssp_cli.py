"""``hycosim run-ssp`` writes its overview figure as ``hycosim run`` does:
``figures/overview.png``, one panel per component with its outputs, named in
``summary.json``; ``--no-figures`` skips it."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hycosim.studies.cli import main
from hycosim.studies.ssp_cli import overview

from tests.components.fmi.ssp_files import make_system, pack_ssp


@pytest.fixture(scope="module")
def two_fmus_ssp(tmp_path_factory, fmu_model):
    root = tmp_path_factory.mktemp("ssp_figure")
    return pack_ssp(root / "two.ssp", fmu_model("vdp", 2), make_system()[0])


def test_run_ssp_writes_the_overview_figure(two_fmus_ssp, tmp_path):
    out = tmp_path / "o"
    assert main(["run-ssp", str(two_fmus_ssp), "--step", "0.01", "--out", str(out)]) == 0
    png = out / "figures" / "overview.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["figures"] == "figures/overview.png"
    import matplotlib.image as mpimg

    img = mpimg.imread(png)
    assert img.shape[0] > 200 and img.shape[1] > 600  # a page, not an empty canvas
    assert np.std(img[..., :3]) > 0.05  # something is drawn on it
    assert main(["run-ssp", str(two_fmus_ssp), "--step", "0.01", "--out", str(out),
                 "--force", "--no-figures"]) == 0
    assert not (out / "figures").exists()
    assert json.loads((out / "summary.json").read_text())["figures"] is None


def test_the_overview_has_a_panel_per_component(two_fmus_ssp):
    from hycosim.automaton import Master
    from hycosim.components.fmi import read_ssp

    trace = Master(read_ssp(two_fmus_ssp), 0.01).run(1.0)
    fig = overview(trace, "two.ssp")
    blocks = sorted({n.partition(".")[0] for n in trace.signals})
    assert sorted(ax.get_ylabel() for ax in fig.axes) == blocks
    for ax in fig.axes:
        block = ax.get_ylabel()
        assert len(ax.lines) == sum(trace.signals[n].reshape(len(trace.t), -1).shape[1]
                                    for n in trace.signals if n.startswith(block + "."))
    assert fig._suptitle.get_text().startswith("two.ssp: ")
