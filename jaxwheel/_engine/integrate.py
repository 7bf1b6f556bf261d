r"""The event-driven integrator of the Filippov system: one loop for everything.

`simulate`, `poincare`, the return map, Floquet multipliers and Lyapunov exponents all
run this loop. It is a single `lax.while_loop` of adaptive Runge-Kutta steps (a diffrax
solver's `step` and its dense interpolation) over a batch of lanes, each lane carrying
its mode (+1, -1, or 0 = stick) as data:

1. Step the field of the current mode, $\dot x = f_{\text{mode}}(x)$, with an
   ode45-style step-size controller.
2. On an accepted step, sample the mode's event function on the step's dense output,
   $g_\pm = \pm\dot y$ (arrival on $\Sigma$) or $g_0 = F_s - |R(x)|$ (end of a stick
   phase), at `event_samples` points: the first sub-interval where $g$ goes from
   positive to non-positive holds the event, so two crossings in one step are told
   apart unless both fall in one sub-interval.
3. Locate the event by a safeguarded Newton iteration on the dense output in local
   time, then apply one more Newton step *with* derivatives,
   $\theta^* = \theta_0 - g(\theta_0)/g'(\theta_0)$ with $\theta_0$ held constant,
   so forward-mode autodiff gives the implicit-function derivative
   $\partial\theta^* = -\partial g/g'$ of the switch time: the saltation terms of the
   flow's Jacobian come out of it.
4. Restart at the event state in the new mode chosen by the Filippov rules
   (`filippov_rule`): arriving from side $s$, stick if $|R| < F_s$, else cross into
   $-s$ ($sR > F_s$) or return into $s$ ($sR < -F_s$); leave a stick phase into
   $\operatorname{sign}(-R)$. Steps are bounded by $2/\rho$, $\rho$ the system's
   fast rate (`AbstractFilippovSystem.fast_rate`), so that tangents carried by
   `jax.jvp` stay stable where the state's error vanishes (at rest).

Finished lanes are masked, and the loop stops when every lane is done, so buffers are
written in place and never copied per iteration.
"""

import functools
from fractions import Fraction
from typing import Any, NamedTuple

import diffrax
import equinox as eqx
import equinox.internal as eqxi
import jax
import jax.lax as lax
import jax.numpy as jnp
import numpy as np

from .._misc.elementary import inverse_root
from .._misc.repr import pretty_repr
from .solution import RESULTS
from .system import (
    AbstractFilippovSystem,
    as_system,
    check_params_first,
    Parameters,
    start_mode,
)


@pretty_repr
class EventDrivenSolver(eqx.Module):
    r"""The algorithm: a diffrax Runge-Kutta method inside each mode, an ode45-style
    controller, and event location on the dense output.

    **Arguments:**

    - `solver`: an explicit adaptive diffrax solver with dense output
        (`diffrax.Dopri5()` default, `diffrax.Tsit5()`, `diffrax.Dopri8()`).
    - `safety`, `factormin`, `factormax`: the step-size controller
        $h_{n+1} = h_n\,\mathrm{clip}(\text{safety}\cdot\text{err}^{-1/(p+1)},
        \text{factormin}, \text{factormax})$ after *every* step, accepted or not (as
        MATLAB's ode45 does; diffrax's PID controller never shrinks after an accepted
        step, which here costs accuracy near switches).
    - `event_samples`: sub-intervals of each step on which the event function's sign
        is checked (the guard against two crossings in one step).
    - `root_iterations`: safeguarded Newton iterations on the dense output (Newton
        converges quadratically from the secant start on a sub-interval of the step:
        4 reach machine precision).
    - `dtmax`: the largest step [s] (`None`: only the stability bound). Steps are
        always bounded by $2/\rho$, $\rho$ the system's fast rate
        (`AbstractFilippovSystem.fast_rate`): the controller sees only the state's
        error, which is 0 at an exact equilibrium (a stuck stationary state), and
        anything carried along without error control (tangents of `jax.jvp`, a
        perturbation) must stay inside the explicit stability region
        $|h\lambda| \lesssim 3.3$ (Dopri5) of the fast modes. `dtmax` bounds them
        further.

    **Example:**

    ```python
    import diffrax
    solver = jw.EventDrivenSolver(diffrax.Tsit5(), event_samples=16, dtmax=0.01)
    traj = jw.simulate(jw.WheelsetParams(), [0.01, 0, 0, 0], 5.0, solver=solver)
    ```
    """

    solver: diffrax.AbstractAdaptiveSolver = diffrax.Dopri5()
    safety: float = eqx.field(default=0.9, static=True)
    factormin: float = eqx.field(default=0.2, static=True)
    factormax: float = eqx.field(default=10.0, static=True)
    event_samples: int = eqx.field(default=8, static=True)
    root_iterations: int = eqx.field(default=4, static=True)
    dtmax: float | None = eqx.field(default=None, static=True)

    def __check_init__(self):
        if not (0 < self.safety <= 1):
            raise ValueError(f"safety must be in (0, 1], got {self.safety}.")
        if not (0 < self.factormin < 1 < self.factormax):
            raise ValueError("need 0 < factormin < 1 < factormax.")
        if self.event_samples < 1 or self.root_iterations < 1:
            raise ValueError("event_samples and root_iterations must be >= 1.")
        if self.dtmax is not None and not (0 < self.dtmax < float("inf")):
            raise ValueError(f"dtmax must be None or finite and > 0, got {self.dtmax}.")


