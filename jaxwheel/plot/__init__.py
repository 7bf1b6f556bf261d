"""Figures (matplotlib). Imported only when plotting; uses `matplotlib.figure.Figure`
directly (no pyplot), so it works headless with any backend."""

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from .._continuation.types import Branch, SpecialPoint
from .._periodic.critical_result import CriticalSpeed, CriticalSpeedResult
from .._stationary.hopf_sweep import HopfSweep, sign_changes


_STATE_LABELS = ("$y$ [m]", r"$\dot y$ [m/s]", r"$\psi$ [rad]", r"$\dot\psi$ [rad/s]")


def plot_hopf_sweep(
    sweep: HopfSweep, *, xlabel: str = r"conicity $\lambda$", fig: Figure | None = None
) -> Figure:
    r"""Two panels against the swept parameter: the nonsmooth Hopf speed $V_H$ and the
    first Lyapunov coefficient $l_1$ (with its zero line and any sign changes marked).
    Fig. 23/24 of Zhang, True & Dai (2018) for a conicity sweep.

    **Arguments:**

    - `sweep`: a [`jaxwheel.HopfSweep`][] (from [`jaxwheel.hopf_sweep`][] or
        [`jaxwheel.conicity_study`][]).
    - `xlabel`: label of the swept parameter's axis (default: the conicity's).
    - `fig`: an empty `matplotlib.figure.Figure` to draw into (default: a new one).

    **Returns:** the figure (save it with `fig.savefig(path)`).

    **Example:**

    ```python
    from jaxwheel.plot import plot_hopf_sweep
    sweep = jw.hopf_sweep(jw.WheelsetParams(), jnp.linspace(0.5e6, 2.0e6, 16),
                          where=lambda p: p.spring_stiffness)
    fig = plot_hopf_sweep(sweep, xlabel="spring stiffness $K_s$ [N/m]")
    fig.savefig("hopf_ks.png")
    ```
    """
    value = np.asarray(sweep.value)
    speed = np.asarray(sweep.speed)
    l1 = np.asarray(sweep.l1)
    if fig is None:
        fig = Figure(figsize=(6.4, 6.4), layout="constrained")
    ax_v, ax_l = fig.subplots(2, 1, sharex=True)
    ax_v.plot(value, speed, "-", color="C0")
    ax_v.set_ylabel(r"Hopf speed $V_H$ [m/s]  ($B(V_H) = 0$)")
    ax_l.plot(value, l1, "-", color="C3")
    ax_l.axhline(0.0, color="k", lw=0.8)
    for root in sign_changes(value, l1):
        ax_l.axvline(root, color="C3", ls=":", lw=0.8)
    ax_l.set_ylabel(r"$l_1$  ($\langle q,q\rangle = 1$, SI state)")
    ax_l.set_xlabel(xlabel)
    ax_v.grid(alpha=0.3)
    ax_l.grid(alpha=0.3)
    return fig


def plot_conicity_study(sweep: HopfSweep, *, fig: Figure | None = None) -> Figure:
    r"""[`jaxwheel.plot.plot_hopf_sweep`][] labelled for a conicity sweep: $V_H$ and
    $l_1$ against the conicity $\lambda$ (Fig. 23/24 of Zhang, True & Dai 2018).

    **Arguments:**

    - `sweep`: a [`jaxwheel.HopfSweep`][] in the conicity (from
        [`jaxwheel.conicity_study`][]).
    - `fig`: an empty `matplotlib.figure.Figure` to draw into (default: a new one).

    **Returns:** the figure.

    **Example:**

    ```python
    from jaxwheel.plot import plot_conicity_study
    sweep = jw.conicity_study(jw.WheelsetParams(), jnp.linspace(0.02, 0.5, 49))
    plot_conicity_study(sweep).savefig("conicity.png")
    ```
    """
    return plot_hopf_sweep(sweep, xlabel=r"conicity $\lambda$", fig=fig)


