"""Figures of a run and of the paper study. Every figure is saved and closed.

``hycosim run`` draws one overview by default (:func:`run_figures`): a
:class:`matplotlib.figure.Figure` on the Agg canvas, without pyplot (whose import
alone costs about as much as the drawing) and without ``tight_layout`` (a second
draw pass: the layout is fixed instead). ``--figures all`` adds the detailed ones.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

__all__ = ["FIGURE_SETS", "LOG_RATIO", "MAX_AGENT_PANELS", "NEAR_BOUND", "axis_scale",
           "bound_lines", "overview_figure", "run_figures", "plt", "set_scales"]

if TYPE_CHECKING:
    from .builder import RunInfo

#: What ``hycosim run --figures`` may draw: the one overview (default) or every figure.
FIGURE_SETS = ("overview", "all")
_DPI = 100


def plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as pyplot
    return pyplot


#: A positive axis is drawn on a log scale when its largest value is at least this many times
#: its smallest: below it (a decade and a bit) a log axis only bends a linear range and
#: hides its differences (a 1 % range on a log axis reads as one tick).
LOG_RATIO = 20.0


def axis_scale(values, ratio: float = LOG_RATIO) -> str:
    """``"log"`` or ``"linear"`` for an axis showing ``values`` (any nested sequence;
    NaN and inf ignored): log only when every value is positive and they span at least
    ``ratio`` (max / min), linear otherwise (also for no finite value).

    Parameters
    ----------
    values : array_like
        What the axis shows (means and interval ends alike).
    ratio : float
        The max / min ratio from which a log axis pays; must be > 1.
    """
    if not (isinstance(ratio, (int, float)) and ratio > 1):
        from hycosim.automaton.exceptions import ParameterError

        raise ParameterError(f"`ratio` must be a number > 1; got {ratio!r}.")
    v = np.asarray(values, dtype=float).ravel()
    v = v[np.isfinite(v)]
    if not len(v) or v.min() <= 0:
        return "linear"
    return "log" if v.max() / v.min() >= ratio else "linear"


def set_scales(ax, x=None, y=None, ratio: float = LOG_RATIO) -> tuple[str, str]:
    """Set each axis of ``ax`` given its values to :func:`axis_scale`'s choice (an axis
    given None keeps its scale); returns the two scales. A log axis over at most
    :data:`FEW_DECADES` is ticked at 1, 2 and 5 of each decade with plain labels (0.02,
    0.05, 0.1): matplotlib's default labels its minor ticks there, crowding the axis."""
    for values, axis, scale in ((x, ax.xaxis, ax.set_xscale), (y, ax.yaxis, ax.set_yscale)):
        if values is None:
            continue
        scale(axis_scale(values, ratio))
        if axis.get_scale() == "log":
            _few_decades(axis, values)
    return ax.get_xscale(), ax.get_yscale()


#: Up to this many decades a log axis gets ticks at 1, 2 and 5 of each (:func:`set_scales`).
FEW_DECADES = 2.5


def _few_decades(axis, values) -> None:
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    v = np.asarray(values, dtype=float).ravel()
    v = v[np.isfinite(v) & (v > 0)]
    if not len(v) or np.log10(v.max() / v.min()) > FEW_DECADES:
        return
    axis.set_major_locator(LogLocator(base=10.0, subs=(1.0, 2.0, 5.0)))
    axis.set_major_formatter(FuncFormatter(lambda t, _: f"{t:g}"))
    axis.set_minor_formatter(NullFormatter())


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
                bounds: bool = True, color: str | None = None) -> None:
    """Agent ``agent``'s applied torques, one axis each, with the hard bounds
    (:func:`bound_lines`) when ``bounds``; ``color`` of the lines (default: the cycle)."""
    tau = trace[f"agent{agent}.torque"]
    b = summary["bounds"]["torque_Nm"]
    for k, ax in enumerate(axs):
        ax.plot(trace.t, tau[:, k], lw=0.8, label=f"tau{k + 1} {label}", color=color)
        if bounds:
            bound_lines(ax, float(b[k]), "hard bound", "N m")
        ax.set_ylabel(f"tau{k + 1} [N m]")
        ax.grid(alpha=0.3)
    axs[-1].set_xlabel("t [s]")
    axs[0].legend(fontsize=7, loc="upper right")


#: :func:`bound_lines` draws a bound as lines when the signal reaches this share of it.
NEAR_BOUND = 0.4