@pretty_repr
class AbstractSection(eqx.Module):
    r"""A Poincare section the loop records while it integrates (recording does not
    change the dynamics). Two kinds:

    - [`jaxwheel.SystemSection`][]: the section the system declares
        (`AbstractFilippovSystem.on_section`), a set of its events: for the wheelset
        the paper's $\{\dot y = 0,\ y \ge 0\}$ reached from $\dot y > 0$;
    - [`jaxwheel.GeneralSection`][]: a hyperplane $c\cdot x = d$ crossed in a
        direction, located on the dense output.
    """


@pretty_repr
class SystemSection(AbstractSection):
    r"""The section the system declares: the events for which
    `AbstractFilippovSystem.on_section` holds (the default section of
    [`jaxwheel.poincare`][], [`jaxwheel.return_map`][] and shooting). Its points are
    events the loop locates anyway, exactly on $\Sigma$.

    **Example:**

    ```python
    sec = jw.poincare(jw.WheelsetParams(speed=50.0), [0.01, 0, 0, 0],
                      transient=5.0, n_points=4, section=jw.SystemSection())
    sec.points[:, 1]  # 0: the points lie on Sigma
    ```
    """


@pretty_repr
class GeneralSection(AbstractSection):
    r"""A linear Poincare section $h(x) = c\cdot x - d = 0$ crossed in `direction`
    (+1: $h$ increasing, -1: decreasing, 0: both). Recording it does not change the
    dynamics.

    $$h(x) = c\cdot x - d$$

    A crossing is located on the step's dense output as an event is (a sign change
    of $h$ between the solver's `event_samples` points, then Newton), at most one per
    step; the steps are not cut there.

    **Fields:**

    - `normal`: $c$, shape `(4,)`, in the state's units `[y, ydot, psi, psidot]`;
        one section for all lanes.
    - `offset`: $d$, a scalar (default 0).
    - `direction`: +1 (crossings with $h$ increasing, the default), -1 (decreasing)
        or 0 (both).

    **Example** (the section $\{y = 0\}$ crossed with $\dot y > 0$):

    ```python
    section = jw.GeneralSection(normal=jnp.array([1.0, 0.0, 0.0, 0.0]), direction=1)
    sec = jw.poincare(jw.WheelsetParams(speed=50.0), [0.01, 0, 0, 0],
                      transient=5.0, n_points=4, section=section)
    sec.points[:, 1], sec.return_times  # ydot at y = 0; the period 0.194 s
    ```
    """

    normal: Any
    offset: Any = 0.0
    direction: int = eqx.field(default=1, static=True)

    def __check_init__(self):
        if self.direction not in (-1, 0, 1):
            raise ValueError(f"direction must be -1, 0 or 1, got {self.direction}.")


def _traced_float(value):
    return jnp.asarray(value, dtype=jnp.result_type(float))


def _traced_int(value):
    return jnp.asarray(value, dtype=jnp.int32)


class _Options(eqx.Module):
    """Run options of the loop. The tolerances and the step limit are arrays, traced
    under `jit` (a new value reuses the compiled loop); the other fields fix buffer
    shapes and code paths, so they are static."""

    rtol: Any = eqx.field(converter=_traced_float)
    atol: Any = eqx.field(converter=_traced_float)
    max_steps: Any = eqx.field(converter=_traced_int)
    max_events: int = eqx.field(static=True)
    num_saves: int = eqx.field(static=True)
    record_events: bool = eqx.field(static=True)
    num_sections: int = eqx.field(static=True)
    saves_per_step: int = eqx.field(static=True, default=4)


class _Lane(eqx.Module):
    t: Any
    x: Any  # tuple of the four state components
    f0: Any  # the field at x in the current mode (first stage of the next step)
    mode: Any
    dt: Any
    dt_max: Any  # the stability bound 2 / (the system's fast rate)
    done: Any
    result: Any
    num_steps: Any
    num_accepted: Any
    num_rejected: Any
    num_events: Any
    save_index: Any
    save_ys: Any
    event_times: Any
    event_states: Any
    event_kinds: Any
    event_modes: Any
    section_count: Any
    section_points: Any
    section_times: Any
    section_returns: Any
    section_last: Any


def _stack(x):
    return jnp.stack(x, axis=-1)


