r"""Gradient-based tuning of the wheelset parameters: bounds, general constraints and
target values.

The free parameters $p_i$ are **scaled**, $p_i = o_i + s_i x_i$, by their bounds
($o_i = \ell_i$, $s_i = h_i - \ell_i$: $x_i \in [0, 1]$) or, where a bound is
infinite, by a typical value ($o_i = 0$, $s_i = |p_i|$ at the start unless
`typical=` says otherwise), and the objective by its size at the first start, so that
one tolerance fits parameters as different as $K_s \sim 10^6$ N/m and
$F_s \sim 10^3$ N.

**Bounds are constraints**, not a change of variables: the projected quasi-Newton
method of `jaxwheel._tuning.optimize` (Bertsekas' projected BFGS with an
$\varepsilon$-active set, an Armijo search along the projection arc) reaches an optimum
on a bound exactly and stops by the first-order (KKT) test on the scaled projected
gradient,

$$\lVert P(x - \nabla_x f) - x\rVert_\infty \le \texttt{gtol}.$$

**General constraints** $g_j(p) \ge b_j$, $\le b_j$ or $= b_j$ on any
[`jaxwheel.AbstractObjective`][] (or a function of the parameters), by the augmented
Lagrangian (PHR, LANCELOT's multiplier and penalty updates) whose bound-constrained
subproblems the same method solves; each constraint is reported with its value,
whether it is active and its multiplier.

**Target solves** $J(p) = J^\star$: with one free parameter, a safeguarded Newton
iteration on $J(p) - J^\star$ with $\mathrm{d}J/\mathrm{d}p$ from autodiff (the implicit
function theorem for the solver-defined objectives), kept inside a bracket once a sign
change is seen and falling back to bisection; with several, the least-squares problem
$\min \tfrac12 (J - J^\star)^2$ within the bounds.

Several starts run as one batch under `jax.vmap`; every start is reported. With
`static_at_least_kinetic=True`, $F_s \ge F_k$ is a bound when one of the two is free
and a constraint when both are.
"""

import math
from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.tree_util as jtu
import numpy as np

from .._continuation.lens import Where
from .._misc.custom_types import Float
from .._wheelset.params import check_params, WheelsetParams
from . import optimize as opt
from .objectives import AbstractObjective
from .restore import MAX_RESTORE_EVALUATIONS, restore, violation
from .tune_problem import (
    _check_where,
    _init_batch,
    _Problem,
    _Progress,
    _rows,
    _scaling,
    _step_batch,
)
from .tune_target import (
    _target_1d,
)
from .tune_types import (
    _warn_unconverged,
    Constraint,
    TuneResult,
)


def _static_minus_kinetic(p):
    # a module-level function: one identity for every call (a lambda would be a new
    # static leaf, and recompile the step, each time)
    return p.static_friction - p.kinetic_friction


