"""Figures (matplotlib). Imported only when plotting; uses `matplotlib.figure.Figure`
directly (no pyplot), so it works headless with any backend."""

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from ._continuation import Branch, SpecialPoint
from ._hopf import HopfSweep, sign_changes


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
    colors=("tab:blue", "tab:red", "tab:green"),
    markersize: float = 1.5,
    kinds: bool = True,
    fig: Figure | None = None,
) -> Figure:
    r"""A [`jaxwheel.BifurcationDiagram`][] as in the paper's Fig. 2: the section
    points' `component` (default $x_1 = y$) against the swept parameter, one colour
    per sweep direction (up, down, independent).

    With `kinds` and a classified diagram, a strip under the axes shows the attractor
    type of each run (first initial state), one row per direction: stationary,
    period-1, period-$k > 1$, quasi-periodic, chaotic, undecided; asymmetric
    attractors (one of a mirror pair) hatched.

    **Arguments:**

    - `diag`: a [`jaxwheel.BifurcationDiagram`][] (from [`jaxwheel.diagram`][] or
        [`jaxwheel.BifurcationDiagram.load`][]).
    - `component`: the index of the section state's component on the vertical axis
        (0: $y$, 2: $\psi$, 3: $\dot\psi$; 1 is $\dot y = 0$ on the section).
    - `colors`: one matplotlib colour per direction, in the order of
        `diag.directions` (cycled if there are fewer).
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
    if fig is None:
        fig = Figure(figsize=(8.0, 4.5), layout="constrained")
    strip = kinds and getattr(diag, "classification", None) is not None
    if strip:
        ax, ax_kind = fig.subplots(
            2, 1, sharex=True, height_ratios=(12, len(diag.directions))
        )
    else:
        ax = fig.subplots()
    values = np.asarray(diag.values)
    points = np.asarray(diag.points)[..., component]  # (ndir, nval, nic, nsample)
    names = {"up": "sweep up", "down": "sweep down", "independent": "independent"}
    for k, direction in enumerate(diag.directions):
        pts = points[k]
        xs = np.broadcast_to(values[:, None, None], pts.shape)
        keep = np.isfinite(pts)
        ax.plot(
            xs[keep],
            pts[keep],
            linestyle="none",
            marker=".",
            markersize=markersize,
            color=colors[k % len(colors)],
            alpha=0.7,
            label=names[direction],
        )
    unit = " [m/s]" if diag.parameter == "speed" else ""
    ax.set_ylabel(_SECTION_LABELS[component])
    ax.set_title(r"Poincare section $\{\dot y = 0,\ y \geq 0\}$")
    ax.legend(markerscale=6, loc="upper left")
    ax.grid(alpha=0.3)
    if strip:
        _kind_strip(ax_kind, diag, names)
        ax_kind.set_xlabel(f"{diag.parameter}{unit}")
    else:
        ax.set_xlabel(f"{diag.parameter}{unit}")
    return fig


_KIND_COLORS = {
    "stationary": "0.75",
    "period-1": "tab:green",
    "period-k": "tab:orange",
    "quasi-periodic": "tab:blue",
    "chaotic": "tab:red",
    "undecided": "white",
}


def _kind_strip(ax: Axes, diag, names) -> None:
    from matplotlib.patches import Patch

    from ._classify import AttractorKind, Symmetry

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
    label = {
        AttractorKind.STATIONARY: "stationary",
        AttractorKind.QUASIPERIODIC: "quasi-periodic",
        AttractorKind.CHAOTIC: "chaotic",
        AttractorKind.UNDECIDED: "undecided",
    }
    for d in range(kind.shape[0]):
        for v in range(kind.shape[1]):
            k = AttractorKind(int(kind[d, v]))
            if k == AttractorKind.PERIODIC:
                name = "period-1" if period[d, v] == 1 else "period-k"
            else:
                name = label[k]
            ax.axvspan(
                edges[v],
                edges[v + 1],
                ymin=1 - (d + 1) / kind.shape[0],
                ymax=1 - d / kind.shape[0],
                facecolor=_KIND_COLORS[name],
                edgecolor="none",
                hatch="////" if asym[d, v] else None,
            )
    ax.set_yticks(
        (kind.shape[0] - 0.5 - np.arange(kind.shape[0])) / kind.shape[0],
        [names[d] for d in diag.directions],
        fontsize="small",
    )
    ax.set_ylim(0, 1)
    handles = [
        Patch(facecolor=col, edgecolor="0.5", label=n)
        for n, col in _KIND_COLORS.items()
    ]
    handles.append(
        Patch(facecolor="white", edgecolor="0.5", hatch="////", label="asymmetric")
    )
    ax.legend(
        handles=handles,
        loc="upper center",
        bbox_to_anchor=(0.5, -0.9),
        ncol=len(handles),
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


from ._cli_periodic import plot_cycle_branch as plot_cycle_branch  # noqa: E402
from ._plot_lyapunov import plot_lyapunov as plot_lyapunov  # noqa: E402
from ._plot_tuning import (  # noqa: E402
    plot_sensitivity as plot_sensitivity,
    plot_tune_history as plot_tune_history,
)