def _write(buffer, index, take, value):
    """`buffer[index] = value` where `take`. Lanes that do not write pass an
    out-of-range index, which the scatter drops: a read-select-write of the row
    would touch every lane's buffer at every step (most steps record nothing),
    and at hundreds of lanes those cache misses cost more than the step."""
    return buffer.at[jnp.where(take, index, buffer.shape[0])].set(value, mode="drop")


def _find_event(value, thetas, start_value, iterations, accept):
    """First zero of `value` (positive at the start) in an accepted step sampled at
    `thetas` (the step's normalised time): returns whether there is one and where
    (the step's end if not)."""
    g = lax.stop_gradient(jax.vmap(value)(thetas))
    g = g.at[0].set(start_value)  # the step starts exactly at the state it was given
    has, k = _first_sign_change(g[:-1], g[1:])
    has = has & accept
    return has, _locate_if_any(has, value, thetas, g, k, iterations)


def _locate_if_any(has, fun, nodes, values, k, iterations):
    """The root of `fun` in [nodes[k], nodes[k + 1]] where `has`, else nodes[-1].
    The root find runs only when some lane of the batch has one (an unbatched
    predicate, so a real branch under vmap, not a select): most steps have none."""
    return lax.cond(
        eqxi.unvmap_any(has),
        lambda: _locate(
            fun, nodes[k], nodes[k + 1], values[k], values[k + 1], iterations
        ),
        lambda: nodes[-1],
    )


def _first_sign_change(g_left, g_right):
    hit = (g_left > 0) & (g_right <= 0)
    return jnp.any(hit), jnp.argmax(hit)


def _locate(fun, ta, tb, ga, gb, iterations):
    r"""Root of `fun` in the bracket [ta, tb] with fun(ta) > 0 >= fun(tb).

    Safeguarded Newton from the secant point (bisection whenever Newton would leave
    the bracket), unrolled; then one Newton step from the converged point held
    constant, so that derivatives are the implicit-function ones.
    """
    ta, tb, ga, gb = map(lax.stop_gradient, (ta, tb, ga, gb))
    denom = jnp.where(ga - gb > 0, ga - gb, 1.0)
    t = jnp.clip(ta + ga * (tb - ta) / denom, ta, tb)
    a, b = ta, tb
    for _ in range(iterations):
        g, dg = jax.jvp(fun, (t,), (jnp.ones_like(t),))
        g, dg = lax.stop_gradient(g), lax.stop_gradient(dg)
        a = jnp.where(g > 0, t, a)
        b = jnp.where(g > 0, b, t)
        newton = t - g / jnp.where(dg == 0, 1.0, dg)
        ok = (dg != 0) & (newton > a) & (newton < b)
        t = jnp.where(ok, newton, 0.5 * (a + b))
    t0 = lax.stop_gradient(t)
    g, dg = jax.jvp(fun, (t0,), (jnp.ones_like(t0),))
    # the correction is ~1e-16 in value; it exists for its derivative
    return t0 - jnp.where(dg == 0, 0.0, g / jnp.where(dg == 0, 1.0, dg))


def initial_mode(params: Parameters, x0):
    r"""Mode of the wheelset at the start: $\operatorname{sign}(\dot y)$ off
    $\Sigma$; on $\Sigma$ stick if $|R| < F_s$, else $\operatorname{sign}(-R)$.

    $$s_0 = \begin{cases} \operatorname{sign}\dot y & \dot y \ne 0,\\
      0 & \dot y = 0,\ |R| < F_s,\\
      \operatorname{sign}(-R) & \dot y = 0,\ |R| \ge F_s,\end{cases}\qquad
      R = 2F_y + 2K_s y$$

    This is the mode [`jaxwheel.simulate`][] and the other solvers start in.

    **Arguments:**

    - `params`: a [`jaxwheel.WheelsetParams`][] (leaves broadcast against `x0`'s
        batch shape), or any [`jaxwheel.AbstractFilippovSystem`][].
    - `x0`: state(s) `[y, ydot, psi, psidot]`, shape `(*batch, 4)`.

    **Returns:** the mode, an int32 array (the batch shape of `x0` broadcast with the
    parameters'): +1 ($\dot y > 0$), -1 ($\dot y < 0$) or 0 (stick).

    **Example:**

    ```python
    p = jw.WheelsetParams(speed=50.0)
    jw.initial_mode(p, [0.0, 0.1, 0.0, 0.0])  # 1: off Sigma, ydot > 0
    jw.initial_mode(p, [0.0, 0.0, 0.0, 0.0])  # 0: R = 0 < F_s, stuck
    jw.initial_mode(p, [0.01, 0.0, 0.0, 0.0])  # -1: R = 2 K_s y = 2e4 N > F_s
    ```
    """
    check_params_first("initial_mode", params, x0, "x0")
    x0 = jnp.asarray(x0)
    return start_mode(
        as_system(params, check=False), tuple(x0[..., i] for i in range(4))
    )