def plot_hysteresis_band(
    values,
    critical: CriticalSpeed,
    *,
    xlabel: str = r"conicity $\lambda$",
    fig: Figure | None = None,
) -> Figure:
    r"""The nonlinear critical speed $V^*$ and the Hopf speed $V_H$ against a
    parameter (top), and the band $V^* - V_H$ (bottom), from one batched
    [`jaxwheel.critical_speed`][]; lanes without a fold are marked on the axis.

    **Arguments:**

    - `values`: the parameter values of the lanes (the horizontal axis).
    - `critical`: a [`jaxwheel.CriticalSpeed`][] with one batch axis over `values`.
    - `xlabel`: label of the horizontal axis.
    - `fig`: an empty `matplotlib.figure.Figure` to draw into (default: a new one).

    **Returns:** the figure.

    **Example:**

    ```python
    from jaxwheel.plot import plot_hysteresis_band
    lams = jnp.linspace(0.03, 0.6, 24)
    ps = jw.stack_params([jw.WheelsetParams(conicity=c) for c in lams])
    band = jax.vmap(jw.critical_speed)(ps)
    plot_hysteresis_band(lams, band).savefig("band.png")
    ```
    """
    fig = Figure(figsize=(6.4, 6.0)) if fig is None else fig
    top, bottom = fig.subplots(2, 1, sharex=True)
    x = np.asarray(values, dtype=float)
    v_star = np.asarray(critical.speed)
    v_h = np.asarray(critical.hopf_speed)
    found = np.asarray(critical.result._value) == CriticalSpeedResult.successful._value
    top.plot(x, v_h, "-", color="C0", label="$V_H$ (B(V) = 0)")
    top.plot(x[found], v_star[found], "o", ms=3, color="C3", label="$V^*$ (fold)")
    top.set_ylabel("speed [m/s]")
    top.legend()
    width = v_star - v_h
    bottom.axhline(0.0, color="0.5", lw=0.8)
    bottom.plot(x[found], width[found], "o-", ms=3, color="C3")
    if np.any(~found):
        bottom.plot(
            x[~found], np.zeros(np.sum(~found)), "x", color="k", label="no fold found"
        )
        bottom.legend()
    bottom.set_ylabel("$V^* - V_H$ [m/s]")
    bottom.set_xlabel(xlabel)
    return fig


def plot_branch(
    branch: Branch,
    component: int = 0,
    *,
    ax: Axes | None = None,
    xlabel: str = "parameter",
    ylabel: str | None = None,
) -> Axes:
    """One state component along a continued branch: stable parts solid, unstable
    dashed, folds as squares and Hopf points as circles (wheelset state labels when
    the state has 4 components).

    **Arguments:**

    - `branch`: a [`jaxwheel.Branch`][] (from [`jaxwheel.continuation`][] or
        [`jaxwheel.boundary_branch`][]); its first `num_points` points are drawn.
    - `component`: the index of the state component on the vertical axis.
    - `ax`: the `matplotlib.axes.Axes` to draw into (default: those of a new
        `Figure`, reachable as `ax.figure`).
    - `xlabel`: label of the parameter's axis.
    - `ylabel`: label of the component's axis (default: the wheelset state's name
        and unit for a 4-component state, else $x_k$).

    **Returns:** the axes.

    **Example:**

    ```python
    from jaxwheel.plot import plot_branch
    branch = jw.boundary_branch(jw.WheelsetParams(speed=35.0),
                                parameter_bounds=(35.0, 65.0))
    ax = plot_branch(branch, component=2, xlabel="speed $V$ [m/s]")
    ax.figure.savefig("branch.png")  # stable up to the Hopf point at 44.38 m/s
    ```
    """
    if ax is None:
        ax = Figure(layout="constrained").subplots()
    n = int(branch.num_points)
    mu = np.asarray(branch.parameter)[:n]
    x = np.asarray(branch.states)[:n, component]
    stable = np.asarray(branch.stable)[:n]
    ax.plot(mu, np.where(stable, x, np.nan), "-", color="C0", label="stable")
    unstable = ~stable
    # Extend each unstable run by one point on each side so the solid and dashed
    # curves meet at the change of stability.
    unstable[1:] |= ~stable[:-1] & stable[1:]
    unstable[:-1] |= stable[:-1] & ~stable[1:]
    ax.plot(mu, np.where(unstable, x, np.nan), "--", color="C0", label="unstable")
    m = int(branch.num_special)
    kinds = np.asarray(branch.special_kind)[:m]
    sp = np.asarray(branch.special_parameter)[:m]
    sx = np.asarray(branch.special_states)[:m, component]
    for kind, marker, name in (
        (SpecialPoint.FOLD, "s", "fold"),
        (SpecialPoint.HOPF, "o", "Hopf"),
    ):
        sel = kinds == int(kind)
        if np.any(sel):
            ax.plot(sp[sel], sx[sel], marker, color="C3", ls="none", label=name)
    ax.set_xlabel(xlabel)
    if ylabel is None:
        wheelset = np.shape(branch.states)[1] == len(_STATE_LABELS)
        ylabel = _STATE_LABELS[component] if wheelset else f"$x_{{{component}}}$"
    ax.set_ylabel(ylabel)
    ax.legend(loc="best", fontsize="small")
    return ax