def tune(
    objective: AbstractObjective,
    params: WheelsetParams,
    where: Where | Sequence[Where],
    *,
    bounds: dict[str, tuple[float, float]] | None = None,
    maximize: bool = False,
    target: float | None = None,
    constraints: Sequence[Constraint] = (),
    starts: Float[np.ndarray, "starts nfree"] | None = None,
    typical: dict[str, float] | None = None,
    objective_scale: float | None = None,
    static_at_least_kinetic: bool = False,
    gtol: float = 1e-6,
    ctol: float = 1e-8,
    target_rtol: float = 1e-10,
    max_steps: int = 100,
    progress: bool = True,
) -> TuneResult:
    r"""Minimise (or maximise) `objective`, or solve `objective = target`, over the
    parameters `where` selects, within `bounds` and subject to `constraints` (module
    docstring).

    **Arguments:**

    - `objective`: an [`jaxwheel.AbstractObjective`][] (built-in or your own).
    - `params`: the starting parameter set; the fields not selected stay fixed.
    - `where`: the tuned `WheelsetParams` fields: a lens (`lambda p:
        (p.static_friction, p.kinetic_friction)`, as for `equinox.tree_at`), a field
        name (`"static_friction"`), or a sequence of names and lenses; the result's
        `free` holds their names, in this order.
    - `bounds`: `{name: (low, high)}` by field name, `high` may be `inf`; default
        `(0, inf)` (every physical parameter is positive). Starts must lie within
        them (on a bound is allowed).
    - `maximize`: maximise instead of minimise.
    - `target`: solve `objective(p) = target` instead (safeguarded Newton for one
        free parameter, bound-constrained least squares for several).
    - `constraints`: [`jaxwheel.Constraint`][]s, e.g.
        `[jw.Constraint(jw.HopfSpeed(), lower=50.0)]`.
    - `starts`: extra starting points, shape `(starts, len(free))`, run with the one
        from `params` as a batch (`jax.vmap`); every start is reported.
    - `typical`: `{name: typical size}` scaling a parameter without two finite
        bounds (default: its start value).
    - `objective_scale`: the objective's size, which `gtol` is relative to (default: its
        magnitude at the first start, 1 if that is 0; give it when the start may
        sit where the objective nearly vanishes).
    - `static_at_least_kinetic`: impose $F_s \ge F_k$.
    - `gtol`: the KKT tolerance on the scaled projected gradient (relative to the
        objective's size at the start, per unit of the scaled parameters); `ctol`:
        the scaled constraint violation; `target_rtol`: a target solve's tolerance,
        relative to `max(|target|, 1)`.
    - `max_steps`: quasi-Newton steps at most (each with a line search; 0
        evaluates the starts only); `progress`: show a progress bar.

    **Returns:** a [`jaxwheel.TuneResult`][]. A start that did not converge gives a
    warning naming the reason and its last projected gradient. A start that stopped
    with its constraints violated is moved onto them (Gauss-Newton steps on the
    violated constraints, `TuneResult.restored`): the point reported meets the
    constraints, and is not claimed optimal.

    **Example:**

    ```python
    res = jw.tune(jw.HopfSpeed(), jw.WheelsetParams(), ["static_friction"],
                  bounds={"static_friction": (1000.0, 2000.0)}, maximize=True)
    res.optimum, res.active_bounds  # 2000 N exactly, (("static_friction", "upper"),)
    jw.tune(jw.HopfSpeed(), jw.WheelsetParams(), "conicity", target=50.0).optimum
    ```
    """
    free = _check_where(params, where)
    bounds = dict(bounds or {})
    typical = dict(typical or {})
    for what, d in (("bounds", bounds), ("typical", typical)):
        for n in d:
            if n not in free:
                raise ValueError(f"{what}: {n!r} is not a free parameter {free}.")
    lo = np.array([float(bounds.get(n, (0.0, math.inf))[0]) for n in free])
    hi = np.array([float(bounds.get(n, (0.0, math.inf))[1]) for n in free])
    if np.any(np.isnan(lo) | np.isnan(hi)) or np.any(lo >= hi):
        raise ValueError(f"bounds must have low < high, got {bounds}.")
    if max_steps < 0:
        raise ValueError(f"max_steps must be >= 0, got {max_steps}.")
    checked = [("gtol", gtol), ("ctol", ctol), ("target_rtol", target_rtol)]
    if objective_scale is not None:
        checked.append(("objective_scale", objective_scale))
    for what, v in checked:
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"{what} must be a positive number, got {v}.")
    if target is not None:
        target = float(target)
        if not math.isfinite(target):
            raise ValueError(f"target must be a finite number, got {target}.")
        if maximize:
            raise ValueError("target and maximize exclude each other.")
    constraints = tuple(constraints)
    for c in constraints:
        if not isinstance(c, Constraint):
            raise TypeError(f"constraints must be jw.Constraint, got {c!r}.")
    params = check_params(jtu.tree_map(lambda a: jnp.asarray(a, float), params))
    if params.batch_shape != ():
        raise ValueError("tune takes one parameter set (use starts= for several).")
    if static_at_least_kinetic:
        fs_free, fk_free = "static_friction" in free, "kinetic_friction" in free
        fk, fs = float(params.kinetic_friction), float(params.static_friction)
        if fs_free and not fk_free:
            i = free.index("static_friction")
            lo[i] = max(lo[i], fk)
        elif fk_free and not fs_free:
            i = free.index("kinetic_friction")
            hi[i] = min(hi[i], fs)
        elif fs_free and fk_free:
            constraints = constraints + (
                Constraint(
                    _static_minus_kinetic,
                    lower=0.0,
                    scale=max(fs, 1.0),
                    name="static_at_least_kinetic",
                ),
            )
        elif fs < fk:
            raise ValueError(
                f"static_at_least_kinetic: F_s = {fs} < F_k = {fk}, and neither is "
                "free."
            )
        if np.any(lo >= hi):
            raise ValueError(
                "static_at_least_kinetic leaves no room within the bounds "
                f"{dict(zip(free, zip(lo.tolist(), hi.tolist())))}."
            )
    p0 = np.array([float(getattr(params, n)) for n in free])
    points = p0[None] if starts is None else np.vstack([p0[None], np.asarray(starts)])
    if points.ndim != 2 or points.shape[1] != len(free):
        raise ValueError(f"starts must have shape (starts, {len(free)}).")
    if not np.all((points >= lo) & (points <= hi)):
        raise ValueError(
            "every start must lie within the bounds "
            f"{dict(zip(free, zip(lo.tolist(), hi.tolist())))}; got {points.tolist()}."
        )
    offset, scale = _scaling(free, lo, hi, p0, typical)
    names = tuple(
        c.name or getattr(c.function, "name", None) or f"c{j}"
        for j, c in enumerate(constraints)
    )
    x0 = (points - offset) / scale
    xlo, xhi = (lo - offset) / scale, (hi - offset) / scale

    def make(fscale, rows, target_value):
        return _Problem(
            objective=objective,
            functions=tuple(c.function for c in constraints),
            base=params,
            offset=jnp.asarray(offset),
            scale=jnp.asarray(scale),
            fscale=jnp.asarray(fscale, float),
            target=jnp.asarray(target_value, float),
            row_of=tuple(r[0] for r in rows),
            row_bound=jnp.asarray([r[1] for r in rows], float),
            row_sign=jnp.asarray([r[2] for r in rows], float),
            row_scale=jnp.asarray([r[3] for r in rows], float),
            free=free,
            sign=-1.0 if maximize else 1.0,
            has_target=target is not None,
        )

    if target is not None and len(free) == 1 and not constraints:
        problem = make(max(abs(target), 1.0), [], target)
        return _target_1d(
            problem,
            x0,
            xlo,
            xhi,
            target,
            target_rtol * max(abs(target), 1.0),
            max_steps,
            progress,
        )
    options = opt.Options(gtol=float(gtol), ctol=float(ctol))
    rows = _rows(constraints, np.ones(len(constraints)))
    equality = jnp.asarray([r[4] for r in rows], bool)
    args = (jnp.asarray(xlo), jnp.asarray(xhi), equality, options)

    def evaluated_at(problem, x):
        # the first step of a fresh state evaluates its point (the step's compiled
        # evaluation; where it fails, the state comes back unevaluated)
        state = _init_batch(problem, jnp.asarray(x), *args)
        return _step_batch(problem, state, *args)

    # the bar's first step includes the compilation, timed apart
    bar = _Progress(max_steps, progress)
    # the sizes: the objective and the constraint functions at the first start, from
    # an unscaled problem of the same structure (no new compilation)
    probe = evaluated_at(
        make(1.0, [(r[0], r[1], r[2], 1.0, r[4]) for r in rows], 0.0), x0
    )
    v0, g0 = float(probe.aux[0][0]), np.asarray(probe.aux[1][0])
    if objective_scale is not None:
        fscale = float(objective_scale)
    elif target is None:
        fscale = abs(v0) if math.isfinite(v0) and v0 != 0 else 1.0
    else:
        fscale = max(abs(target), 1.0)
    rows = _rows(constraints, g0)
    problem = make(fscale, rows, 0.0 if target is None else target)
    state = evaluated_at(problem, x0)
    nstart = points.shape[0]

    def unscaled(x):
        return offset + scale * np.asarray(x)

    def objective_value(st):
        return np.asarray(st.aux[0])

    eq_np = np.asarray(equality)

    def pg(st):
        # the Lagrangian's projected gradient per start (module _optimize), in numpy
        lam, rho, c = np.asarray(st.lam), np.asarray(st.rho)[:, None], np.asarray(st.c)
        shifted = np.where(eq_np, lam - rho * c, np.maximum(lam - rho * c, 0.0))
        grad = np.asarray(st.gf) - np.einsum("sm,smn->sn", shifted, np.asarray(st.jc))
        x = np.asarray(st.x)
        return np.max(np.abs(np.clip(x - grad, xlo, xhi) - x), axis=1, initial=0.0)

    tol_target = target_rtol * fscale

    def target_done(values):
        if target is None:
            return np.zeros(nstart, bool)
        return np.abs(values - target) <= tol_target

    values0 = objective_value(state)
    values = [values0]
    pts = [unscaled(state.x)]
    grads = [pg(state)]
    status = np.asarray(state.status).copy()
    status[(status == opt.RUNNING) & target_done(values0)] = opt.CONVERGED
    for _ in range(max_steps):
        if np.all(status != opt.RUNNING):
            break
        state = eqx.tree_at(
            lambda s: s.status, state, jnp.asarray(status, state.status.dtype)
        )
        state = _step_batch(problem, state, *args)
        new_status = np.asarray(state.status)
        running = status == opt.RUNNING
        v, g = objective_value(state), pg(state)
        values.append(np.where(running, v, np.nan))
        pts.append(unscaled(state.x))
        grads.append(np.where(running, g, np.nan))
        status = np.where(running, new_status, status)
        status[running & (status == opt.RUNNING) & target_done(v)] = opt.CONVERGED
        best_now = np.where(running & np.isfinite(v), problem.sign * v, np.inf)
        bar.update(
            value=float(problem.sign * np.min(best_now)),
            pg=float(np.max(np.where(running, g, 0.0))),
        )
    bar.close()
    status = np.where(status == opt.RUNNING, opt.STEP_LIMIT, status)
    # a start that stopped with its constraints violated is moved onto them
    # (`jaxwheel._tuning.restore`): a point that does not meet its bounds is not
    # reported as the optimum
    tol_feasible = max(100 * ctol, 1e-6)
    restored = np.zeros(nstart, bool)
    restorations = np.zeros(nstart, int)
    if rows:
        restore_bar = []  # made at the first evaluation: most solves need none

        def evaluate_at(x):
            if not restore_bar:
                restore_bar.append(
                    _Progress(
                        MAX_RESTORE_EVALUATIONS,
                        progress,
                        desc="tune: restoring feasibility",
                    )
                )
            evaluated = evaluated_at(problem, x)
            # a failed evaluation returns the unevaluated start (c = 0): not shown
            v = violation(np.asarray(evaluated.c), eq_np)
            v = v[np.asarray(evaluated.evaluated)]
            restore_bar[0].update(violation=float(np.max(v)) if v.size else np.nan)
            return evaluated

        state, restored, restorations = restore(
            evaluate_at, state, xlo, xhi, eq_np, tol_feasible
        )
        for bar_ in restore_bar:
            bar_.close()
        state = eqx.tree_at(
            lambda s: s.evaluations,
            state,
            state.evaluations + jnp.asarray(restorations, state.evaluations.dtype),
        )
    final = objective_value(state)
    gnorm = pg(state)
    reasons = [opt.REASONS[int(s)] for s in status]
    for i in np.flatnonzero(restorations):
        if restored[i]:
            reasons[i] += (
                f"; ended infeasible, restored to the constraints in "
                f"{restorations[i]} evaluations (feasible, not optimal)"
            )
        else:
            reasons[i] += "; ended infeasible, and restoring feasibility failed"
    converged = status == opt.CONVERGED
    if target is not None:
        # a KKT point of the least squares that misses the target
        reached = target_done(final)
        for i in range(nstart):
            if converged[i] and not reached[i]:
                converged[i] = False
                reasons[i] = (
                    "target not attained (a least-squares minimum within the bounds, "
                    f"objective {final[i]:.10g})"
                )
    raw_g, raw_ok = np.asarray(state.aux[1]), np.asarray(state.ok)
    c_all, lam_all = np.asarray(state.c), np.asarray(state.lam)
    rho_all = np.asarray(state.rho)[:, None]
    viol = np.max(
        np.where(eq_np, np.abs(c_all), np.abs(np.minimum(c_all, lam_all / rho_all))),
        axis=1,
        initial=0.0,
    )
    feasible = (viol <= tol_feasible) | restored
    if target is not None:
        score = -np.abs(final - target)
    else:
        score = problem.sign * -final
    score = np.where(np.isfinite(score), score, -np.inf)
    rank = np.lexsort((-score, ~feasible, ~converged))
    best = int(rank[0])
    xb = np.asarray(state.x[best])
    active = []
    for i, n in enumerate(free):
        if xb[i] <= xlo[i]:
            active.append((n, "lower"))
        elif xb[i] >= xhi[i]:
            active.append((n, "upper"))
    lam, rho, cvec = (
        np.asarray(state.lam[best]),
        float(state.rho[best]),
        np.asarray(state.c[best]),
    )
    shifted = np.where(eq_np, lam - rho * cvec, np.maximum(lam - rho * cvec, 0.0))
    ncon = len(constraints)
    cval = raw_g[best] if ncon else np.zeros(0)
    cact = np.zeros(ncon, bool)
    cmul = np.zeros(ncon)
    for k, (j, _, sgn, rscale, eq) in enumerate(rows):
        on = eq or abs(cvec[k]) <= max(100 * ctol, 1e-6) or shifted[k] > 0
        cact[j] |= bool(on)
        # d(optimal objective)/d(bound) in the objective's units (tightening worsens)
        cmul[j] += shifted[k] * fscale / rscale
    best_params = problem.params(state.x[best])
    result = TuneResult(
        params=best_params,
        value=jnp.asarray(final[best]),
        initial_value=jnp.asarray(values0[0]),
        free=free,
        optimum=jnp.asarray([float(getattr(best_params, n)) for n in free]),
        maximize=bool(maximize),
        target=target,
        converged=jnp.asarray(converged),
        reason=tuple(reasons),
        projected_gradient=jnp.asarray(gnorm),
        residual=jnp.asarray(
            final - target if target is not None else np.full(nstart, np.nan)
        ),
        active_bounds=tuple(active),
        constraint_names=names,
        constraint_values=jnp.asarray(cval, float),
        constraint_active=jnp.asarray(cact),
        constraint_multipliers=jnp.asarray(cmul, float),
        # device_put, not jnp.asarray: the shape varies with the steps taken, and
        # jnp.asarray compiles a conversion per shape
        history_values=jax.device_put(np.stack(values, axis=1)),
        history_points=jax.device_put(np.stack(pts, axis=1)),
        history_gradient=jax.device_put(np.stack(grads, axis=1)),
        start_values=jnp.asarray(final),
        start_optima=jnp.asarray(unscaled(state.x)),
        best_start=jnp.asarray(best),
        num_steps=jnp.asarray(state.steps),
        num_evaluations=jnp.asarray(state.evaluations),
        differentiable=jnp.asarray(raw_ok[best]),
        restored=jnp.asarray(restored),
    )
    _warn_unconverged(result)
    return result