def _rms(xs):
    return jnp.sqrt(sum(x * x for x in xs) / len(xs))


def _initial_dt(x0, f, order, rtol, atol):
    """Hairer & Wanner's starting step (Solving ODEs I, sec. II.4)."""
    f0 = f(x0)
    scale = tuple(atol + rtol * jnp.abs(c) for c in x0)
    d0 = _rms([c / s for c, s in zip(x0, scale)])
    d1 = _rms([c / s for c, s in zip(f0, scale)])
    h0 = jnp.where((d0 < 1e-5) | (d1 < 1e-5), 1e-6, 0.01 * d0 / d1)
    f1 = f(tuple(c + h0 * k for c, k in zip(x0, f0)))
    d2 = _rms([(a - b) / s for a, b, s in zip(f1, f0, scale)]) / h0
    dm = jnp.maximum(d1, d2)
    h1 = jnp.where(
        dm <= 1e-15,
        jnp.maximum(1e-6, h0 * 1e-3),
        (0.01 / jnp.where(dm > 0, dm, 1.0)) ** (1.0 / (order + 1)),
    )
    return lax.stop_gradient(jnp.minimum(100 * h0, h1))


def _rk_step(tableau, f, x, k0, dt):
    """One explicit Runge-Kutta step with a diffrax Butcher tableau, stages unrolled
    (zero coefficients skipped). Returns y1, the error estimate, the k-space stages
    for the tableau's dense interpolation, and f(y1) when the tableau is FSAL."""
    ks = [k0]
    for row in tableau.a_lower:
        xi = tuple(
            x[c] + dt * sum(float(a) * ks[j][c] for j, a in enumerate(row) if a != 0)
            for c in range(len(x))
        )
        ks.append(f(xi))

    def combine(weights):
        return tuple(
            dt * sum(float(w) * ks[j][c] for j, w in enumerate(weights) if w != 0)
            for c in range(len(x))
        )

    increment = combine(tableau.b_sol)
    y1 = tuple(x[c] + increment[c] for c in range(len(x)))
    y_error = combine(tableau.b_error)
    f1 = ks[-1] if tableau.fsal else f(y1)
    return y1, y_error, ks, f1


@functools.cache
def _dense_weights(interpolation_cls, num_stages: int) -> tuple:
    r"""The solver's dense output as a polynomial in the step's normalised time.

    A diffrax Runge-Kutta interpolant on $[0, 1]$ is linear in
    $v = (y_0, y_1, h k_1, \dots, h k_m)$ and polynomial in $s$:
    $y(s) = \sum_d s^d\, (W v)_d$. $W$ is read off the interpolant itself: sampled
    at $s = j/32$ for each unit vector $v$, the lowest degree whose interpolant
    through some of the samples (0 and 1 among them) reproduces all of them. The
    loop then evaluates the dense output by Horner's rule with constant weights: no
    stacked stage arrays, no matrix products, all fused with the step.

    **Returns:** $W$ as a tuple of rows (one per power of $s$) of Python floats.
    """
    n_in = 2 + num_stages
    nodes = np.arange(33) / 32
    with jax.ensure_compile_time_eval():

        def value(v):
            interp = interpolation_cls(t0=0.0, t1=1.0, y0=v[0], y1=v[1], k=v[2:])
            return jax.vmap(interp.evaluate)(jnp.asarray(nodes))

        samples = np.asarray(jax.jit(jax.vmap(value, out_axes=1))(jnp.eye(n_in)))
    scale = np.abs(samples).max()
    for degree in range(1, 16):
        # interpolate d + 1 of the samples (0 and 1 among them) in exact rational
        # arithmetic, so that y(0) = y0 holds exactly; accept the degree if the
        # polynomial reproduces all 33 samples
        index = np.unique(np.round(np.linspace(0, 32, degree + 1)).astype(int))
        weights = _solve_rational(nodes[index], samples[index])
        powers = nodes[:, None] ** np.arange(degree + 1)
        if np.abs(powers @ weights - samples).max() <= 1e-13 * scale:
            break
    else:
        raise NotImplementedError(
            f"{interpolation_cls.__name__} is not a polynomial of degree < 16 in time."
        )
    return tuple(tuple(float(w) for w in row) for row in weights)


def _solve_rational(nodes, values):
    """Coefficients (lowest power first) of the polynomials through `values` (one
    column each) at `nodes`, by Gaussian elimination in exact fractions."""
    nodes = [Fraction(float(t)) for t in nodes]
    n = len(nodes)
    rows = [
        [t**j for j in range(n)] + [Fraction(float(v)) for v in vals]
        for t, vals in zip(nodes, values)
    ]
    for i in range(n):
        pivot = next(r for r in range(i, n) if rows[r][i] != 0)
        rows[i], rows[pivot] = rows[pivot], rows[i]
        for r in range(n):
            if r != i and rows[r][i] != 0:
                factor = rows[r][i] / rows[i][i]
                rows[r] = [a - factor * b for a, b in zip(rows[r], rows[i])]
    return np.array([[float(a / rows[i][i]) for a in rows[i][n:]] for i in range(n)])


