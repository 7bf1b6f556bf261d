"""Figures of orbits: Poincare-section points (`plot_section`), phase portraits of a
trajectory (`plot_phase_portrait`) and the branch of cycles with its special points
(`plot_cycle_branch`)."""

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from ._stationary import _STATE_LABELS


_SECTION_LABELS = (
    "$x_1 = y$ [m]",
    r"$x_2 = \dot y$ [m/s]",
    r"$x_3 = \psi$ [rad]",
    r"$x_4 = \dot\psi$ [rad/s]",
)


def plot_section(
    points, *, x: int = 0, y: int = 2, fig: Figure | None = None, **kwargs
) -> Figure:
    r"""Poincare-section points, $x_1$ against $x_3$ by default (the paper's Figs.
    8, 10, 11). `points` has shape `(..., 4)`; NaN rows are skipped.

    **Arguments:**

    - `points`: section states, shape `(..., 4)` (e.g. `Section.points`, batched or
        not: all lanes are drawn together).
    - `x`, `y`: the indices of the components on the horizontal and vertical axes
        (default $y$ and $\psi$).
    - `fig`: an empty `matplotlib.figure.Figure` to draw into (default: a new one).
    - `**kwargs`: passed to `Axes.scatter` (default marker size `s=3`).

    **Returns:** the figure.

    **Example:**

    ```python
    from jaxwheel.plot import plot_section
    sec = jw.poincare(jw.WheelsetParams(speed=60.0), [0.01, 0, 0, 0],
                      transient=100.0, n_points=200)
    plot_section(sec.points, y=3, color="C1").savefig("section.png")  # y, psidot
    ```
    """
    if fig is None:
        fig = Figure(figsize=(5.0, 4.5), layout="constrained")
    ax = fig.subplots()
    pts = np.asarray(points).reshape(-1, 4)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    kwargs.setdefault("s", 3)
    ax.scatter(pts[:, x], pts[:, y], **kwargs)
    ax.set_xlabel(_SECTION_LABELS[x])
    ax.set_ylabel(_SECTION_LABELS[y])
    ax.grid(alpha=0.3)
    return fig


def plot_phase_portrait(trajectory, *, fig: Figure | None = None, **kwargs) -> Figure:
    r"""Phase portraits of a [`jaxwheel.Trajectory`][] saved at times `ts`: $y$
    against $\dot y$ and $\psi$ against $\dot\psi$ (the paper's Figs. 5, 6, 13).

    **Arguments:**

    - `trajectory`: a [`jaxwheel.Trajectory`][] with save times (`ts` given to
        [`jaxwheel.simulate`][]); a batched one draws one curve per lane.
    - `fig`: an empty `matplotlib.figure.Figure` to draw into (default: a new one).
    - `**kwargs`: passed to `Axes.plot` (default line width `lw=0.6`).

    **Returns:** the figure, with its two panels.

    **Example:**

    ```python
    from jaxwheel.plot import plot_phase_portrait
    traj = jw.simulate(jw.WheelsetParams(speed=50.0), [0.01, 0, 0, 0], 5.0,
                       ts=jnp.linspace(0.0, 5.0, 501))
    plot_phase_portrait(traj, color="k").savefig("phase.png")
    ```
    """
    if fig is None:
        fig = Figure(figsize=(10.0, 4.5), layout="constrained")
    axes = fig.subplots(1, 2)
    ys = np.asarray(trajectory.ys)
    ys = ys.reshape((-1,) + ys.shape[-2:])
    kwargs.setdefault("lw", 0.6)
    for lane in ys:
        axes[0].plot(lane[:, 0], lane[:, 1], **kwargs)
        axes[1].plot(lane[:, 2], lane[:, 3], **kwargs)
    for ax, (i, j) in zip(axes, ((0, 1), (2, 3))):
        ax.set_xlabel(_STATE_LABELS[i])
        ax.set_ylabel(_STATE_LABELS[j])
        ax.grid(alpha=0.3)
    return fig


# readable names of the cycle bifurcations (`bifurcation_name` gives identifiers)
_CYCLE_LABELS = {
    "fold": "fold",
    "period_doubling": "period-doubling",
    "neimark_sacker": "Neimark-Sacker",
    "symmetry_breaking": "symmetry-breaking",
    "crossing_sliding": "crossing-sliding",
}


