"""Figures laid out like the thesis's (Figs. 6-10).  matplotlib is imported here only (and, like numpy,
only by the functions that draw: the command line reads FORMATS and DEFAULT_DPI for its options).

Every figure of cmgsim is written by :func:`save_figure`, in the format and resolution of a
:class:`FigureFormat` (the commands' ``--format`` and ``--dpi``).

Gimbal rates and delivered torque are drawn as what the array did over each communication step
(delta sigma / delta t, delta h / delta t between two recorded rows), not as one evaluation of the law
at the row: a law that chatters near saturation alternates its output from step to step, and that
one evaluation can be large while the gimbals hardly move.  Each is drawn as its mean over a window
of a few steps (a line; the window named in the panel's legend) over the range its single-step rates
take within that window (shaded), so that a chattering stretch shows as a light band of the
step-to-step swing around the motion that remains, instead of a solid block of zigzag lines.
"""
from __future__ import annotations

import re
from dataclasses import asdict, dataclass
from pathlib import Path

#: the formats --format takes (matplotlib writes each without extra software)
FORMATS = ("png", "pdf", "svg")
#: default resolution of the raster (PNG) figures, dots per inch; 300 for print
DEFAULT_DPI = 150
#: the window of the thick (mean) rate lines: about this fraction of the run, at least WINDOW_MIN_STEPS
WINDOW_FRACTION = 1 / 200
WINDOW_MIN_STEPS = 2
#: the least y span of a panel, as a fraction of the peak of its quantity over the run (span_at_least)
MIN_SPAN = 0.2


@dataclass(frozen=True)
class FigureFormat:
    """How a figure is written: ``format`` (one of FORMATS) and ``dpi`` (raster resolution)."""

    format: str = "png"
    dpi: int = DEFAULT_DPI

    def __post_init__(self):
        if self.format not in FORMATS:
            raise ValueError(f"figure format {self.format!r}: choose one of {', '.join(FORMATS)}")
        if not (isinstance(self.dpi, int) and not isinstance(self.dpi, bool) and self.dpi > 0):
            raise ValueError(f"figure dpi {self.dpi!r}: must be a positive whole number")

    @classmethod
    def of(cls, spec) -> "FigureFormat":
        """A FigureFormat from None or True (the default), a FigureFormat, or its dict (as a run's plan
        stores it)."""
        if spec is None or spec is True:
            return cls()
        if isinstance(spec, cls):
            return spec
        return cls(**spec)

    def as_dict(self) -> dict:
        return asdict(self)

    def path(self, out: Path) -> Path:
        """out with this format's suffix (replacing a figure suffix out has, else appended)."""
        out = Path(out)
        if out.suffix.lower().lstrip(".") in FORMATS:
            return out.with_suffix("." + self.format)
        return out.parent / f"{out.name}.{self.format}"


def subplots(*args, figsize=None, **kwargs):
    """(figure, axes) as matplotlib.pyplot.subplots makes them, of a Figure outside pyplot: every figure
    of cmgsim goes to a file (Agg), and pyplot's import and figure manager cost more than a figure."""
    from matplotlib.figure import Figure
    fig = Figure(figsize=figsize)
    return fig, fig.subplots(*args, **kwargs)


def save_figure(fig, out: Path, fmt: FigureFormat | None = None) -> Path:
    """Write fig to out in ``fmt`` (default: PNG at DEFAULT_DPI; out's suffix becomes the format's),
    its folder made if missing; the path written.

    The vector formats carry no creation date, so the same figure gives the same file."""
    fmt = FigureFormat.of(fmt)
    out = fmt.path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    metadata = {"pdf": {"CreationDate": None}, "svg": {"Date": None}}.get(fmt.format)
    fig.savefig(out, dpi=fmt.dpi, format=fmt.format, metadata=metadata)
    return out


