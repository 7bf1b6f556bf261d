"""Figures of the sensitivity study and of a tuning run."""

import numpy as np
from matplotlib.figure import Figure


def plot_sensitivity(
    sens, *, fig: Figure | None = None, top: int | None = None
) -> Figure:
    r"""Horizontal bars of the elasticities $\partial\ln J/\partial\ln p_i$ of a
    [`jaxwheel.Sensitivity`][] (one parameter set), largest magnitude on top;
    `top` keeps only that many. Negative elasticities are red.

    **Arguments:**

    - `sens`: a [`jaxwheel.Sensitivity`][] of one parameter set.
    - `fig`: a `matplotlib.figure.Figure` to draw in (default: a new one).
    - `top`: keep only the `top` largest magnitudes (default: all fields).

    **Returns:** the `matplotlib.figure.Figure`.

    **Example:**

    ```python
    import jaxwheel.plot
    fig = jaxwheel.plot.plot_sensitivity(jw.sensitivity(jw.HopfSpeed()), top=8)
    fig.savefig("sensitivity.png")
    ```
    """
    ela = np.asarray(sens.elasticity, dtype=float)
    order = np.argsort(np.abs(ela), kind="stable")
    if top is not None:
        order = order[-top:]
    if fig is None:
        fig = Figure(figsize=(6.4, 0.35 * len(order) + 1.2), layout="constrained")
    ax = fig.subplots()
    colors = ["C3" if e < 0 else "C0" for e in ela[order]]
    ax.barh([sens.fields[i] for i in order], ela[order], color=colors)
    ax.axvline(0.0, color="k", lw=0.8)
    ax.set_xlabel(r"elasticity $\partial\ln J/\partial\ln p$")
    title = f"{sens.objective} = {float(sens.value):.6g} {sens.unit}"
    if not bool(sens.differentiable):
        title += " (not differentiable here)"
    ax.set_title(title)
    ax.grid(alpha=0.3, axis="x")
    return fig


def plot_tune_history(result, *, fig: Figure | None = None) -> Figure:
    """The objective against the quasi-Newton step for every start of a
    [`jaxwheel.TuneResult`][] (`history_values`).

    **Arguments:**

    - `result`: a [`jaxwheel.TuneResult`][].
    - `fig`: a `matplotlib.figure.Figure` to draw in (default: a new one).

    **Returns:** the `matplotlib.figure.Figure`.

    **Example:**

    ```python
    import jaxwheel.plot
    res = jw.tune(jw.HopfSpeed(), jw.WheelsetParams(), ["conicity"],
                  bounds={"conicity": (0.05, 0.3)}, maximize=True)
    jaxwheel.plot.plot_tune_history(res).savefig("tune.png")
    ```
    """
    values = np.asarray(result.history_values, dtype=float)
    if fig is None:
        fig = Figure(figsize=(6.4, 4.0), layout="constrained")
    ax = fig.subplots()
    for i, row in enumerate(values):
        ok = np.isfinite(row)
        ax.plot(np.nonzero(ok)[0], row[ok], "o-", ms=3, label=f"start {i}")
    ax.set_xlabel("quasi-Newton step")
    ax.set_ylabel("objective")
    ax.set_title(
        ("maximise" if result.maximize else "minimise")
        + " over "
        + ", ".join(result.free)
    )
    ax.grid(alpha=0.3)
    if len(values) > 1:
        ax.legend()
    return fig