def bound_lines(ax, bound: float, label: str = "bound", unit: str = "",
                near: float = NEAR_BOUND) -> bool:
    """A symmetric bound +-``bound`` on ``ax`` for the lines drawn on it so far.

    Where they reach ``near`` of the bound, it is drawn as dashed lines; below that the
    axis keeps the signal's own range (a bound far outside it would flatten the signal
    into a line) and the bound is stated in the panel, with a second scale on the right
    in per cent of it. Returns whether the lines were drawn."""
    ys = [np.asarray(ln.get_ydata(), dtype=float) for ln in ax.get_lines()]
    peak = max((float(np.nanmax(np.abs(y))) for y in ys if y.size), default=0.0)
    if peak >= near * bound:
        ax.axhline(bound, color="r", ls="--", lw=1, label=label)
        ax.axhline(-bound, color="r", ls="--", lw=1)
        return True
    sec = ax.secondary_yaxis("right", functions=(lambda v: 100.0 * v / bound,
                                                 lambda p: p * bound / 100.0))
    sec.set_ylabel("% of bound", fontsize=7)
    sec.tick_params(labelsize=7)
    ax.text(0.01, 0.04, f"{label} +-{bound:.3g} {unit} off this scale: the peak is "
            f"{100.0 * peak / bound:.0f} % of it".replace("  ", " "), transform=ax.transAxes,
            fontsize=7, color="r", va="bottom")
    return False


#: Above this many agents the per-agent figures become summary figures (the worst agent
#: and the spread over agents): one panel per agent would grow without bound (300 agents:
#: a figure 660 inches tall) and a legend entry per agent hides the data.
MAX_AGENT_PANELS = 8


def _detailed_figures(folder: Path, trace, summary: dict) -> list[Path]:
    """The detailed figures of a run: positions, attitude errors, agent 0's torques, modes.

    Up to :data:`MAX_AGENT_PANELS` agents each has its own panel and legend entry;
    a larger fleet gets summary figures of a fixed size (every trajectory drawn thin,
    no legend per agent; the worst agent's and the median attitude error; the number
    of agents in each mode), so the cost and the size of the figures do not grow
    with the fleet beyond drawing its lines.
    """
    P = plt()
    n = summary["agents"]
    if n > MAX_AGENT_PANELS:
        return _fleet_figures(P, folder, trace, summary, n)
    out = []
    fig, ax = P.subplots(figsize=(6, 5))
    xy_plot(ax, trace, n, f"{summary['scenario']} / {summary['controller']}: positions")
    out.append(_save(fig, folder / "positions.png"))
    fig, axs = P.subplots(n, 1, figsize=(8, 2.2 * n), sharex=True)
    for i, ax in enumerate(np.atleast_1d(axs)):
        attitude_error_plot(ax, trace, i, summary)
        mark_switches(ax, summary, i)
        ax.set_title(f"agent {i}", fontsize=9)
    np.atleast_1d(axs)[0].legend(fontsize=7, loc="upper right", ncol=4)
    out.append(_save(fig, folder / "attitude_error.png"))
    out.append(_torque_figure(P, folder, trace, summary))
    fig, ax = P.subplots(figsize=(8, 2.5))
    for i in range(n):
        ax.step(trace.t, trace[f"agent{i}.mode"] + 0.04 * i, where="post", label=f"agent {i}")
    ax.set_yticks([-1, 0, 1], ["none", "MPC", "TUBE"])
    ax.set_xlabel("t [s]")
    ax.set_title("controller mode")
    ax.legend(fontsize=7, ncol=4)
    out.append(_save(fig, folder / "modes.png"))
    return out


def _torque_figure(P, folder: Path, trace, summary: dict) -> Path:
    fig, axs = P.subplots(3, 1, figsize=(8, 6), sharex=True)
    torque_plot(axs, trace, 0, summary)
    axs[0].set_title("agent 0: applied torques and hard bounds")
    return _save(fig, folder / "torque_agent0.png")


