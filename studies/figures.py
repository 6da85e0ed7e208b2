"""Figures of a run and of the paper study. Every figure is saved and closed.

``hycosim run`` draws one overview by default (:func:`run_figures`): a
:class:`matplotlib.figure.Figure` on the Agg canvas, without pyplot (whose import
alone costs about as much as the drawing) and without ``tight_layout`` (a second
draw pass: the layout is fixed instead). ``--figures all`` adds the detailed ones.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["FIGURE_SETS", "overview_figure", "run_figures", "plt"]

#: What ``hycosim run --figures`` may draw: the one overview (default) or every figure.
FIGURE_SETS = ("overview", "all")
_DPI = 100


def plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as pyplot
    return pyplot


def _save(fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt().close(fig)
    return path


def mark_switches(ax, summary: dict, agent: int | None = None) -> None:
    """Dotted vertical lines at the switch instants (of one agent or all)."""
    first = True
    for s in summary["switches"]:
        if agent is None or s["agent"] == agent:
            ax.axvline(s["t"], color="k", ls=":", lw=0.8,
                       label="switch MPC<->TUBE" if first else None)
            first = False


def xy_plot(ax, trace, n: int, title: str) -> None:
    r = trace["reference"]
    ax.plot(r[:, 0], r[:, 1], "k--", lw=1, label="reference (leader)")
    for i in range(n):
        x = trace[f"agent{i}.state"]
        ax.plot(x[:, 0], x[:, 1], lw=1.2, label=f"agent {i}")
        ax.plot(x[0, 0], x[0, 1], "o", color=f"C{i}", ms=4)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", "datalim")
    ax.set_title(title)
    ax.legend(fontsize=7, loc="upper right")
    ax.grid(alpha=0.3)


def attitude_error_plot(ax, trace, agent: int, summary: dict, label: str = "") -> None:
    e = trace[f"agent{agent}.state"][:, 6:9] - trace[f"agent{agent}.attitude_ref"]
    for k, name in enumerate(("phi", "theta", "psi")):
        ax.plot(trace.t, np.degrees(e[:, k]), lw=0.8, label=f"e_{name} {label}".strip())
    ax.set_xlabel("t [s]")
    ax.set_ylabel("attitude error [deg]")
    ax.grid(alpha=0.3)


def torque_plot(axs, trace, agent: int, summary: dict, label: str = "applied",
                bounds: bool = True) -> None:
    tau = trace[f"agent{agent}.torque"]
    b = summary["bounds"]["torque_Nm"]
    for k, ax in enumerate(axs):
        ax.plot(trace.t, tau[:, k], lw=0.8, label=f"tau{k + 1} {label}")
        if bounds:
            ax.axhline(b[k], color="r", ls="--", lw=1, label="hard bound")
            ax.axhline(-b[k], color="r", ls="--", lw=1)
        ax.set_ylabel(f"tau{k + 1} [N m]")
        ax.grid(alpha=0.3)
    axs[-1].set_xlabel("t [s]")
    axs[0].legend(fontsize=7, loc="upper right")


def _figure(figsize: tuple[float, float]):
    """A figure on the Agg canvas, without pyplot (nothing to close: it is garbage)."""
    from matplotlib.figure import Figure

    return Figure(figsize=figsize, dpi=_DPI)


def _write(fig, path: Path, tight: bool = False) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    if tight:
        fig.tight_layout()
    # zlib level 1: a third of the encoding time of the default 6, files ~30 % larger
    fig.savefig(path, dpi=_DPI, pil_kwargs={"compress_level": 1})
    return path


def overview_figure(path: Path, trace, summary: dict) -> Path:
    """One page of a run: the positions in the plane, each agent's largest attitude
    error (any axis, deg) with its switches, and the controller mode of each agent."""
    n = summary["agents"]
    fig = _figure((10.0, 5.0))
    gs = fig.add_gridspec(2, 2, width_ratios=(1.0, 1.35), left=0.07, right=0.985,
                          bottom=0.1, top=0.9, wspace=0.22, hspace=0.12)
    xy_plot(fig.add_subplot(gs[:, 0]), trace, n, "positions")
    ax = fig.add_subplot(gs[0, 1])
    for i in range(n):
        e = trace[f"agent{i}.state"][:, 6:9] - trace[f"agent{i}.attitude_ref"]
        # log scale: the start-up transient and the noise floor both readable
        ax.semilogy(trace.t, np.maximum(np.degrees(np.max(np.abs(e), axis=1)), 1e-6), lw=0.8,
                    label=f"agent {i}")
    ax.set_ylim(bottom=max(1e-4, ax.get_ylim()[0]))
    # plain tick labels (0.01): the default 10^-2 goes through mathtext, which costs more
    # than the rest of the panel
    from matplotlib.ticker import FuncFormatter, NullFormatter

    ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    ax.yaxis.set_minor_formatter(NullFormatter())
    ax.set_ylabel("max |attitude error| [deg]")
    ax.tick_params(labelbottom=False)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper right", ncol=min(n, 6))
    mx = fig.add_subplot(gs[1, 1], sharex=ax)  # the switches are the mode's steps
    for i in range(n):
        mx.step(trace.t, trace[f"agent{i}.mode"] + 0.04 * i, where="post", lw=0.9)
    moded = all(np.all(trace[f"agent{i}.mode"] >= 0) for i in range(n))
    mx.set_yticks([0, 1] if moded else [-1, 0, 1], ["MPC", "TUBE"] if moded else
                  ["none", "MPC", "TUBE"])
    mx.set_ylim(-0.3 if moded else -1.3, 1.5)
    mx.set_xlabel("t [s]")
    mx.set_ylabel("mode")
    mx.grid(alpha=0.3)
    fig.suptitle(f"{summary['scenario']} / {summary['controller']}: {summary['status']}, "
                 f"{len(summary['switches'])} switches", fontsize=11)
    return _write(fig, path)


def run_figures(folder: Path, trace, summary: dict, info: dict,
                which: str = "overview") -> list[Path]:
    """The figures of a run in ``folder``: ``overview.png`` (:func:`overview_figure`);
    with ``which = "all"`` also ``positions.png``, ``attitude_error.png`` (per agent and
    axis), ``torque_agent0.png`` (with the hard bounds) and ``modes.png``."""
    if which not in FIGURE_SETS:
        from automaton.exceptions import ParameterError

        raise ParameterError(f"`figures` must be one of {FIGURE_SETS}; got {which!r}.")
    out = [overview_figure(folder / "overview.png", trace, summary)]
    if which == "overview":
        return out
    n = summary["agents"]
    fig = _figure((6, 5))
    xy_plot(fig.add_subplot(), trace, n, f"{summary['scenario']} / {summary['controller']}: "
                                         f"positions")
    out.append(_write(fig, folder / "positions.png", tight=True))
    fig = _figure((8, 2.2 * n))
    axs = np.atleast_1d(fig.subplots(n, 1, sharex=True))
    for i, ax in enumerate(axs):
        attitude_error_plot(ax, trace, i, summary)
        mark_switches(ax, summary, i)
        ax.set_title(f"agent {i}", fontsize=9)
    axs[0].legend(fontsize=7, loc="upper right", ncol=4)
    out.append(_write(fig, folder / "attitude_error.png", tight=True))
    fig = _figure((8, 6))
    axs = fig.subplots(3, 1, sharex=True)
    torque_plot(axs, trace, 0, summary)
    axs[0].set_title("agent 0: applied torques and hard bounds")
    out.append(_write(fig, folder / "torque_agent0.png", tight=True))
    fig = _figure((8, 2.5))
    ax = fig.add_subplot()
    for i in range(n):
        ax.step(trace.t, trace[f"agent{i}.mode"] + 0.04 * i, where="post", label=f"agent {i}")
    ax.set_yticks([-1, 0, 1], ["none", "MPC", "TUBE"])
    ax.set_xlabel("t [s]")
    ax.set_title("controller mode")
    ax.legend(fontsize=7, ncol=4)
    out.append(_write(fig, folder / "modes.png", tight=True))
    return out