def _smooth(v, y, stable, per_segment: int = 12):
    """A centripetal Catmull-Rom curve through the points $(v_i, y_i)$ (no loops or
    cusps between close points), each segment at `per_segment` samples, distances
    measured in units of each coordinate's range; with each sample's stability (a
    segment is stable when both its ends are)."""
    v, y, stable = np.asarray(v, float), np.asarray(y, float), np.asarray(stable)
    span = np.array([np.ptp(v) or 1.0, np.ptp(y) or 1.0])
    p = np.stack([v, y], axis=1) / span
    # a special point may coincide with a branch point: one of them is enough
    keep = np.concatenate([[True], np.any(np.diff(p, axis=0) != 0, axis=1)])
    p, stable = p[keep], stable[keep]
    if len(p) < 3:
        return p[:, 0] * span[0], p[:, 1] * span[1], stable
    ends = stable[1:] & stable[:-1]
    p = np.concatenate([2 * p[:1] - p[1:2], p, 2 * p[-1:] - p[-2:-1]])
    out, flags = [p[1:2]], [stable[:1]]
    for i in range(1, len(p) - 2):
        p0, p1, p2, p3 = p[i - 1], p[i], p[i + 1], p[i + 2]
        t0 = 0.0
        t1 = t0 + max(np.linalg.norm(p1 - p0), 1e-12) ** 0.5
        t2 = t1 + max(np.linalg.norm(p2 - p1), 1e-12) ** 0.5
        t3 = t2 + max(np.linalg.norm(p3 - p2), 1e-12) ** 0.5
        t = np.linspace(t1, t2, per_segment + 1)[1:, None]
        a1 = (t1 - t) / (t1 - t0) * p0 + (t - t0) / (t1 - t0) * p1
        a2 = (t2 - t) / (t2 - t1) * p1 + (t - t1) / (t2 - t1) * p2
        a3 = (t3 - t) / (t3 - t2) * p2 + (t - t2) / (t3 - t2) * p3
        b1 = (t2 - t) / (t2 - t0) * a1 + (t - t0) / (t2 - t0) * a2
        b2 = (t3 - t) / (t3 - t1) * a2 + (t - t1) / (t3 - t1) * a3
        out.append((t2 - t) / (t2 - t1) * b1 + (t - t1) / (t2 - t1) * b2)
        flags.append(np.full(per_segment, ends[i - 1]))
    curve = np.concatenate(out) * span
    return curve[:, 0], curve[:, 1], np.concatenate(flags)


def plot_cycle_branch(branch, ax: Axes | None = None) -> Figure:
    r"""Section amplitude $y$ of a [`jaxwheel.CycleBranch`][] against the parameter:
    a smooth curve through the branch points (and its located special points),
    stable parts solid, unstable parts dashed in another colour, special points
    marked and labelled in words ("crossing-sliding", "period-doubling", ...;
    hollow where their multipliers are not trustworthy), on a grid.

    **Arguments:**

    - `branch`: a [`jaxwheel.CycleBranch`][] (from [`jaxwheel.continue_cycles`][]).
    - `ax`: the `matplotlib.axes.Axes` to draw into (default: those of a new
        `Figure`).

    **Returns:** the figure (save it with `fig.savefig(path)`).

    **Example:**

    ```python
    from jaxwheel.plot import plot_cycle_branch
    orbit = jw.periodic_orbit(jw.WheelsetParams(speed=50.0), [0.01, 0, 0, 0],
                              transient=20.0)
    branch = jw.continue_cycles(orbit, parameter_bounds=(44.0, 50.0), direction=-1)
    plot_cycle_branch(branch).savefig("cycles.png")
    ```
    """
    from .._periodic.orbit import bifurcation_name

    if ax is None:
        ax = Figure(figsize=(6.4, 4.4), layout="constrained").subplots()
    fig = ax.figure
    # the located special points are inserted into the branch, so that the line
    # turns at a fold instead of cutting its corner
    v = list(np.asarray(branch.parameter, float))
    y = list(np.asarray(branch.points[:, 0, 0], float))
    stable = list(np.asarray(branch.stable, bool))
    for s in sorted(branch.special, key=lambda s: s.index, reverse=True):
        i = s.index + 1
        v.insert(i, float(s.parameter))
        y.insert(i, float(s.orbit.points[0, 0]))
        stable.insert(i, bool(s.orbit.stable) and stable[i - 1])
    vs, ys, flag = _smooth(v, y, stable)
    # one curve, split by stability; each part runs on to the first sample of the
    # next so that the curve is unbroken where the stability changes
    solid = flag.copy()
    solid[1:] |= flag[:-1] & ~flag[1:]
    dashed = ~flag
    dashed[1:] |= ~flag[:-1] & flag[1:]
    for part, style, color, label in (
        (solid, "-", "C0", "stable"),
        (dashed, "--", "C1", "unstable"),
    ):
        if np.any(part):
            ax.plot(
                np.where(part, vs, np.nan),
                np.where(part, ys, np.nan),
                style,
                color=color,
                lw=1.8,
                label=label,
            )
    # labels of special points close in speed are stacked, each with a leader line
    width = (max(v) - min(v)) or 1.0
    placed = []
    for s in sorted(branch.special, key=lambda s: float(s.parameter)):
        vs, ys = float(s.parameter), float(s.orbit.points[0, 0])
        face = "C3" if s.trustworthy else "none"
        ax.plot(vs, ys, "o", color="C3", markerfacecolor=face, zorder=3)
        level = sum(abs(vs - other) < 0.08 * width for other in placed)
        placed.append(vs)
        ax.annotate(
            _CYCLE_LABELS[bifurcation_name(s.kind)],
            (vs, ys),
            textcoords="offset points",
            xytext=(12, 6 + 16 * level),
            fontsize=9,
            bbox=dict(boxstyle="round,pad=0.2", fc="white", ec="0.7", alpha=0.85),
            arrowprops=dict(arrowstyle="-", color="0.5", lw=0.8),
        )
    ax.set_xlabel("speed $V$ [m/s]")
    ax.set_ylabel("$y$ at the section [m]")
    ax.set_title("branch of cycles: stable solid, unstable dashed")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    return fig
