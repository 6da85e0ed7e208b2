"""``hycosim animate``: a 3-D animation of a run's formation, coloured by controller mode.

Reads a run directory written by ``hycosim run`` (``trace.npz``, ``summary.json``)
and draws, frame by frame: each quadrotor as its two arms and its thrust axis,
rotated by its attitude (phi, theta, psi; the plant's Z-Y-X Euler angles) and
coloured by its controller mode (MPC, TUBE, lost control, or grey when the
controller has no modes); a trail of its recent path, coloured by the mode it
was in; its formation slot (reference + offset); the graph's edges (recomputed
from the positions when the scenario has a sensing range, so they appear and
disappear); the leader's reference path and current point; the time stamp, the
number of agents per mode, and the switch events as they happen.

Lost control is read from ``summary.json`` when it has the key ``control``: a
list with one dict per agent whose ``lost_at_s`` is the time (s) at which that
agent lost control, or null when it kept control. From ``lost_at_s`` on the
agent is drawn in the lost colour whatever its mode. Without the key (or with an
empty list, as a run interrupted before it started writes) no agent is drawn as
lost.

GIF goes through matplotlib's Pillow writer (no dependency beyond matplotlib);
MP4 needs ffmpeg on the PATH.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from hycosim.automaton.exceptions import ParameterError

if TYPE_CHECKING:
    from hycosim.components.formation.graph import Topology

    from .scenario import Scenario

__all__ = [
    "LOST",
    "MAX_FRAMES",
    "MODE_COLOURS",
    "Rendered",
    "RunView",
    "animate_run",
    "edges_at",
    "load_run",
    "register",
]

#: The colour of each drawn status: controller mode index (-1 = no modes) or LOST.
LOST = 2
MODE_COLOURS = {-1: "#7f7f7f", 0: "#1f77b4", 1: "#d62728", LOST: "#9467bd"}
_LABELS = {-1: "no modes", 0: "MPC", 1: "TUBE", LOST: "lost control"}


def register(sub) -> None:
    p = sub.add_parser("animate", help="3-D animation of a run",
                       description=__doc__.splitlines()[0].replace("``", ""))
    p.add_argument("run_dir", help="a folder written by `hycosim run`")
    p.add_argument("--out", default=None, help="FILE.gif or FILE.mp4 (default: "
                   "RUN_DIR/animation.gif)")
    p.add_argument("--fps", type=int, default=15, help="frames per second (default 15)")
    p.add_argument("--speed", type=float, default=1.0,
                   help="simulated seconds per second of animation (default 1)")
    p.add_argument("--max-frames", type=int, default=None, metavar="N",
                   help=f"refuse to render more than N frames (default {MAX_FRAMES}); the "
                        f"refusal gives the estimate")
    p.add_argument("--scenario", default=None,
                   help="the run's scenario, for a run folder without scenario.toml (older "
                        "versions); a run folder's own scenario.toml is used otherwise, and "
                        "a --scenario that differs from it is refused")
    p.add_argument("--scenario-override", action="store_true",
                   help="draw with --scenario even where it differs from the run's own "
                        "scenario.toml (with a warning)")
    p.set_defaults(func=_cli)


def _cli(args) -> int:
    import sys
    import warnings

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", UserWarning)
        r = animate_run(args.run_dir, args.out, fps=args.fps, speed=args.speed,
                        scenario=args.scenario, scenario_override=args.scenario_override,
                        max_frames=MAX_FRAMES if args.max_frames is None else args.max_frames)
    for w in caught:
        print(f"hycosim animate: warning: {w.message}", file=sys.stderr)
    print(f"{r.frames} frames ({r.frame_times[-1]:.2f} s of flight) in {r.seconds:.1f} s; "
          f"written to {r.path}")
    return 0


@dataclass
class RunView:
    """What the animation draws, taken from a run directory and its scenario."""

    title: str
    t: np.ndarray            #: (K,) sample times
    reference: np.ndarray    #: (K, 3) leader reference position
    pos: np.ndarray          #: (N, K, 3) positions
    ang: np.ndarray          #: (N, K, 3) phi, theta, psi
    status: np.ndarray       #: (N, K) mode index, -1 without modes, LOST after control is lost
    switches: list[dict]     #: summary.json's switch events (agent, t, from, to)
    offsets: np.ndarray      #: (N, 3) formation offsets
    topology: Topology       #: the scenario's graph
    sensing_range: float     #: m, 0 = unlimited
    arm: float               #: arm length, m

    @property
    def n(self) -> int:
        return self.pos.shape[0]


@dataclass
class Rendered:
    """A written animation: where, how many frames, at which flight times, how long the
    rendering took (s), and where each agent's centre lands in each frame (pixels, origin
    top-left)."""

    path: Path
    frames: int
    frame_times: np.ndarray
    seconds: float
    pixels: np.ndarray = field(repr=False)  #: (frames, N, 2) column, row


def _lost_times(summary: dict, n: int) -> np.ndarray:
    """Per agent the time control was lost (inf when it never was); see the module doc."""
    ctl = summary.get("control") or []
    out = np.full(n, np.inf)
    if not ctl:
        return out
    if not isinstance(ctl, list) or len(ctl) != n or not all(
            isinstance(e, dict) and "lost_at_s" in e for e in ctl):
        raise ParameterError(f"summary.json key `control` must be a list of {n} dicts with "
                             f"`lost_at_s`; got {ctl!r}.")
    for i, e in enumerate(ctl):
        if e["lost_at_s"] is not None:
            out[i] = float(e["lost_at_s"])
    return out


def load_run(run_dir: str | Path, scenario: str | Path | Scenario | None = None, *,
             scenario_override: bool = False) -> RunView:
    """Read ``trace.npz`` and ``summary.json`` of ``run_dir``, and the scenario (offsets,
    topology, sensing range): the run folder's own ``scenario.toml``; without one (a
    folder of an older version) ``scenario`` if given (a name, file or loaded dict), else
    the built-in scenario the summary names.

    Raises
    ------
    ParameterError
        A ``scenario`` that differs from the folder's ``scenario.toml`` (it would draw
        slots and edges that are not the run's), unless ``scenario_override``, which
        draws with ``scenario`` and warns (:class:`UserWarning`).
    """
    import json

    from hycosim.automaton import Trace
    from hycosim.components.formation.graph import build_topology

    from .scenario import Scenario, builtin_scenarios, load_scenario, plain

    run_dir = Path(run_dir)
    files = [run_dir / "trace.npz", run_dir / "summary.json"]
    missing = [f.name for f in files if not f.is_file()]
    if missing:
        raise ParameterError(f"`run_dir` {str(run_dir)!r} must hold a run written by `hycosim "
                             f"run`; missing {', '.join(missing)}.")
    tr = Trace.load_npz(files[0])
    try:
        summary = json.loads(files[1].read_text(encoding="utf-8"))
        if not isinstance(summary, dict):
            raise ValueError("not a JSON object")
    except (ValueError, UnicodeDecodeError) as exc:  # cut short, or not hycosim's
        raise ParameterError(f"`run_dir` {str(run_dir)!r}: its summary.json is not a run's "
                             f"summary ({exc}); run the scenario again.") from None
    own = run_dir / "scenario.toml"
    if own.is_file():
        sc_run = load_scenario(own)
        if scenario is None:
            scenario = sc_run
        else:
            sc_arg = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
            diff = _differences(plain(sc_run), plain(sc_arg))
            if diff and not scenario_override:
                raise ParameterError(
                    f"`scenario` {_name(scenario)} differs from the run's own {str(own)!r} in "
                    f"{', '.join(diff[:5])}{', ...' if len(diff) > 5 else ''}; drop "
                    f"--scenario (the run folder has its scenario), or add "
                    f"--scenario-override to draw with it anyway.")
            if diff:
                import warnings

                warnings.warn(f"drawing with `scenario` {_name(scenario)}, which differs from "
                              f"the run's own scenario.toml in {', '.join(diff[:5])}",
                              UserWarning, stacklevel=2)
            scenario = sc_arg
    if scenario is None:
        if summary["scenario"] not in builtin_scenarios():
            raise ParameterError(f"the run's scenario {summary['scenario']!r} is not a built-in "
                                 f"one; pass its file with --scenario.")
        scenario = summary["scenario"]
    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    f = sc.formation
    n = int(summary.get("agents", f.agents))
    if f.agents != n:
        raise ParameterError(f"`scenario` has {f.agents} agents but the run has {n}.")
    x = np.array([tr[f"agent{i}.state"] for i in range(n)])
    mode = np.array([tr[f"agent{i}.mode"] for i in range(n)]).astype(int)
    lost = _lost_times(summary, n)
    status = np.where(tr.t[None, :] >= lost[:, None], LOST, mode)
    title = f"{summary['scenario']} / {summary.get('controller', sc.controller.kind)}"
    if summary.get("status", "ok") != "ok":  # a partial or lost run says so on every frame
        title += f" ({summary['status']})"
    return RunView(title, tr.t,
                   tr["reference"][:, :3], x[:, :, :3], x[:, :, 6:9], status,
                   summary.get("switches", []), np.array(f.offsets, dtype=float),
                   build_topology(f.topology, n, f.leaders, f.pinning),
                   float(f.sensing_range), float(sc.plant.l))


def _name(scenario) -> str:
    from .scenario import Scenario

    return repr(scenario.source or scenario.name) if isinstance(scenario, Scenario) \
        else repr(str(scenario))


def _differences(a: dict, b: dict, where: str = "") -> list[str]:
    """The scenario keys (dotted) whose values differ between ``a`` and ``b``."""
    out = []
    for k in sorted(set(a) | set(b)):
        if k in ("source", "name") and not where:
            continue
        full = f"{where}.{k}" if where else k
        va, vb = a.get(k), b.get(k)
        if isinstance(va, dict) and isinstance(vb, dict):
            out += _differences(va, vb, full)
        elif va != vb:
            out.append(f"`{full}`")
    return out


def edges_at(v: RunView, positions: np.ndarray) -> list[tuple[int, int]]:
    """The graph's edges (i < j) at agent ``positions`` (N, 3): the scenario's topology,
    restricted to the sensing range when it has one."""
    from hycosim.components.formation.graph import sensing_topology

    topo = v.topology if v.sensing_range <= 0 else sensing_topology(v.topology, positions,
                                                                    v.sensing_range)
    return sorted({(min(i, j), max(i, j)) for i, j in topo.edge_set()})


def _rotations(ang: np.ndarray) -> np.ndarray:
    """R = Rz(psi) Ry(theta) Rx(phi) for angles (..., 3): the body-to-world rotation of the
    plant (its thrust direction is R's third column)."""
    c, s = np.cos(ang), np.sin(ang)
    cph, cth, cps = c[..., 0], c[..., 1], c[..., 2]
    sph, sth, sps = s[..., 0], s[..., 1], s[..., 2]
    R = np.empty(ang.shape[:-1] + (3, 3))
    R[..., 0, 0], R[..., 0, 1], R[..., 0, 2] = cps * cth, cps * sth * sph - sps * cph, \
        cps * sth * cph + sps * sph
    R[..., 1, 0], R[..., 1, 1], R[..., 1, 2] = sps * cth, sps * sth * sph + cps * cph, \
        sps * sth * cph - cps * sph
    R[..., 2, 0], R[..., 2, 1], R[..., 2, 2] = -sth, cth * sph, cth * cph
    return R


class _Scene:
    """The figure and its artists; :meth:`draw` updates them to one sample index."""

    def __init__(self, v: RunView, size: tuple[float, float], dpi: int, trail_s: float):
        from matplotlib.colors import to_rgb
        from matplotlib.lines import Line2D
        from mpl_toolkits.mplot3d.art3d import Line3DCollection

        from .figures import plt

        P = plt()
        self.v = v
        n = v.n
        crowd = n > 12  # thinner lines, smaller markers
        self.fig = P.figure(figsize=size, dpi=dpi)
        ax = self.ax = self.fig.add_axes((0.0, -0.03, 1.0, 0.96), projection="3d")
        slots_all = v.reference[None] + v.offsets[:, None]
        pts = np.concatenate([v.pos.reshape(-1, 3), slots_all.reshape(-1, 3)])
        lo, hi = np.nanmin(pts, axis=0), np.nanmax(pts, axis=0)  # a failed run ends in NaN
        span = hi - lo
        # Bodies (two arms and half an arm of thrust axis, in body coordinates) enlarged to
        # 4 % of the scene where that stays within a third of the closest slot spacing: a
        # true-size 0.25 m arm is a few pixels in a 10 m scene.
        d = np.linalg.norm(v.offsets[:, None] - v.offsets[None], axis=-1)
        d_min = np.min(d[d > 0]) if n > 1 else np.inf
        a = max(v.arm, min(0.04 * max(span), d_min / 3))
        self.body_pts = np.array([[a, 0, 0], [-a, 0, 0], [0, a, 0], [0, -a, 0], [0, 0, 0],
                                  [0, 0, 0.6 * a]])
        lo, hi = lo - 1.5 * a, hi + 1.5 * a
        lo[2], hi[2] = min(lo[2], 0.0), max(hi[2], lo[2] + 1.0)
        span = hi - lo
        ax.set(xlim=(lo[0], hi[0]), ylim=(lo[1], hi[1]), zlim=(lo[2], hi[2]),
               xlabel="x [m]", ylabel="y [m]", zlabel="z [m]")
        # Equal scale in x and y; z stretched to at least a quarter of the width so the
        # altitude stays readable.
        ax.set_box_aspect((span[0], span[1], max(span[2], 0.25 * max(span[:2]))), zoom=1.15)
        ax.view_init(elev=35, azim=-60)
        ax.tick_params(labelsize=7)
        r = v.reference
        ref_path, = ax.plot(r[:, 0], r[:, 1], r[:, 2], "k--", lw=0.6, alpha=0.5)
        self.ref_pt, = ax.plot([], [], [], "kx", ms=6, mew=1.2, zorder=10)  # over the leader
        self.slots, = ax.plot([], [], [], "o", mfc="none", mec="0.35", ms=3 if crowd else 7,
                              mew=0.8)
        self.edges = Line3DCollection([], colors="0.45", lw=0.3 if crowd else 0.9, alpha=0.7)
        self.trails = Line3DCollection([], lw=0.5 if crowd else 1.1)
        self.bodies = Line3DCollection([], lw=1.2 if crowd else 2.2)
        self.flash, = ax.plot([], [], [], "o", mfc="none", mec="k", ms=9 if crowd else 16,
                              mew=0.8)
        for c in (self.edges, self.trails, self.bodies):
            ax.add_collection3d(c, autolim=False)
        self.stamp = self.fig.text(0.02, 0.955, "", fontsize=10, family="monospace",
                                   va="center")
        scale = f"; bodies drawn {a / v.arm:.1f}x" if a > v.arm * 1.05 else ""
        title = self.fig.text(0.02, 0.978, f"{v.title}{scale}", fontsize=9, va="center",
                              color="0.3")
        self.events = self.fig.text(0.02, 0.93, "", fontsize=7, family="monospace",
                                    va="top")
        present = sorted(set(np.unique(v.status).tolist()))
        handles = [Line2D([], [], color=MODE_COLOURS[m], lw=2.2, label=_LABELS[m])
                   for m in present]
        handles += [Line2D([], [], ls="none", marker="o", mfc="none", mec="0.35", label="slot"),
                    Line2D([], [], color="0.45", lw=0.9, label="graph edge"),
                    Line2D([], [], color="k", ls="--", marker="x", lw=0.6, label="reference")]
        legend = self.fig.legend(handles=handles, loc="upper right", fontsize=7, ncol=2,
                                 frameon=False)
        # What does not move (panes, ticks, labels, legend, the reference path) is drawn
        # once into an image behind the axes: redrawing the tick labels every frame took
        # most of the render time.
        self.fig.canvas.draw()
        bg = np.asarray(self.fig.canvas.buffer_rgba()).copy()
        for art in (legend, title, ref_path):
            art.set_visible(False)
        ax.set_axis_off()
        ax.patch.set_visible(False)
        self.fig.figimage(bg, zorder=-1)
        self.background = bg
        self.rgb = {m: np.array(to_rgb(c)) for m, c in MODE_COLOURS.items()}
        dt = float(np.median(np.diff(v.t))) if len(v.t) > 1 else 1.0
        self.trail_n = max(2, round(trail_s / dt))  # samples
        self.trail_stride = max(1, self.trail_n // (25 if crowd else 60))
        self.sw_t = np.array([sw["t"] for sw in v.switches])

    def draw(self, k: int) -> None:
        v = self.v
        t = v.t[k]
        p, st = v.pos[:, k], v.status[:, k]
        self.ref_pt.set_data_3d([v.reference[k, 0]], [v.reference[k, 1]], [v.reference[k, 2]])
        s = v.reference[k] + v.offsets
        self.slots.set_data_3d(s[:, 0], s[:, 1], s[:, 2])
        self.edges.set_segments([(p[i], p[j]) for i, j in edges_at(v, p)])
        # Arms and thrust axis, rotated and placed; one colour per agent.
        w = np.einsum("nab,pb->npa", _rotations(v.ang[:, k]), self.body_pts) + p[:, None]
        self.bodies.set_segments(w.reshape(-1, 2, 3))
        self.bodies.set_color(np.repeat([self.rgb[m] for m in st], 3, axis=0))
        # Trails: the recent path, each segment in the colour of the mode it was flown in,
        # fading with age.
        k0 = max(0, k - self.trail_n)
        idx = np.unique(np.r_[np.arange(k0, k + 1, self.trail_stride), k])
        if len(idx) > 1:
            seg = np.stack([v.pos[:, idx[:-1]], v.pos[:, idx[1:]]], axis=2).reshape(-1, 2, 3)
            col = np.array([self.rgb[m] for m in v.status[:, idx[1:]].ravel()])
            age = (k - idx[1:]) / max(1, self.trail_n)
            alpha = np.tile(0.15 + 0.7 * (1 - age), v.n)
            self.trails.set_segments(seg)
            self.trails.set_color(np.column_stack([col, alpha]))
        else:
            self.trails.set_segments([])
        # Switch events: a ring round the agents that switched in the last 0.4 s, and the
        # latest events as text (summary.json lists the switches in time order).
        done = int(np.searchsorted(self.sw_t, t, side="right"))
        ring = sorted({sw["agent"] for sw in
                       v.switches[int(np.searchsorted(self.sw_t, t - 0.4, side="right")):done]})
        self.flash.set_data_3d(p[ring, 0], p[ring, 1], p[ring, 2])
        counts = "  ".join(f"{_LABELS[m]} {int(np.sum(st == m))}"
                           for m in sorted(set(st.tolist())))
        self.stamp.set_text(f"t = {t:6.2f} s   {counts}")
        last = v.switches[int(np.searchsorted(self.sw_t, t - 1.5, side="right")):done]
        lines = [f"{sw['t']:6.2f} s  agent {sw['agent']:>2}  {sw['from']} -> {sw['to']}"
                 for sw in last[-4:]]
        if len(last) > 4:
            lines.insert(0, f"(+{len(last) - 4} more switches in the last 1.5 s)")
        self.events.set_text(f"switches so far: {done}\n" + "\n".join(lines))

    def agent_pixels(self, k: int) -> np.ndarray:
        """(N, 2) image column, row of each agent's centre in the last drawn frame."""
        from mpl_toolkits.mplot3d import proj3d

        p = self.v.pos[:, k]
        xs, ys, _ = proj3d.proj_transform(p[:, 0], p[:, 1], p[:, 2], self.ax.get_proj())
        d = self.ax.transData.transform(np.column_stack([xs, ys]))
        h = self.fig.bbox.height
        return np.column_stack([d[:, 0], h - d[:, 1]])


def _palette(background: np.ndarray):
    """One GIF palette for every frame: the static background's colours (median cut to
    200) and each drawn colour blended with white at 8 levels (trails fade), so that an
    agent keeps its exact mode colour through quantisation."""
    from matplotlib.colors import to_rgb
    from PIL import Image

    pal = (Image.fromarray(background[..., :3]).quantize(200).getpalette() or [])[:600]
    for c in [*MODE_COLOURS.values(), "k", "0.45", "0.35"]:
        for a in np.linspace(0.125, 1.0, 8):
            pal += [round(255 * (1 - a + a * x)) for x in to_rgb(c)]
    img = Image.new("P", (1, 1))
    img.putpalette(pal[:768] + [255] * (768 - len(pal[:768])))
    return img


def _gif_writer(fps: int, palette):
    """matplotlib's Pillow writer, each frame mapped onto ``palette`` as it is grabbed:
    Pillow's GIF encoder would otherwise run a median cut per frame, a third of the
    render time."""
    from matplotlib import animation
    from PIL import Image

    class Writer(animation.PillowWriter):
        # PillowWriter keeps its frames in ``_frames`` (matplotlib >= 3.1); the tests read
        # the GIF back, so a change there fails them rather than the picture.
        def grab_frame(self, **savefig_kwargs):
            super().grab_frame(**savefig_kwargs)
            self._frames[-1] = self._frames[-1].convert("RGB").quantize(
                palette=palette, dither=Image.Dither.NONE)

    return Writer(fps=fps)


#: The most frames an animation renders unless asked for more (``--max-frames``): a GIF
#: keeps every frame in memory until it is written (a quarter of a megabyte each at the
#: default size), and each costs tens of milliseconds to draw.
MAX_FRAMES = 5000


def _frame_count(t0: float, t1: float, fps: int, speed: float) -> int:
    return int(np.floor((t1 - t0) * fps / speed + 1e-9)) + 1


def _frame_times(t0: float, t1: float, fps: int, speed: float) -> np.ndarray:
    """Flight times shown by the frames: every ``speed / fps`` seconds from ``t0``."""
    return t0 + np.arange(_frame_count(t0, t1, fps, speed)) * speed / fps


def _check_frames(frames: int, limit: int, span: float, fps: int, speed: float,
                  size: tuple[float, float], dpi: int, gif: bool) -> None:
    """Refuse, before anything is drawn, more than ``limit`` frames, with the estimate."""
    if frames <= limit:
        return
    px = round(size[0] * dpi) * round(size[1] * dpi)
    memory = f", about {frames * px / 2**30:.3g} GiB of GIF frames in memory" if gif else ""
    fit = span * fps / max(limit - 1, 1)
    raise ParameterError(f"`speed` = {speed:g} at `fps` = {fps} means {frames:.4g} frames for "
                         f"{span:g} s of flight{memory}; the limit is {limit} frames: a "
                         f"`--speed` of at least {fit:.3g}, a lower `--fps`, or a larger "
                         f"`--max-frames`.")


def animate_run(run_dir: str | Path, out: str | Path | None = None, *, fps: int = 15,
                speed: float = 1.0, scenario: str | Path | Scenario | None = None,
                scenario_override: bool = False, show_progress: bool = True,
                size: tuple[float, float] = (7.0, 5.6), dpi: int = 80,
                trail_s: float = 3.0, max_frames: int = MAX_FRAMES) -> Rendered:
    """Render the run in ``run_dir`` to ``out`` (.gif, or .mp4 with ffmpeg).

    Parameters
    ----------
    run_dir : folder written by ``hycosim run``
    out : output file; default ``run_dir / "animation.gif"``
    fps : frames per second of the animation
    speed : simulated seconds per second of animation
    scenario, scenario_override : the run's scenario (name, file or loaded dict) for a
        folder without ``scenario.toml``; see :func:`load_run`
    size, dpi : figure size (inches) and resolution
    trail_s : length of the trails, s of flight
    show_progress : a progress bar on stderr (:mod:`automaton.progress`: a bar on a
        terminal, a line every 10 s and at the end elsewhere)
    max_frames : more frames than this are refused before anything is drawn
        (``ParameterError`` with the estimate)

    Returns
    -------
    Rendered
    """
    from hycosim.automaton.atomic import atomic_path
    from hycosim.automaton.exceptions import HycosimError
    from hycosim.automaton.progress import progress
    from hycosim.automaton.validate import positive_float, positive_int

    from .figures import plt

    fps = positive_int("fps", fps)
    speed = positive_float("speed", speed)
    max_frames = positive_int("max_frames", max_frames)
    out = Path(run_dir) / "animation.gif" if out is None else Path(out)
    suffix = out.suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise ParameterError(f"`out` must end in .gif or .mp4; got {str(out)!r}.")
    import matplotlib
    from matplotlib import animation

    if suffix == ".mp4" and not animation.writers.is_available("ffmpeg"):
        raise HycosimError("writing .mp4 needs ffmpeg, which is not on the PATH; install it "
                           "(e.g. apt-get install ffmpeg) or write a .gif.")
    v = load_run(run_dir, scenario, scenario_override=scenario_override)
    t0, t1 = float(v.t[0]), float(v.t[-1])
    _check_frames(_frame_count(t0, t1, fps, speed), max_frames, t1 - t0, fps, speed, size,
                  dpi, suffix == ".gif")
    wall = time.perf_counter()
    times = _frame_times(t0, t1, fps, speed)
    ks = np.clip(np.searchsorted(v.t, times + 1e-9, side="right") - 1, 0, len(v.t) - 1)
    out.parent.mkdir(parents=True, exist_ok=True)
    pixels = np.empty((len(ks), v.n, 2))
    # Unhinted glyphs: the text drawn every frame costs a third as much, and looks the same
    # at this size.
    with matplotlib.rc_context({"text.hinting": "no_hinting"}):
        scene = _Scene(v, size, dpi, trail_s)
        writer = _gif_writer(fps, _palette(scene.background)) if suffix == ".gif" else \
            animation.FFMpegWriter(fps=fps, codec="libx264", extra_args=["-pix_fmt", "yuv420p"])
        # A temporary name, renamed when the last frame is in: an interrupted render
        # leaves the previous file as it was.
        try:
            with atomic_path(out) as tmp, writer.saving(scene.fig, str(tmp), dpi), \
                    progress(len(ks), "animate", "frame", enabled=show_progress) as bar:
                try:
                    for f, k in enumerate(ks):
                        scene.draw(int(k))
                        writer.grab_frame()
                        pixels[f] = scene.agent_pixels(int(k))
                        bar.update()
                except BaseException:
                    bar.enabled = False  # interrupted or failed: the error's line alone
                    raise
        finally:
            plt().close(scene.fig)
    return Rendered(out, len(ks), v.t[ks], time.perf_counter() - wall, pixels)