def _dense_coefficients(weights, y0, y1, ks, dt, c):
    """Coefficients (lowest power first) of component `c` of the dense output."""
    coeffs = []
    for row in weights:
        stage = sum(w * ks[j][c] for j, w in enumerate(row[2:]) if w != 0)
        term = sum(w * v for w, v in ((row[0], y0[c]), (row[1], y1[c])) if w != 0)
        coeffs.append(term + dt * stage)
    return coeffs


def _horner(coeffs, s):
    value = coeffs[-1]
    for a in coeffs[-2::-1]:
        value = value * s + a
    return value


class _Step(NamedTuple):
    """One Runge-Kutta step of a lane and the controller's verdict on it."""

    dt: Any  # the step taken
    dt_to_end: Any
    y1: Any
    f1: Any  # the field at y1 (FSAL)
    accept: Any
    finite: Any
    proposal: Any  # the next step size
    coeffs: Any  # the dense output's coefficients, per component, in s = theta / dt
    svals: Any  # the event sample points in s

    def dense(self, s):
        return tuple(_horner(cs, s) for cs in self.coeffs)


class _Switch(NamedTuple):
    """The first event of an accepted step (placeholders where there is none)."""

    has_event: Any
    s_end: Any  # where the step ends, in s: the event, or 1
    t_new: Any
    x_new: Any  # the state the next step starts from
    x_event: Any
    mode_after: Any
    kind: Any
    f_event: Any  # the field at x_event in mode_after


def _take_step(lane: _Lane, f, t_end, save_ts, alg: EventDrivenSolver, opts) -> _Step:
    """Step and control: an explicit Runge-Kutta step of the current mode's field,
    never past the end time nor past more than `saves_per_step` save times (so
    that every save time is interpolated inside one step), and the ode45-style
    step-size proposal bounded by the lane's stability bound."""
    solver = alg.solver
    order = solver.order(None)
    active = ~lane.done
    dt_to_end = t_end - lane.t
    dt = jnp.minimum(lane.dt, dt_to_end)
    clipped = lane.dt >= dt_to_end
    if opts.num_saves > 0:
        last = lane.save_index + opts.saves_per_step - 1
        limit = jnp.where(
            last < opts.num_saves,
            save_ts[jnp.minimum(last, opts.num_saves - 1)] - lane.t,
            jnp.inf,
        )
        save_clip = lax.stop_gradient(limit) < dt
        dt = jnp.where(save_clip, jnp.maximum(limit, 0.0), dt)
        clipped = clipped | save_clip
    # finished lanes step with a harmless dt so that nothing becomes NaN
    dt = jnp.where(active & (dt > 0), dt, 1e-6)

    y1, y_error, stages, f1 = _rk_step(solver.tableau, f, lane.x, lane.f0, dt)
    scale = [
        opts.atol + opts.rtol * jnp.maximum(jnp.abs(a), jnp.abs(b))
        for a, b in zip(lane.x, y1)
    ]
    err = lax.stop_gradient(_rms([e / s for e, s in zip(y_error, scale)]))
    finite = jnp.isfinite(err) & jnp.all(jnp.isfinite(jnp.stack(y1)))
    accept = (err <= 1.0) & finite & active
    factor = jnp.where(
        err == 0,
        alg.factormax,
        alg.safety * inverse_root(jnp.where(err > 0, err, 1.0), order + 1),
    )
    factor = jnp.where(finite, jnp.clip(factor, alg.factormin, alg.factormax), 0.1)
    proposal = lax.stop_gradient(dt) * factor
    # a step shortened for the end or a save time must not shrink the next one
    proposal = jnp.where(
        accept & clipped, jnp.maximum(proposal, lax.stop_gradient(lane.dt)), proposal
    )
    proposal = jnp.minimum(proposal, lane.dt_max)

    # The dense output in the step's normalised time s = theta/dt in [0, 1]: the
    # sample points are constants, and evaluating needs no division. Its
    # coefficients are computed once, here: computed in each branch that uses them
    # (and per evaluation in the root finds) they cost 30-50 % more compile time.
    weights = _dense_weights(solver.interpolation_cls, len(stages))
    coeffs = [
        _dense_coefficients(weights, lane.x, y1, stages, dt, c) for c in range(len(y1))
    ]
    svals = jnp.linspace(0.0, 1.0, alg.event_samples + 1)
    return _Step(dt, dt_to_end, y1, f1, accept, finite, proposal, coeffs, svals)


