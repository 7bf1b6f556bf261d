"""The figure of a bifurcation diagram, `plot_diagram`: section points against the
parameter per direction, with the strip of attractor kinds (`KIND_COLORS`) and the
failed runs marked."""

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from ._orbits import _SECTION_LABELS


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