def plot_diagram(
    diag,
    *,
    component: int = 0,
    colors=("tab:blue", "tab:purple", "tab:brown"),
    markersize: float = 3.0,
    kinds: bool = True,
    fig: Figure | None = None,
) -> Figure:
    r"""A [`jaxwheel.BifurcationDiagram`][] as in the paper's Fig. 2: the section
    points' `component` (default $x_1 = y$) against the swept parameter, one panel
    and one colour per sweep direction (up, down, independent), so that no sweep
    hides another where they coincide.

    Runs classified stationary are drawn as the stationary state they reached, a
    line at its value (the stuck set has $y = \dot y = \dot\psi = 0$; for $\psi$ the
    run's final yaw angle), not as their decaying section points; failed runs (a
    step or event limit) are left out of the panels. With `kinds` and a classified
    diagram, a strip under the panels shows the attractor type of each run (first
    initial state), one row per direction: stationary, period-1, period-$k > 1$,
    quasi-periodic, chaotic, undecided, failed; asymmetric attractors (one of a
    mirror pair) hatched.

    **Arguments:**

    - `diag`: a [`jaxwheel.BifurcationDiagram`][] (from [`jaxwheel.diagram`][] or
        [`jaxwheel.BifurcationDiagram.load`][]).
    - `component`: the index of the section state's component on the vertical axis
        (0: $y$, 2: $\psi$, 3: $\dot\psi$; 1 is $\dot y = 0$ on the section).
    - `colors`: one matplotlib colour per direction, in the order of
        `diag.directions` (cycled if there are fewer); none of them is a colour of
        the strip.
    - `markersize`: of the points.
    - `kinds`: draw the strip of attractor types (when the diagram is classified).
    - `fig`: an empty `matplotlib.figure.Figure` to draw into (default: a new one).

    **Returns:** the figure.

    **Example:**

    ```python
    from jaxwheel.plot import plot_diagram
    diag = jw.diagram(jw.WheelsetParams(), jnp.linspace(50.0, 60.0, 41))
    plot_diagram(diag).savefig("diagram.png")
    plot_diagram(jw.BifurcationDiagram.load("diagram.nc"), component=2,
                 kinds=False).savefig("diagram_psi.png")
    ```
    """
    from .._analysis.classification import AttractorKind

    ndir = len(diag.directions)
    if fig is None:
        fig = Figure(figsize=(8.0, 2.0 + 2.4 * ndir), layout="constrained")
    strip = kinds and getattr(diag, "classification", None) is not None
    heights = [12] * ndir + ([max(2, ndir)] if strip else [])
    axes = fig.subplots(
        len(heights), 1, sharex=True, height_ratios=heights, squeeze=False
    )[:, 0]
    panels = axes[:ndir]
    values = np.asarray(diag.values)
    points = np.asarray(diag.points)[..., component]  # (ndir, nval, nic, nsample)
    ok = np.asarray(_finished(diag))  # (ndir, nval, nic)
    stationary = np.zeros(ok.shape, bool)
    if getattr(diag, "classification", None) is not None:
        stationary = np.asarray(diag.classification.kind) == AttractorKind.STATIONARY
    else:
        stationary = np.asarray(diag.num_points) < points.shape[-1]
    stationary &= ok
    # the stuck set: y = ydot = psidot = 0, psi wherever the run stuck
    final = np.asarray(diag.final_states)[..., component]
    rest = final if component == 2 else np.zeros_like(final)
    for k, direction in enumerate(diag.directions):
        ax = panels[k]
        color = colors[k % len(colors)]
        name = _DIRECTION_NAMES[direction]
        pts = np.where((ok & ~stationary)[k][..., None], points[k], np.nan)
        xs = np.broadcast_to(values[:, None, None], pts.shape)
        keep = np.isfinite(pts)
        ax.plot(
            xs[keep],
            pts[keep],
            linestyle="none",
            marker=".",
            markersize=markersize,
            markeredgewidth=0,
            color=color,
            alpha=0.6,
            label=f"{name}: section points",
        )
        # one line per initial state through its consecutive stationary runs
        for i in range(points.shape[2]):
            line = np.where(stationary[k, :, i], rest[k, :, i], np.nan)
            if np.any(np.isfinite(line)):
                ax.plot(
                    values,
                    line,
                    "-",
                    marker="_" if np.sum(np.isfinite(line)) < 2 else None,
                    color=color,
                    lw=2.0,
                    label=f"{name}: stationary" if i == 0 else None,
                )
        ax.set_ylabel(_SECTION_LABELS[component])
        ax.legend(markerscale=3, loc="upper left", fontsize="small")
        ax.grid(alpha=0.3)
    for ax in panels[1:]:
        ax.sharey(panels[0])
    unit = _PARAMETER_UNITS.get(diag.parameter, "")
    panels[0].set_title(_diagram_title(diag, unit), fontsize="medium")
    if strip:
        _kind_strip(axes[-1], diag)
    axes[-1].set_xlabel(f"{diag.parameter}{f' [{unit}]' if unit else ''}")
    return fig