def _locate_switch(
    lane: _Lane, system: AbstractFilippovSystem, step: _Step, alg: EventDrivenSolver
) -> _Switch:
    """Event location on the accepted step, and the state and mode after it.

    The event function is $s\\dot y$ on side $s$, $F_s - |R|$ in stick. $\\dot y$
    alone has its own cheap interpolation, and the creep forces behind $R$ are
    computed only when some lane of the batch is stuck (`any_stick` is unbatched,
    so this is a real branch even under vmap)."""
    active = ~lane.done
    any_stick = eqxi.unvmap_any(active & (lane.mode == 0))
    modef = lane.mode.astype(lane.t.dtype)
    accept, svals, y1 = step.accept, step.svals, step.y1

    def slide_value(s):
        return modef * _horner(step.coeffs[1], s)

    def find_stick():
        def stick_value(s):
            r = system.switching_force(step.dense(s))
            return jnp.where(
                lane.mode == 0, system.stick_bound - jnp.abs(r), slide_value(s)
            )

        r0 = system.switching_force(lane.x)
        start = jnp.where(
            lane.mode == 0, system.stick_bound - jnp.abs(r0), modef * lane.x[1]
        )
        return _find_event(stick_value, svals, start, alg.root_iterations, accept)

    has_event, s_event = lax.cond(
        any_stick,
        find_stick,
        lambda: _find_event(
            slide_value, svals, modef * lane.x[1], alg.root_iterations, accept
        ),
    )
    s_end = jnp.where(has_event, s_event, 1.0)  # the event, or the step's end
    theta_end = step.dt * s_end

    def at_event():
        x = step.dense(s_end)
        x = (x[0], jnp.zeros_like(x[1]), *x[2:])
        return (x, *system.after_event(x, lane.mode))

    def no_event():
        # placeholders of the same structure, masked by has_event below
        _, mode_shape, kind_shape, _ = jax.eval_shape(at_event)
        return (
            (y1[0], jnp.zeros_like(y1[1]), *y1[2:]),
            lane.mode.astype(mode_shape.dtype),
            jnp.zeros(kind_shape.shape, kind_shape.dtype),
            step.f1,
        )

    # the event state's creep forces and new field, only in steps with an event
    x_event, mode_after, kind, f_event = lax.cond(
        eqxi.unvmap_any(has_event), at_event, no_event
    )
    t_new = lane.t + theta_end
    x_new = tuple(jnp.where(has_event, a, b) for a, b in zip(x_event, y1))
    return _Switch(has_event, s_end, t_new, x_new, x_event, mode_after, kind, f_event)


def _record_saves(lane: _Lane, step: _Step, switch: _Switch, save_ts, opts):
    """The dense output at the save times inside the step (up to the event)."""
    save_index, save_ys = lane.save_index, lane.save_ys
    if opts.num_saves > 0:
        for _ in range(opts.saves_per_step):
            j = jnp.minimum(save_index, opts.num_saves - 1)
            tj = save_ts[j]
            take = step.accept & (save_index < opts.num_saves) & (tj <= switch.t_new)
            s = jnp.clip((tj - lane.t) / step.dt, 0.0, switch.s_end)
            save_ys = _write(save_ys, j, take, _stack(step.dense(s)))
            save_index = save_index + take.astype(save_index.dtype)
    return save_index, save_ys


def _record_event(lane: _Lane, switch: _Switch, opts):
    """The event record: time, state, kind and mode after, while there is room
    (`max_events`; an event past it ends the lane with `max_events_reached`)."""
    overflow = switch.has_event & (lane.num_events >= opts.max_events)
    record = switch.has_event & ~overflow
    ev_t, ev_x, ev_k, ev_m = (
        lane.event_times,
        lane.event_states,
        lane.event_kinds,
        lane.event_modes,
    )
    if opts.record_events:
        i = jnp.minimum(lane.num_events, opts.max_events - 1)
        ev_t = _write(ev_t, i, record, switch.t_new)
        ev_x = _write(ev_x, i, record, _stack(switch.x_event))
        ev_k = _write(ev_k, i, record, switch.kind)
        ev_m = _write(ev_m, i, record, switch.mode_after)
    num_events = lane.num_events + record.astype(lane.num_events.dtype)
    return overflow, record, (ev_t, ev_x, ev_k, ev_m), num_events