# ------------------------------------------------------------------ the envelope (thesis Fig. 6)
def envelope_figure(array, out: Path, n_dir: int = 3601, fmt: FigureFormat | None = None) -> Path:
    """Singular surfaces of the array cut by the h1-h3 plane (thesis Fig. 6).

    Directions u sweep the h1-h3 plane; for each of the 2^n sign patterns eps_i (h_i = eps_i h_w,i d_i(u),
    cmgphysics.singularity.singular_momenta) the singular momentum is one dot per direction.  A pattern and its negation give the same surface;
    surfaces are coloured by how many eps_i differ from the rest (0: the saturation surface).  The line is
    the envelope, the farthest momentum the array holds on each ray of the plane
    (cmgphysics.envelope.radial_extent): the saturation surface, except in the dimples round the gimbal
    axes that lie in the plane, where an internal surface bounds the set.
    """
    import numpy as np

    from cmgphysics import singularity as sg
    ang = np.linspace(0, 2 * np.pi, n_dir)
    dirs = np.column_stack([np.cos(ang), np.zeros_like(ang), np.sin(ang)])
    surf = sg.surfaces(array, dirs)
    fig, ax = subplots(figsize=(6.4, 6.6))
    colours = {0: "k", 1: "C0", 2: "C1", 3: "C2"}
    labelled = set()

    def opposite(pat) -> int:
        neg = sum(1 for s in pat if s < 0)
        return min(neg, len(pat) - neg)
    # internal surfaces first, the saturation envelope (all signs equal) on top
    for pat, H in sorted(surf.items(), key=lambda item: -opposite(item[0])):
        if H.size == 0:
            continue
        k = opposite(pat)
        label = None
        if k not in labelled:
            labelled.add(k)
            n = len(pat)
            label = (f"saturation surface: all eps_i equal ({n} : 0)" if k == 0 else
                     f"internal: eps_i split {n - k} : {k}")
        ax.plot(H[:, 0], H[:, 2], ".", ms=2.5 if k == 0 else 1.5, color=colours.get(k, f"C{k}"),
                alpha=1.0 if k == 0 else 0.6, label=label)
    if array.axes is not None:      # the envelope: the farthest momentum on each ray of the plane
        from cmgphysics.envelope import radial_extent
        rays = np.linspace(0, 2 * np.pi, 361)
        rho = np.array([radial_extent(array, [np.cos(a), 0.0, np.sin(a)]) for a in rays])
        ax.plot(rho * np.cos(rays), rho * np.sin(rays), "-", color="C3", lw=0.9,
                label="envelope: the farthest momentum on each ray (envelope.radial_extent)")
    ax.set_xlabel("h1 / h_w")
    ax.set_ylabel("h3 / h_w")
    ax.set_title(f"Singular momenta of the {array.name}, in the h1-h3 plane (thesis Fig. 6)\n"
                 f"each dot: h = sum_i eps_i h_w,i d_i(u), eps_i = +-1, for one of {n_dir} singular directions u "
                 "in that plane\n(d_i(u): unit i's momentum direction that is singular for u, eqs. 3.5-3.6)", fontsize=8)
    ax.set_aspect("equal")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=1, markerscale=5,
              frameon=False, title="colour: the sign pattern of the eps_i (a pattern and its negation: the same surface)",
              title_fontsize=7)
    return save_figure(fig, out, fmt)


