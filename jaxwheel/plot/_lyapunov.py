"""Convergence plots of Lyapunov exponents (matplotlib, imported only when called;
`matplotlib.figure.Figure` directly, no pyplot, so it works headless)."""

import numpy as np


def plot_lyapunov(
    result,
    *,
    ax=None,
    index: tuple[int, ...] = (),
    which: tuple[int, ...] | None = None,
    time_unit: str = "s",
    bands: bool = True,
):
    r"""The running estimates $\lambda_i(t)$ of a Lyapunov computation against the
    averaging time, each with its final value (dotted) and, with `bands`, a band of
    $\pm 2$ standard errors around it. The paper's Fig. 12/20 are of this kind.

    **Arguments:**

    - `result`: a [`jaxwheel.LyapunovSpectrum`][] or [`jaxwheel.LargestExponent`][].
    - `ax`: axes to draw in (default: a new figure's).
    - `index`: the batch index of the orbit to plot, for a batched result.
    - `which`: the exponents to plot (default all).
    - `time_unit`: for the axis labels.
    - `bands`: draw the $\pm 2$ standard-error bands.

    **Returns:** the axes (save with `ax.figure.savefig(path)`).

    **Example:**

    ```python
    import jaxwheel.plot
    spectrum = jw.lyapunov_spectrum(jw.WheelsetParams(speed=50.0), [0.01, 0, 0, 0],
                                    time=50.0, transient=20.0)
    ax = jaxwheel.plot.plot_lyapunov(spectrum)
    ax.figure.savefig("lyapunov.png")
    ```
    """
    if ax is None:
        from matplotlib.figure import Figure

        ax = Figure(figsize=(6.4, 4.0), layout="constrained").subplots()
    times = np.asarray(result.times)
    if hasattr(result, "exponents"):
        running = np.asarray(result.running)[index]
        final = np.asarray(result.exponents)[index]
        stderr = np.asarray(result.stderr)[index]
    else:
        running = np.asarray(result.running)[index][:, None]
        final = np.asarray(result.exponent)[index][None]
        stderr = np.asarray(result.stderr)[index][None]
    which = range(running.shape[-1]) if which is None else which
    for i in which:
        color = f"C{i % 10}"
        label = rf"$\lambda_{{{i + 1}}} = {final[i]:.4g}$"
        ax.plot(times, running[:, i], color=color, lw=1.2, label=label)
        ax.axhline(final[i], color=color, ls=":", lw=0.8)
        if bands and np.isfinite(stderr[i]):
            ax.axhspan(
                final[i] - 2 * stderr[i],
                final[i] + 2 * stderr[i],
                color=color,
                alpha=0.15,
                lw=0,
            )
    ax.axhline(0.0, color="k", lw=0.6)
    ax.set_xlabel(f"averaging time [{time_unit}]")
    ax.set_ylabel(f"running estimate [1/{time_unit}]")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    return ax
