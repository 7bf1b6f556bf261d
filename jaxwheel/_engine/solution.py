"""Result Modules and the result codes of the event-driven integrator."""

import equinox as eqx

from .._misc.custom_types import Array, Float, Int
from .._misc.repr import pretty_repr
from .system import Mode, SigmaKind


class RESULTS(eqx.Enumeration):
    """The result codes of jaxwheel: every `result` field of a result Module is one
    of these (per lane when batched). `throw=True` turns a failure into a runtime
    error with this message; `throw=False` returns it in the result so a batched
    sweep keeps its other lanes.

    The first items are the integrator's (`simulate`, `poincare`, `sweep`, the
    Lyapunov exponents, the diagrams, `rms_response`); then those of shooting
    (`periodic_orbit`, `hunting_cycle`), of the fold search of `critical_speed` and
    of the Hopf location (`boundary_hopf`, `smooth_hopf`, `hopf_sweep`). One
    enumeration for the library, as diffrax's `RESULTS` holds optimistix's: a
    composite result compares against the same names as its parts.

    **Example:**

    ```python
    traj = jw.simulate(jw.WheelsetParams(), [0.01, 0, 0, 0], 5.0, max_steps=100,
                       throw=False)
    traj.result == jw.RESULTS.max_steps_reached  # True (per lane): raise max_steps
    ```
    """

    successful = ""
    max_steps_reached = (
        "The maximum number of solver steps was reached: raise `max_steps` (or loosen "
        "the tolerances)."
    )
    max_events_reached = (
        "The maximum number of mode changes (events) was reached: raise `max_events`."
    )
    dt_min_reached = (
        "The step size fell below its minimum: the problem is too stiff for this "
        "tolerance or the state left the physical range."
    )
    nonfinite_state = "The state became non-finite (NaN or inf)."
    max_time_reached = (
        "The requested number of section points was not reached before `t_max`: raise "
        "`t_max` (the orbit may have become stationary)."
    )
    # shooting (jaxwheel._periodic.shooting)
    newton_failed = (
        "Newton's method on P^k(z) - z did not converge (start closer to the orbit, or "
        "from a simulated state after a longer transient)."
    )
    flow_failed = (
        "The orbit did not return to the section (it may decay to the stuck state): "
        "raise `t_max` or start elsewhere."
    )
    # the fold search of the critical speed (jaxwheel._periodic.fold_search)
    no_fold = (
        "The cycle branch reached `FoldSearch.min_amplitude` times its start amplitude "
        "without turning: no fold of cycles (a supercritical Hopf point, or a fold at "
        "a smaller amplitude)."
    )
    start_failed = (
        "No cycle was found at the start (the motion decays to the stuck state, or "
        "Newton did not converge): start at another speed or from another state."
    )
    continuation_failed = (
        "The continuation in amplitude failed: Newton did not converge even with the "
        "smallest step (the branch may end, e.g. in a grazing, or turn in amplitude)."
    )
    max_points_reached = "The continuation reached `FoldSearch.max_points` points."
    below_hunting_amplitude = (
        "The cycle found at the start is smaller than `FoldSearch.hunting_amplitude`: "
        "start at a higher speed (or lower the hunting amplitude)."
    )
    hopf_failed = (
        "The Hopf speed was not found, and the default start speed is a multiple of it."
    )
    # the Hopf location (jaxwheel._stationary.hopf)
    no_sign_change = "The Hopf test function has no sign change in the search interval."
    root_find_failed = "Newton's method for the Hopf point did not converge."


@pretty_repr
class Stats(eqx.Module):
    """Step counts of a run (per lane): `Trajectory.stats`, `Section.stats`.

    **Fields:** `num_steps` (attempted steps), `num_accepted`, `num_rejected`,
    `num_events` (mode changes), each of shape `*batch`.

    **Example:**

    ```python
    traj = jw.simulate(jw.WheelsetParams(), [0.01, 0, 0, 0], 5.0)
    traj.stats.num_accepted, traj.stats.num_events
    ```
    """

    num_steps: Int[Array, "*batch"]
    num_accepted: Int[Array, "*batch"]
    num_rejected: Int[Array, "*batch"]
    num_events: Int[Array, "*batch"]


@pretty_repr(codes={"mode_final": Mode, "event_kinds": SigmaKind, "event_modes": Mode})
class Trajectory(eqx.Module):
    r"""Result of [`jaxwheel.simulate`][].

    Arrays have static shapes; slots past the counts are NaN (floats) or -1 (ints).
    Leading `*batch` axes appear when the inputs were batched.

    **Fields:**

    - `ts`, `ys`: the save times and the states there (`ys[..., i, :]` at `ts[..., i]`),
        interpolated from each step's dense output (exact in the mode of that step).
    - `t_final`, `x_final`, `mode_final`: where the run ended and in which mode
        (+1, -1, or 0 = stick).
    - `event_times`, `event_states`, `event_kinds`, `event_modes`: every mode change
        in order, its time, the state on $\Sigma$ ($\dot y = 0$ exactly), its
        [`jaxwheel.SigmaKind`][] and the mode entered; `num_events` of them are valid.
    - `stats`: step counts; `result`: a [`jaxwheel.RESULTS`][] per run.

    **Example:**

    ```python
    import jaxwheel.plot
    traj = jw.simulate(jw.WheelsetParams(speed=50.0), [0.01, 0, 0, 0], 5.0,
                       ts=jnp.linspace(0.0, 5.0, 501))
    y = traj.ys[:, 0]
    n = int(traj.num_events)
    arrivals = traj.event_times[:n]
    fig = jaxwheel.plot.plot_phase_portrait(traj)
    ```
    """

    ts: Float[Array, "*batch nsave"]
    ys: Float[Array, "*batch nsave 4"]
    t_final: Float[Array, "*batch"]
    x_final: Float[Array, "*batch 4"]
    mode_final: Int[Array, "*batch"]
    event_times: Float[Array, "*batch nevent"]
    event_states: Float[Array, "*batch nevent 4"]
    event_kinds: Int[Array, "*batch nevent"]
    event_modes: Int[Array, "*batch nevent"]
    num_events: Int[Array, "*batch"]
    stats: Stats
    result: RESULTS


@pretty_repr(codes={"mode_final": Mode})
class Section(eqx.Module):
    r"""Result of [`jaxwheel.poincare`][]: successive crossings of a Poincare section.

    **Fields:**

    - `points`: the section states, shape `(*batch, n_points, 4)`; for the paper's
        section $\{\dot y = 0, y \ge 0\}$ reached from $\dot y > 0$ these are the
        arrival points on $\Sigma$ (whether the motion then crosses or sticks).
    - `times`: the absolute time of each point.
    - `return_times`: the time from the previous section point to each point (NaN
        for the first one if no section point preceded it).
    - `num_points`: how many slots are valid (the rest are NaN).
    - `x_final`, `t_final`, `mode_final`: where the run stopped (for continuing it).
    - `stats`, `result`: as in [`jaxwheel.Trajectory`][].

    **Example:**

    ```python
    sec = jw.poincare(jw.WheelsetParams(speed=50.0), [0.01, 0, 0, 0],
                      transient=20.0, n_points=10)
    sec.points[:, 0], sec.return_times  # y at the section, the periods
    ```
    """

    points: Float[Array, "*batch npoints 4"]
    times: Float[Array, "*batch npoints"]
    return_times: Float[Array, "*batch npoints"]
    num_points: Int[Array, "*batch"]
    x_final: Float[Array, "*batch 4"]
    t_final: Float[Array, "*batch"]
    mode_final: Int[Array, "*batch"]
    stats: Stats
    result: RESULTS