# ------------------------------------------------------------------ time histories (Figs. 7-10)
def step_rates(t: np.ndarray, y: np.ndarray, n: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """(times, rates): (y[k+n] - y[k]) / (t[k+n] - t[k]), the mean rate over each window of n recorded
    steps, at the window's centre; n = 1 is what y did over each step."""
    import numpy as np
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    if len(t) <= n:
        return t[:0], y[:0]
    dt = (t[n:] - t[:-n])
    rates = (y[n:] - y[:-n]) / (dt[:, None] if y.ndim == 2 else dt)
    return (t[n:] + t[:-n]) / 2, rates


def rate_window(t: np.ndarray) -> int:
    """Steps in the window of the thick rate lines: about WINDOW_FRACTION of the run."""
    return max(WINDOW_MIN_STEPS, int(round((len(t) - 1) * WINDOW_FRACTION)))


def _rate_lines(ax, t, y, labels, what: str, unit: str, colours=None):
    """y's rate: the mean over the rate window (a line, labelled) and the range of its rate over the
    single steps inside that window (shaded); the legend title says which."""
    from numpy.lib.stride_tricks import sliding_window_view
    n = rate_window(t)
    _, r1 = step_rates(t, y)
    tcn, rn = step_rates(t, y, n)
    if len(tcn):
        windows = sliding_window_view(r1, n, axis=0)          # (windows, columns, n)
        lo, hi = windows.min(axis=-1), windows.max(axis=-1)
    for i, label in enumerate(labels):
        colour = colours[i] if colours else f"C{i}"
        if len(tcn):
            ax.fill_between(tcn, lo[:, i], hi[:, i], color=colour, alpha=0.2, lw=0)
        ax.plot(tcn, rn[:, i], color=colour, lw=1.3, label=label)
    ax.set_ylabel(f"{what} ({unit})")
    window = t[n] - t[0] if len(t) > n else 0.0
    return f"line: mean over {window:.3g} s ({n} steps); shaded: range over its single steps"


def legend_above(ax, handles=None, ncol: int = 2, title: str | None = None, **kwargs):
    """The legend of ax above its plotting area, where it covers none of the data; ``handles``: the
    artists to name (default: those of ax)."""
    options = dict(loc="lower left", bbox_to_anchor=(0.0, 1.01), borderaxespad=0.0, fontsize=7, ncol=ncol,
                   frameon=False, title=title, title_fontsize=7, alignment="left") | kwargs
    if handles is None:
        return ax.legend(**options)
    return ax.legend(handles, [h.get_label() for h in handles], **options)


def span_at_least(ax, scale: float):
    """Widen ax's y range to MIN_SPAN x ``scale`` (the peak of its quantity over the run) about its middle
    if it is narrower: an axis left to autoscale stretches rounding noise (1e-14 N.m) over the panel."""
    lo, hi = ax.get_ylim()
    least = MIN_SPAN * scale
    if scale > 0 and hi - lo < least:
        mid = (lo + hi) / 2
        ax.set_ylim(mid - least / 2, mid + least / 2)


def _gimbal_panels(ax_angle, ax_rate, traj):
    n = traj.sigma.shape[1]
    names = [f"σ{i + 1}" for i in range(n)]
    for i in range(n):
        ax_angle.plot(traj.t, traj.sigma[:, i], color=f"C{i}", label=names[i])
    ax_angle.set_ylabel("gimbal angle σ (rad)")
    legend_above(ax_angle, ncol=min(n, 6))
    note = _rate_lines(ax_rate, traj.t, traj.sigma, names, "gimbal rate Δσ/Δt", "rad/s")
    legend_above(ax_rate, ncol=min(n, 6), title=note)


def _torque_lines(ax, traj, axes_idx, scale: float, note_legend=True):
    """Delivered torque Δh/Δt (thin per step, thick window mean) against the request (dashed); the y
    range at least MIN_SPAN x ``scale``, the run's peak torque."""
    colours = [f"C{i}" for i in axes_idx]
    note = _rate_lines(ax, traj.t, traj.h[:, axes_idx], [f"delivered Δh{i + 1}/Δt" for i in axes_idx],
                       "torque", "N.m", colours)
    for i, c in zip(axes_idx, colours):
        ax.plot(traj.t, traj.torque_cmd[:, i], "--", color=c, lw=0.9, label=f"requested τ{i + 1}")
    legend_above(ax, ncol=min(2 * len(axes_idx), 4), title=note if note_legend else None)
    span_at_least(ax, scale)


def _peak_torque(traj) -> float:
    """The largest torque of the run on any axis, requested or delivered (over one step), N.m."""
    import numpy as np
    _, delivered = step_rates(traj.t, traj.h)
    return float(max(np.max(np.abs(traj.torque_cmd), initial=0.0), np.max(np.abs(delivered), initial=0.0)))


def _momentum_panel(ax, traj):
    """Array momentum components over |h| (a wide grey line beneath them, so that a component equal to it
    shows), and the manipulability m on a second, labelled axis."""
    import numpy as np
    ax.plot(traj.t, np.linalg.norm(traj.h, axis=1), color="0.7", lw=3.5, label="|h| (grey, beneath)", zorder=1.5)
    for i in range(traj.h.shape[1]):
        ax.plot(traj.t, traj.h[:, i], lw=1, color=f"C{i}", label=f"h{i + 1}")
    ax.set_ylabel("array momentum h (N.m.s)")
    ax2 = ax.twinx()
    ax2.plot(traj.t, traj.m, "r:", lw=1.2, label="m (right axis)")
    ax2.set_ylabel("manipulability m = sqrt(det J Jᵀ) ((N.m.s)³)", color="r")
    ax2.tick_params(axis="y", colors="r")
    ax2.set_ylim(bottom=0.0)
    legend_above(ax, ax.get_lines() + ax2.get_lines(), ncol=4)


def _mark_failures(axs, failures):
    """A vertical line on every panel at each gimbal failure, named in the first panel's legend."""
    for f in failures:
        for k, ax in enumerate(axs.flat):
            ax.axvline(f["time"], color="m", lw=1.2, ls="-.",
                       label=f"gimbal {f['gimbal']} fails, t = {f['time']:g} s" if k == 0 else None)
    if failures:
        legend_above(axs.flat[0], ncol=3)


def open_loop_figure(traj, out: Path, title: str, fmt: FigureFormat | None = None, failures=()) -> Path:
    """Gimbal angles, rates, torque and momentum (thesis Figs. 7-8)."""
    fig, axs = subplots(2, 2, figsize=(11, 8), sharex=True)
    _gimbal_panels(axs[0, 0], axs[0, 1], traj)
    _torque_lines(axs[1, 0], traj, list(range(traj.torque_cmd.shape[1])), _peak_torque(traj))
    _momentum_panel(axs[1, 1], traj)
    _mark_failures(axs, failures)
    return _finish(fig, axs, title, out, fmt)


def closed_loop_figure(traj, out: Path, title: str, fmt: FigureFormat | None = None, failures=()) -> Path:
    """Euler parameters (and the commanded target's, if any), rates, gimbal angles and rates, torque per
    axis, momentum (thesis Figs. 9-10), then the attitude error and the Lyapunov function."""
    fig, axs = subplots(5, 2, figsize=(11, 16), sharex=True)
    t = traj.t
    q = traj.extra["q"]
    for i in range(4):
        axs[0, 0].plot(t, q[:, i], color=f"C{i}", label=f"β{i}")
    target = traj.extra.get("q_target")
    if target is not None:
        for i in range(4):
            axs[0, 0].plot(t, target[:, i], ":", color=f"C{i}", lw=1.6, label=f"β{i} commanded")
    axs[0, 0].set_ylabel("Euler parameters β (1)")
    legend_above(axs[0, 0], ncol=4)
    omega = traj.extra["omega"]
    for i in range(omega.shape[1]):
        axs[0, 1].plot(t, omega[:, i], label=f"ω{i + 1}")
    axs[0, 1].set_ylabel("body rate ω (rad/s)")
    legend_above(axs[0, 1], ncol=3)
    _gimbal_panels(axs[1, 0], axs[1, 1], traj)
    peak = _peak_torque(traj)
    for k, ax in enumerate([axs[2, 0], axs[2, 1], axs[3, 0]]):
        _torque_lines(ax, traj, [k], peak, note_legend=(k == 0))
        ax.set_ylabel(f"torque, axis {k + 1} (N.m)")
    _momentum_panel(axs[3, 1], traj)
    axs[4, 0].semilogy(t, traj.extra["att_error"], color="k", lw=1.2, label="principal angle of the attitude error")
    axs[4, 0].set_ylabel("attitude error (rad)")
    legend_above(axs[4, 0], ncol=1)
    axs[4, 1].semilogy(t, traj.extra["V"], color="C4", lw=1.2, label="Lyapunov function V (eq. 6.4)")
    axs[4, 1].set_ylabel("Lyapunov function V (N.m)")
    legend_above(axs[4, 1], ncol=1)
    _mark_failures(axs, failures)
    return _finish(fig, axs, title, out, fmt)


def _finish(fig, axs, title, out, fmt):
    for ax in axs[-1]:
        ax.set_xlabel("time (s)")
    for ax in axs.flat:
        ax.grid(True, alpha=0.3)
    import textwrap
    width = int(fig.get_figwidth() * 13)        # characters of a 10-point title per inch, about
    fig.suptitle("\n".join(textwrap.fill(line, width) for line in title.split("\n")), fontsize=10)
    return save_figure(fig, out, fmt)


# ------------------------------------------------------------------ a run's figure: name and title
def _value_text(value, digits: int | None = None) -> str:
    """A parameter value as text: exactly (repr, the shortest text that reads back as the same float),
    or to ``digits`` significant digits."""
    if isinstance(value, (list, tuple)):
        return ",".join(_value_text(v, digits) for v in value)
    if not isinstance(value, float):
        return str(value)
    return repr(value).removesuffix(".0") if digits is None else f"{value:.{digits}g}"


def _law_of(parameters: dict, models: dict):
    """(steering instance, its Law) from the parameters a run applied; (None, None) without a SteeringLaw."""
    from cmgphysics.steering import resolve_law
    from .reference import roles
    st = roles(models).get("steering")
    if st is None or f"{st}.law" not in parameters:
        return None, None
    return st, resolve_law(int(parameters[f"{st}.law"]))


def figure_stem(stem: str, parameters: dict, models: dict, overrides=()) -> str:
    """The file name (without suffix) of a run's figure: the scenario, the law applied, then every
    --set other than the law's, so that runs of one scenario with other settings never share a name."""
    st, law = _law_of(parameters, models)
    parts = [stem] + ([law.name] if law else [])
    parts += [f"{key}={_value_text(value)}" for key, value in overrides if key != f"{st}.law"]
    return re.sub(r"[^A-Za-z0-9._=,+-]", "-", "_".join(parts))


#: between a parameter's name and its value in a title: no-break spaces, so that a title wraps between
#: two parameters, never inside one
EQUALS = "\u00a0=\u00a0"


def figure_title(stem: str, parameters: dict, models: dict, overrides=(), how: str = "") -> str:
    """Two lines: the scenario, the array, the law with the parameters it reads
    (cmgphysics.steering.PARAMETERS); how it was computed and the --set given."""
    from cmgphysics.steering import PARAMETERS
    from .reference import roles
    from .results import geometry_of
    st, law = _law_of(parameters, models)
    first = stem
    cmg = roles(models).get("cmg")
    if cmg is not None:
        first += f": the {geometry_of(models[cmg]).name}"
    if law is not None:
        own = []
        for par in PARAMETERS:
            if law.name not in par.laws:
                continue
            values = [float(v) for k, v in parameters.items()
                      if k == f"{st}.{par.name}" or k.startswith(f"{st}.{par.name}[")]
            if values:
                own.append(f"{par.name}{EQUALS}{_value_text(values if par.per_gimbal else values[0], 4)}")
        first += (", " if cmg is not None else ": ") + f"law {law.code} {law.name}" + (f" ({', '.join(own)})" if own else "")
    second = how + ("; " if how and overrides else "") + " ".join(f"--set\u00a0{k}={_value_text(v)}" for k, v in overrides)
    return first + ("\n" + second if second else "")


def trajectory_from_result(result):
    """The co-simulation result as a cmgphysics Trajectory (for the same figures as the reference)."""
    from cmgphysics.simulate import Trajectory
    from .reference import roles
    from .results import column
    import numpy as np
    r = roles(result.summary["fmus"])
    c, st = r.get("cmg"), r.get("steering")
    if c is None or st is None:
        return None
    get = lambda name: column(result.columns, result.data, name)  # noqa: E731
    tr = Trajectory(result.data[:, 0], get(f"{c}.gimbal_angle"), get(f"{c}.gimbal_rate"),
                    get(f"{st}.torque_cmd"), get(f"{c}.torque"), get(f"{c}.h"), get(f"{st}.m"),
                    get(f"{st}.det_Je"))
    sc = r.get("spacecraft")
    if sc is not None:
        tr.extra = {"q": get(f"{sc}.q"), "omega": get(f"{sc}.omega"), "V": get(f"{sc}.V"),
                    "att_error": get(f"{sc}.att_error")}
        if f"{sc}.q_target_cmd[1]" in result.columns:
            target = get(f"{sc}.q_target_cmd")
            if np.any(target != 0):         # driven: the target the spacecraft was commanded to follow
                tr.extra["q_target"] = target
    return tr


def scenario_figures(result, stem: str, overrides=(), fmt: FigureFormat | None = None,
                     how: str | None = None) -> list[Path]:
    """The thesis-style figure of a run (Figs. 7-8 open loop, 9-10 closed loop), named by
    :func:`figure_stem`, titled by :func:`figure_title`, gimbal failures marked."""
    tr = trajectory_from_result(result)
    if tr is None:
        return []
    s = result.summary
    if how is None:
        how = f"co-simulation, {s.get('master')}, step {s.get('step')} s"
    params, models = s.get("parameters", {}), s["fmus"]
    out = result.out_dir / (figure_stem(stem, params, models, overrides) + ".png")
    title = figure_title(stem, params, models, overrides, how)
    draw = closed_loop_figure if tr.extra else open_loop_figure
    return [draw(tr, out, title, fmt, failures=s.get("failures", []))]