_DIRECTION_NAMES = {
    "up": "sweep up",
    "down": "sweep down",
    "independent": "independent",
}
_PARAMETER_UNITS = {
    "speed": "m/s",
    "static_friction": "N",
    "kinetic_friction": "N",
    "spring_stiffness": "N/m",
    "adhesion_force": "N",
    "creep_constant": "N",
    "mass": "kg",
    "yaw_inertia": "kg m$^2$",
    "half_gauge": "m",
    "rolling_radius": "m",
    "friction_velocity_scale": "s/m",
}


def _finished(diag):
    """Runs that ended without failure (`max_time_reached` too, as older files
    marked a stuck run)."""
    from .._analysis.bifurcation_diagram import successful_or_stationary

    return successful_or_stationary(diag)


def _diagram_title(diag, unit: str) -> str:
    values = np.asarray(diag.values)
    how = {
        "up": "up",
        "down": "down",
        "independent": "independently",
    }
    swept = " and ".join(how[d] for d in diag.directions)
    continued = [d for d in diag.directions if d != "independent"]
    start = (
        "each value from the previous one's final state"
        if continued
        else "every value from the initial states"
    )
    nsample = np.shape(diag.points)[-2]
    return (
        f"{diag.parameter} swept {swept}: {values.size} values "
        f"{values[0]:g}-{values[-1]:g} {unit}, {start}\n"
        f"{diag.transient:g} s transient, then up to {nsample} points of the section "
        r"$\{\dot y = 0,\ y \geq 0\}$"
    )


# The strip's colours, one per category of `_strip_category` (none is a colour of a
# sweep direction in `plot_diagram`).
KIND_COLORS = {
    "stationary": "0.75",
    "period-1": "tab:green",
    "period-k": "tab:orange",
    "quasi-periodic": "tab:cyan",
    "chaotic": "tab:red",
    "undecided": "white",
    "failed": "black",
}


def _strip_category(kind: int, period: int) -> str:
    """The strip's category of a run: its words (`KIND_WORDS`, the table every text
    of a kind reads), period-k lumped for k > 1."""
    from .._analysis.classification import AttractorKind, KIND_WORDS

    return KIND_WORDS[AttractorKind(int(kind))].format(
        period=1 if int(period) == 1 else "k"
    )


def _kind_strip(ax: Axes, diag) -> None:
    from matplotlib.patches import Patch

    from .._analysis.classification import Symmetry

    c = diag.classification
    kind = np.asarray(c.kind)[:, :, 0]
    period = np.asarray(c.period)[:, :, 0]
    asym = np.asarray(c.symmetry)[:, :, 0] == Symmetry.ASYMMETRIC
    values = np.asarray(diag.values)
    mid = 0.5 * (values[1:] + values[:-1])
    edges = np.concatenate(
        [
            [values[0] - (mid[0] - values[0]) if len(mid) else values[0] - 0.5],
            mid,
            [values[-1] + (values[-1] - mid[-1]) if len(mid) else values[-1] + 0.5],
        ]
    )
    for d in range(kind.shape[0]):
        for v in range(kind.shape[1]):
            name = _strip_category(kind[d, v], period[d, v])
            ax.axvspan(
                edges[v],
                edges[v + 1],
                ymin=1 - (d + 1) / kind.shape[0],
                ymax=1 - d / kind.shape[0],
                facecolor=KIND_COLORS[name],
                edgecolor="none",
                hatch="////" if asym[d, v] else None,
            )
    ax.set_yticks(
        (kind.shape[0] - 0.5 - np.arange(kind.shape[0])) / kind.shape[0],
        [_DIRECTION_NAMES[d] for d in diag.directions],
        fontsize="small",
    )
    ax.set_ylim(0, 1)
    handles = [
        Patch(facecolor=col, edgecolor="0.5", label=n) for n, col in KIND_COLORS.items()
    ]
    handles.append(
        Patch(facecolor="white", edgecolor="0.5", hatch="////", label="asymmetric")
    )
    ax.legend(
        handles=handles,
        loc="upper center",
        bbox_to_anchor=(0.5, -0.9),
        ncol=4,
        fontsize="x-small",
        frameon=False,
    )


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


from ._lyapunov import plot_lyapunov as plot_lyapunov  # noqa: E402
from ._tuning import (  # noqa: E402
    plot_sensitivity as plot_sensitivity,
    plot_tune_history as plot_tune_history,
)