def _record_section(
    lane: _Lane,
    system: AbstractFilippovSystem,
    step: _Step,
    switch: _Switch,
    record,
    section: AbstractSection | None,
    transient,
    alg: EventDrivenSolver,
    opts,
):
    """Poincare section points crossed in the step, from `transient` on."""
    sec = (
        lane.section_count,
        lane.section_points,
        lane.section_times,
        lane.section_returns,
        lane.section_last,
    )
    if section is None:
        return sec
    sec_n, sec_x, sec_t, sec_r, sec_last = sec
    if isinstance(section, SystemSection):
        hit = record & system.on_section(switch.x_event, lane.mode, switch.mode_after)
        t_hit, x_hit = switch.t_new, _stack(switch.x_event)
    else:
        dtype = lane.t.dtype
        svals, s_end = step.svals, switch.s_end
        c = jnp.asarray(section.normal, dtype=dtype)
        d = jnp.asarray(section.offset, dtype=dtype)
        height = lambda x: sum(c[i] * x[i] for i in range(len(x))) - d  # noqa: E731
        sthetas = jnp.minimum(svals, lax.stop_gradient(s_end))
        h = height(lax.stop_gradient(step.dense(sthetas)))
        # the step starts at its given state and ends at the one the next step
        # starts from (on an event: ydot = 0 exactly), so no crossing is lost or
        # counted twice at a step boundary
        h = h.at[0].set(height(lane.x))
        h = jnp.where(svals >= s_end, height(lax.stop_gradient(switch.x_new)), h)
        up = (h[:-1] < 0) & (h[1:] >= 0)
        down = (h[:-1] > 0) & (h[1:] <= 0)
        crossing = {1: up, -1: down, 0: up | down}[section.direction]
        hit = jnp.any(crossing) & step.accept
        k_hit = jnp.argmax(crossing)
        sign = jnp.where(up[k_hit], -1.0, 1.0)  # the bracket must go from + to -
        s_hit = _locate_if_any(
            hit,
            lambda s: sign * height(step.dense(s)),
            sthetas,
            sign * h,
            k_hit,
            alg.root_iterations,
        )
        t_hit = lane.t + step.dt * s_hit
        x_hit = _stack(step.dense(s_hit))
    counted = hit & (t_hit >= transient) & (sec_n < opts.num_sections)
    i = jnp.minimum(sec_n, opts.num_sections - 1)
    sec_x = _write(sec_x, i, counted, x_hit)
    sec_t = _write(sec_t, i, counted, t_hit)
    sec_r = _write(sec_r, i, counted, t_hit - sec_last)
    sec_n = sec_n + counted.astype(sec_n.dtype)
    sec_last = jnp.where(hit, t_hit, sec_last)
    return sec_n, sec_x, sec_t, sec_r, sec_last


def _lane_step(
    lane: _Lane,
    system: AbstractFilippovSystem,
    t_end,
    transient,
    num_target,
    save_ts,
    section: AbstractSection | None,
    alg: EventDrivenSolver,
    opts: _Options,
) -> _Lane:
    """One iteration of the loop for one lane: step and control, event location,
    the records (saves, events, section points), then the status."""
    active = ~lane.done
    modef = lane.mode.astype(lane.t.dtype)
    f = lambda x: system.field(x, modef)  # noqa: E731
    step = _take_step(lane, f, t_end, save_ts, alg, opts)
    switch = _locate_switch(lane, system, step, alg)
    save_index, save_ys = _record_saves(lane, step, switch, save_ts, opts)
    overflow, record, events, num_events = _record_event(lane, switch, opts)
    sec_n, sec_x, sec_t, sec_r, sec_last = _record_section(
        lane, system, step, switch, record, section, transient, alg, opts
    )

    # --- status: the end reached, the target count reached, or a failure ---
    accept, finite, proposal = step.accept, step.finite, step.proposal
    num_steps = lane.num_steps + active.astype(jnp.int32)
    reached_end = accept & ~switch.has_event & (step.dt >= step.dt_to_end)
    reached_target = (num_target > 0) & (sec_n >= num_target)
    result = jnp.where(
        active & overflow, RESULTS.max_events_reached._value, lane.result
    )
    out_of_steps = active & ~reached_end & ~reached_target
    out_of_steps = out_of_steps & (num_steps >= opts.max_steps) & (result == 0)
    result = jnp.where(out_of_steps, RESULTS.max_steps_reached._value, result)
    tiny = proposal < 1e-14 * jnp.maximum(1.0, jnp.abs(lane.t))
    too_small = active & ~accept & tiny & (result == 0)
    result = jnp.where(
        too_small,
        jnp.where(
            finite, RESULTS.dt_min_reached._value, RESULTS.nonfinite_state._value
        ),
        result,
    )
    done = lane.done | reached_end | reached_target | (result != 0)

    moved = accept & ~overflow
    keep = lambda new, old: jnp.where(moved, new, old)  # noqa: E731
    has_event = switch.has_event
    f0 = tuple(
        keep(jnp.where(has_event, a, b), c)
        for a, b, c in zip(switch.f_event, step.f1, lane.f0)
    )
    ev_t, ev_x, ev_k, ev_m = events
    return _Lane(
        t=keep(switch.t_new, lane.t),
        x=tuple(keep(a, b) for a, b in zip(switch.x_new, lane.x)),
        f0=f0,
        mode=keep(jnp.where(has_event, switch.mode_after, lane.mode), lane.mode),
        dt=jnp.where(active, proposal, lane.dt),
        dt_max=lane.dt_max,
        done=done,
        result=result,
        num_steps=num_steps,
        num_accepted=lane.num_accepted + accept.astype(jnp.int32),
        num_rejected=lane.num_rejected + (active & ~accept).astype(jnp.int32),
        num_events=num_events,
        save_index=save_index,
        save_ys=save_ys,
        event_times=ev_t,
        event_states=ev_x,
        event_kinds=ev_k,
        event_modes=ev_m,
        section_count=sec_n,
        section_points=sec_x,
        section_times=sec_t,
        section_returns=sec_r,
        section_last=sec_last,
    )