def _fleet_figures(P, folder: Path, trace, summary: dict, n: int) -> list[Path]:
    """The summary figures of a fleet of more than :data:`MAX_AGENT_PANELS` agents."""
    out = []
    fig, ax = P.subplots(figsize=(6, 5))
    r = trace["reference"]
    colours = P.get_cmap("viridis")(np.linspace(0, 1, n))
    start = np.array([trace[f"agent{i}.state"][0, :2] for i in range(n)])
    for i in range(n):
        x = trace[f"agent{i}.state"]
        ax.plot(x[:, 0], x[:, 1], lw=0.5, color=colours[i], alpha=0.6)
    ax.scatter(start[:, 0], start[:, 1], s=3, c=colours, label="start")
    ax.plot(r[:, 0], r[:, 1], "k--", lw=1, label="reference (leader)")
    ax.plot([], [], color=colours[n // 2], lw=0.8, label=f"{n} agents (colour: index)")
    ax.set(xlabel="x [m]", ylabel="y [m]",
           title=f"{summary['scenario']} / {summary['controller']}: positions")
    ax.set_aspect("equal", "datalim")
    ax.legend(fontsize=7, loc="upper right")
    ax.grid(alpha=0.3)
    out.append(_save(fig, folder / "positions.png"))
    err = np.stack([np.abs(np.degrees(trace[f"agent{i}.state"][:, 6:9]
                                      - trace[f"agent{i}.attitude_ref"])) for i in range(n)])
    fig, axs = P.subplots(3, 1, figsize=(8, 6), sharex=True)
    for k, (ax, name) in enumerate(zip(axs, ("phi", "theta", "psi"), strict=True)):
        ax.plot(trace.t, err[:, :, k].max(axis=0), lw=0.8, color="C3", label="worst agent")
        ax.plot(trace.t, np.median(err[:, :, k], axis=0), lw=0.8, color="C0",
                label="median agent")
        ax.set_ylabel(f"|e_{name}| [deg]")
        ax.grid(alpha=0.3)
    axs[0].set_title(f"attitude error over {n} agents")
    axs[0].legend(fontsize=7, loc="upper right")
    axs[-1].set_xlabel("t [s]")
    out.append(_save(fig, folder / "attitude_error.png"))
    out.append(_torque_figure(P, folder, trace, summary))
    modes = np.stack([trace[f"agent{i}.mode"] for i in range(n)])
    fig, ax = P.subplots(figsize=(8, 2.5))
    for value, label in ((0, "MPC"), (1, "TUBE"), (-1, "none")):
        count = (modes == value).sum(axis=0)
        if count.any():
            ax.step(trace.t, count, where="post", label=label)
    ax.set(xlabel="t [s]", ylabel="agents", title=f"controller mode ({n} agents)")
    ax.legend(fontsize=7, ncol=3)
    ax.grid(alpha=0.3)
    out.append(_save(fig, folder / "modes.png"))
    return out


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
    # over the (K, N, k) fleet arrays at once: (N, K)
    err = np.degrees(np.max(np.abs(trace["state"][:, :, 6:9] - trace["attitude_ref"]),
                            axis=2)).T
    lines = [(err[i], f"agent {i}") for i in range(n)] if n <= MAX_AGENT_PANELS else \
        [(err.max(axis=0), "worst agent"), (np.median(err, axis=0), "median agent")]
    for e, label in lines:  # log scale: the start-up transient and the noise floor
        ax.semilogy(trace.t, np.maximum(e, 1e-6), lw=0.8, label=label)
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
    for i in range(min(n, MAX_AGENT_PANELS)):
        mx.step(trace.t, trace[f"agent{i}.mode"] + 0.04 * i, where="post", lw=0.9)
    if n > MAX_AGENT_PANELS:
        mx.set_title(f"agents 0-{MAX_AGENT_PANELS - 1} of {n}", fontsize=8)
    moded = bool(np.all(trace["mode"] >= 0))
    mx.set_yticks([0, 1] if moded else [-1, 0, 1], ["MPC", "TUBE"] if moded else
                  ["none", "MPC", "TUBE"])
    mx.set_ylim(-0.3 if moded else -1.3, 1.5)
    mx.set_xlabel("t [s]")
    mx.set_ylabel("mode")
    mx.grid(alpha=0.3)
    fig.suptitle(f"{summary['scenario']} / {summary['controller']}: {summary['status']}, "
                 f"{len(summary['switches'])} switches", fontsize=11)
    return _write(fig, path)


def run_figures(folder: Path, trace, summary: dict, info: RunInfo,
                which: str = "overview") -> list[Path]:
    """The figures of a run in ``folder``: ``overview.png`` (:func:`overview_figure`);
    with ``which = "all"`` also ``positions.png``, ``attitude_error.png`` (per agent and
    axis), ``torque_agent0.png`` (with the hard bounds) and ``modes.png``."""
    if which not in FIGURE_SETS:
        from hycosim.automaton.exceptions import ParameterError

        raise ParameterError(f"`figures` must be one of {FIGURE_SETS}; got {which!r}.")
    out = [overview_figure(folder / "overview.png", trace, summary)]
    if which == "overview":
        return out
    return out + _detailed_figures(folder, trace, summary)
