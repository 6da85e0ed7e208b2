"""The search's convergence figure: one panel per searched regime whose titles (the
regimes' long descriptions, wrapped) stay inside their own column, and every search's
history drawn."""

from __future__ import annotations

from hycosim.studies.figures import plt
from hycosim.studies.paper import figures, plan


def _tunings() -> dict:
    rec = {"hypervolume": [[12, 0.5], [24, 0.8], [36, 1.0]], "converged": True,
           "evaluations": 36}
    return {"meta": {"train_seeds": [101, 102, 103, 104]},
            "regimes": {r: {"mpc": dict(rec), "hybrid": {**rec, "converged": False}}
                        for r in plan.REGIMES}}


def test_panel_titles_do_not_run_into_each_other(tmp_path, monkeypatch):
    seen = {}

    def keep(fig, path):
        fig.tight_layout()
        fig.canvas.draw()
        r = fig.canvas.get_renderer()
        seen["titles"] = [(ax.title.get_window_extent(r), ax.get_window_extent(r))
                          for ax in fig.axes if ax.get_visible()]
        seen["lines"] = [len(ax.lines) for ax in fig.axes if ax.get_visible()]
        plt().close(fig)
        return path

    monkeypatch.setattr(figures, "_save", keep)
    figures.convergence_figure(plt(), tmp_path, _tunings())
    titles = seen["titles"]
    assert len(titles) == len(plan.REGIMES) and seen["lines"] == [2] * len(titles)
    for i, (ti, _) in enumerate(titles):
        for tj, _ in titles[i + 1:]:
            assert not ti.overlaps(tj)
    # each title within its panel's horizontal span (a little slack for the wrap)
    for t, ax in titles:
        assert t.x0 >= ax.x0 - 0.1 * ax.width and t.x1 <= ax.x1 + 0.1 * ax.width