def _init_lane(system, x0, t0, mode0, dt0, save_ts, alg, opts) -> _Lane:
    dtype = x0.dtype
    order = alg.solver.order(None)
    nx = x0.shape[-1]
    # a non-finite lane (passed with throw=False) stops at once with its code; its
    # state is replaced so that nothing computed for it is NaN
    bad = ~jnp.all(jnp.isfinite(x0))
    x = tuple(jnp.where(bad, 0.0, x0[i]) for i in range(nx))
    start = start_mode(system, x)
    # a stick phase given with |R| >= F_s (start_mode would not stick) is left at
    # once: its exit function F_s - |R| would never change sign
    mode = jnp.where((mode0 == 2) | ((mode0 == 0) & (start != 0)), start, mode0)
    mode = mode.astype(jnp.int32)
    # a stuck lane is on Sigma: x2 = 0 with no tangent (a perturbed x2 slides back
    # into stick, so the flow does not depend on it to first order)
    x = (x[0], jnp.where(mode == 0, 0.0, x[1]), *x[2:])
    f = lambda x: system.field(x, mode.astype(dtype))  # noqa: E731
    rate = system.fast_rate(x)
    dt_max = jnp.where((rate > 0) & jnp.isfinite(rate), 2.0 / rate, jnp.inf)
    if alg.dtmax is not None:
        dt_max = jnp.minimum(dt_max, alg.dtmax)
    dt_max = lax.stop_gradient(dt_max.astype(dtype))
    dt = jnp.where(dt0 > 0, dt0, _initial_dt(x, f, order, opts.rtol, opts.atol))
    dt = jnp.minimum(dt, dt_max)
    nan = jnp.asarray(jnp.nan, dtype)
    s = opts.num_saves
    e = opts.max_events if opts.record_events else 0
    n = opts.num_sections
    int_m1 = lambda k: jnp.full((k,), -1, jnp.int32)  # noqa: E731
    zero = jnp.asarray(0, jnp.int32)
    return _Lane(
        t=jnp.asarray(t0, dtype),
        x=x,
        f0=f(x),
        mode=mode,
        dt=jnp.asarray(dt, dtype),
        dt_max=dt_max,
        done=bad,
        result=jnp.where(bad, RESULTS.nonfinite_state._value, 0).astype(jnp.int32),
        num_steps=zero,
        num_accepted=zero,
        num_rejected=zero,
        num_events=zero,
        save_index=zero,
        save_ys=jnp.full((s, nx), nan),
        event_times=jnp.full((e,), nan),
        event_states=jnp.full((e, nx), nan),
        event_kinds=int_m1(e),
        event_modes=int_m1(e),
        section_count=zero,
        section_points=jnp.full((n, nx), nan),
        section_times=jnp.full((n,), nan),
        section_returns=jnp.full((n,), nan),
        section_last=nan,
    )


@eqx.filter_jit
def run_lanes(
    system: AbstractFilippovSystem,
    x0,
    t0,
    t_end,
    mode0,
    dt0,
    transient,
    num_target,
    save_ts,
    section: AbstractSection | None,
    alg: EventDrivenSolver,
    opts: _Options,
    system_per_lane: bool = True,
) -> _Lane:
    """Run a batch of lanes (the leading axis of every argument but `save_ts`,
    `section`, `alg`, `opts`, and of `system` if `system_per_lane`) to completion.
    `mode0 == 2` means "choose by the Filippov rules"."""
    s_axis = 0 if system_per_lane else None
    init = jax.vmap(_init_lane, in_axes=(s_axis, 0, 0, 0, 0, None, None, None))(
        system, x0, t0, mode0, dt0, save_ts, alg, opts
    )
    if opts.num_saves > 0:
        at_start = save_ts[None, :] <= t0[:, None]
        first = jnp.where(at_start[..., None], x0[:, None, :], init.save_ys)
        init = eqx.tree_at(
            lambda lane: (lane.save_ys, lane.save_index),
            init,
            (first, jnp.sum(at_start, axis=1).astype(jnp.int32)),
        )

    step = jax.vmap(_lane_step, in_axes=(0, s_axis, 0, 0, 0, None, None, None, None))

    def cond(lanes):
        return jnp.any(~lanes.done)

    def body(lanes):
        return step(
            lanes,
            system,
            t_end,
            transient,
            num_target,
            save_ts,
            section,
            alg,
            opts,
        )

    final = lax.while_loop(cond, body, init)
    return eqx.tree_at(lambda lane: lane.x, final, jnp.stack(final.x, axis=-1))
