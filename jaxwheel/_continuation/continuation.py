r"""Pseudo-arclength continuation of equilibria, generic in the field and the parameter.

A branch of equilibria $f(x, \mu) = 0$ of any field $f(x, \text{params})$ is followed in
one scalar parameter $\mu$ = `where(params)`, selected by a lens (`where=lambda p:
p.speed`, or its field name `where="speed"`) and set with `equinox.tree_at`, so the
same code continues the wheelset in speed, conicity or friction, or a textbook system
in its own parameters. The kinds of special point and the stop reasons are shared with
the continuation of cycles (`SpecialPoint`, `ContinuationStop`), as are the
step-control fields (`AbstractContinuationAlgorithm`) and the names of the result
(`AbstractBranch`).
"""

from collections.abc import Callable

import equinox as eqx
import jax
import jax.lax as lax
import jax.numpy as jnp
import jax.tree_util as jtu
import numpy as np
import optimistix as optx
from jaxtyping import Array, ArrayLike, Float, Int, PyTree

from .._misc.compile import analysis_jit
from .._misc.traced import traced_numbers
from .lens import as_lens, Where
from .special_points import (
    _defining_residual,
    _near_axis_pair,
    _sorted_eigenvalues,
    hopf_test_function,
)
from .types import (
    AbstractContinuationAlgorithm,
    Branch,
    ContinuationStop,
    Field,
    PseudoArclength,
    SpecialPoint,
)


def lens_mask(params: PyTree, where: Where) -> PyTree:
    """A pytree like `params` of boolean scalars, `True` at the leaf `where` selects.

    The solvers take the lens in this form, as data rather than as a function, so a
    compiled solver serves every parameter: continuing in speed and then in conicity
    does not recompile.
    """
    false = jtu.tree_map(lambda _: False, params)
    return jtu.tree_map(jnp.asarray, eqx.tree_at(as_lens(where, params), false, True))


def set_by_mask(params: PyTree, mask: PyTree, value: ArrayLike) -> PyTree:
    """`params` with the leaf marked in `mask` (see [`jaxwheel.lens_mask`][]) set to
    `value`; the same as `equinox.tree_at(where, params, value)`. Non-float leaves are
    left alone (they cannot be the continued parameter)."""

    def put(leaf, selected):
        if eqx.is_inexact_array(leaf):
            return jnp.where(selected, value, leaf)
        return leaf

    return jtu.tree_map(put, params, mask)


class _Problem(eqx.Module):
    # f with the parameter set: g(x, mu) = f(x, tree_at(where, params, mu)).
    f: Callable = eqx.field(static=True)
    params: PyTree
    mask: PyTree

    def __call__(self, x, mu):
        return self.f(x, set_by_mask(self.params, self.mask, mu))

    def jacobians(self, x, mu):
        return jax.jacfwd(self.__call__, argnums=(0, 1))(x, mu)


def _weights(n: int, theta: Array, dtype) -> Float[Array, " n+1"]:
    return jnp.concatenate(
        [jnp.full((n,), theta / n, dtype=dtype), jnp.array([1 - theta], dtype=dtype)]
    )


def _tangent(problem, x, mu, t_prev, w):
    jx, jmu = problem.jacobians(x, mu)
    n = x.shape[0]
    top = jnp.concatenate([jx, jmu[:, None]], axis=1)
    bordered = jnp.concatenate([top, (w * t_prev)[None, :]], axis=0)
    rhs = jnp.zeros((n + 1,), dtype=x.dtype).at[n].set(1.0)
    t = jnp.linalg.solve(bordered, rhs)
    return t / jnp.sqrt(jnp.sum(w * t * t)), jx


def _hyperplane_residual(u, args):
    # f(x, mu) = 0 on the hyperplane <normal, u> = value: the pseudo-arclength
    # corrector (normal = W t), and a fixed parameter (normal = e_mu) for the initial
    # point and the bound.
    problem, normal, value = args
    return jnp.concatenate([problem(u[:-1], u[-1]), (jnp.dot(normal, u) - value)[None]])


class _Carry(eqx.Module):
    k: Int[Array, ""]
    x: Array
    mu: Array
    t: Array
    ds: Array
    tau: Array
    alpha: Array
    to_bound: Array
    u_bound: Array
    parameter: Array
    states: Array
    eigenvalues: Array
    special_kind: Array
    special_parameter: Array
    special_states: Array
    special_frequency: Array
    special_index: Array
    num_special: Array
    stop: ContinuationStop
    done: Array


def _store_special(c: _Carry, ok, kind, mu, x, omega) -> _Carry:
    room = c.num_special < c.special_kind.shape[0]
    ok = ok & room
    i = jnp.minimum(c.num_special, c.special_kind.shape[0] - 1)

    def put(arr, value):
        return arr.at[i].set(jnp.where(ok, value, arr[i]))

    return eqx.tree_at(
        lambda c: (
            c.special_kind,
            c.special_parameter,
            c.special_states,
            c.special_frequency,
            c.special_index,
            c.num_special,
        ),
        c,
        (
            put(c.special_kind, kind),
            put(c.special_parameter, mu),
            put(c.special_states, x),
            put(c.special_frequency, omega),
            put(c.special_index, c.k - 1),
            c.num_special + ok.astype(c.num_special.dtype),
        ),
    )


def _continuation_impl(
    f,
    x0,
    params,
    mask,
    mu0,
    algorithm: PseudoArclength,
    max_points: int,
    lower,
    upper,
    direction: int,
    max_special: int,
    throw: bool,
) -> Branch:
    alg = algorithm
    n = x0.shape[0]
    dtype = x0.dtype
    cdtype = jnp.result_type(dtype, jnp.complex64)
    problem = _Problem(f, params, mask)
    w = _weights(n, alg.theta, dtype)
    nan = jnp.array(jnp.nan, dtype=dtype)

    def solve(fn, y0, args, solver):
        sol = optx.root_find(
            fn,
            solver,
            y0,
            args=args,
            max_steps=alg.max_newton_steps,
            throw=False,
            adjoint=optx.ImplicitAdjoint(),
        )
        ok = (sol.result == optx.RESULTS.successful) & jnp.all(jnp.isfinite(sol.value))
        return sol.value, ok, sol.stats["num_steps"]

    e_mu = jnp.zeros((n + 1,), dtype=dtype).at[n].set(1.0)
    # The loop's first iteration corrects x0 at fixed mu0 (the same compiled solve as
    # every later step); t = direction * e_mu then orients the first tangent, and the
    # NaN test values disable detection on that first point.
    carry = _Carry(
        k=jnp.array(0),
        x=x0,
        mu=mu0,
        t=float(direction) * e_mu,
        ds=jnp.array(alg.ds, dtype=dtype),
        tau=nan,
        alpha=nan,
        to_bound=jnp.array(False),
        u_bound=jnp.concatenate([x0, mu0[None]]),
        parameter=jnp.full((max_points,), nan),
        states=jnp.full((max_points, n), nan),
        eigenvalues=jnp.full((max_points, n), jnp.nan + 0j, dtype=cdtype),
        special_kind=jnp.full((max_special,), int(SpecialPoint.NONE)),
        special_parameter=jnp.full((max_special,), nan),
        special_states=jnp.full((max_special, n), nan),
        special_frequency=jnp.full((max_special,), nan),
        special_index=jnp.full((max_special,), -1),
        num_special=jnp.array(0),
        stop=ContinuationStop.max_points,
        done=jnp.array(False),
    )

    def refine(c: _Carry, u_new, t_new, alpha_new, fold, hopf) -> _Carry:
        # One traced refinement for both kinds: slot 0 handles a flagged fold, slot
        # 1 a flagged Hopf point.
        u_old = jnp.concatenate([c.x, c.mu[None]])

        def slot(i, c):
            is_fold = i == 0
            s_fold = c.t[n] / (c.t[n] - t_new[n])
            s_hopf = jnp.clip(c.alpha / (c.alpha - alpha_new), 0.0, 1.0)
            s_hopf = jnp.where(jnp.isfinite(s_hopf), s_hopf, 0.5)
            s = jnp.where(is_fold, s_fold, s_hopf)
            u_guess = u_old + s * (u_new - u_old)
            v0 = c.t[:n] + s * (t_new[:n] - c.t[:n])
            v0 = v0 / jnp.linalg.norm(v0)
            jac = jax.jacfwd(problem, argnums=0)(u_guess[:n], u_guess[n])
            eig, vec = jnp.linalg.eig(jac)
            complex_ = eig.imag > 0
            m = jnp.argmin(jnp.where(complex_, jnp.abs(eig.real), jnp.inf))
            q0 = vec[:, m] / jnp.linalg.norm(vec[:, m])
            cr = jnp.where(is_fold, v0, q0.real)
            ci = jnp.where(is_fold, 0.0, q0.imag)
            omega0 = jnp.where(is_fold, 0.0, eig[m].imag)
            z0 = jnp.concatenate([u_guess, cr, ci, omega0[None]])
            z, ok, _ = solve(
                _defining_residual, z0, (problem, cr, ci), alg.refine_solver
            )
            omega = jnp.abs(z[3 * n + 1])
            u = z[: n + 1]
            resolved = 1e-8 * jnp.max(jnp.abs(eig))
            ok = (
                ok
                & jnp.where(is_fold, fold, hopf)
                & jnp.where(
                    is_fold, omega <= resolved, jnp.any(complex_) & (omega > resolved)
                )
                & (jnp.sqrt(jnp.sum(w * (u - u_old) ** 2)) <= 2 * c.ds)
            )
            kind = jnp.where(is_fold, int(SpecialPoint.FOLD), int(SpecialPoint.HOPF))
            return _store_special(
                c, ok, kind, z[n], z[:n], jnp.where(is_fold, nan, omega)
            )

        return lax.fori_loop(0, 2, slot, c)

    def accept(c: _Carry, u_new, num_steps) -> _Carry:
        x_new, mu_new = u_new[:n], u_new[n]
        t_new, jx = _tangent(problem, x_new, mu_new, c.t, w)
        eig = _sorted_eigenvalues(jx)
        tau_new = hopf_test_function(eig)
        alpha_new = _near_axis_pair(eig).real

        fold = c.t[n] * t_new[n] < 0
        hopf = c.tau * tau_new < 0
        c = lax.cond(
            fold | hopf,
            lambda c: refine(c, u_new, t_new, alpha_new, fold, hopf),
            lambda c: c,
            c,
        )

        k = c.k
        full = k + 1 >= max_points
        ds_new = jnp.where(
            (num_steps <= alg.fast_steps) & (k > 0),
            jnp.minimum(c.ds * alg.grow, alg.ds_max),
            c.ds,
        )
        stop = ContinuationStop.where(
            c.to_bound, ContinuationStop.parameter_bound, ContinuationStop.max_points
        )
        return eqx.tree_at(
            lambda c: (
                c.k,
                c.x,
                c.mu,
                c.t,
                c.ds,
                c.tau,
                c.alpha,
                c.parameter,
                c.states,
                c.eigenvalues,
                c.stop,
                c.done,
            ),
            c,
            (
                k + 1,
                x_new,
                mu_new,
                t_new,
                ds_new,
                tau_new,
                alpha_new,
                c.parameter.at[k].set(mu_new),
                c.states.at[k].set(x_new),
                c.eigenvalues.at[k].set(eig),
                stop,
                c.to_bound | full,
            ),
        )

    def head_for_bound(c: _Carry, u_new) -> _Carry:
        # The corrected point overshot a bound: next, correct onto the bound itself,
        # from the linear interpolation.
        mu_new = u_new[n]
        bound = jnp.where(mu_new > upper, upper, lower)
        frac = (bound - c.mu) / (mu_new - c.mu)
        u_old = jnp.concatenate([c.x, c.mu[None]])
        u_bound = (u_old + frac * (u_new - u_old)).at[n].set(bound)
        return eqx.tree_at(
            lambda c: (c.to_bound, c.u_bound), c, (jnp.array(True), u_bound)
        )

    def reject(c: _Carry) -> _Carry:
        ds = c.ds * alg.shrink
        initial = c.k == 0
        small = (ds < alg.ds_min) | c.to_bound | initial
        stop = ContinuationStop.where(
            c.to_bound,
            ContinuationStop.parameter_bound,
            ContinuationStop.step_size_too_small,
        )
        stop = ContinuationStop.where(
            initial, ContinuationStop.initial_point_failed, stop
        )
        return eqx.tree_at(
            lambda c: (c.ds, c.stop, c.done),
            c,
            (ds, ContinuationStop.where(small, stop, c.stop), small),
        )

    def body(c: _Carry) -> _Carry:
        u = jnp.concatenate([c.x, c.mu[None]])
        initial = c.k == 0
        fixed = initial | c.to_bound
        normal = jnp.where(fixed, e_mu, w * c.t)
        u_pred = jnp.where(initial, u, jnp.where(c.to_bound, c.u_bound, u + c.ds * c.t))
        u_new, ok, num_steps = solve(
            _hyperplane_residual,
            u_pred,
            (problem, normal, jnp.dot(normal, u_pred)),
            alg.solver,
        )
        ok = ok & (initial | (jnp.sqrt(jnp.sum(w * (u_new - u) ** 2)) <= 2 * c.ds))
        beyond = ~fixed & ((u_new[n] > upper) | (u_new[n] < lower))
        branch = jnp.where(ok, jnp.where(beyond, 1, 2), 0)
        return lax.switch(
            branch,
            [
                reject,
                lambda c: head_for_bound(c, u_new),
                lambda c: accept(c, u_new, num_steps),
            ],
            c,
        )

    c = lax.while_loop(lambda c: ~c.done, body, carry)

    valid = jnp.arange(max_points) < c.k
    stable = valid & jnp.all(c.eigenvalues.real < 0, axis=1)
    parameter = c.parameter
    if throw:
        parameter = ContinuationStop.initial_point_failed.error_if(parameter, c.k == 0)
    return Branch(
        parameter=parameter,
        states=c.states,
        eigenvalues=c.eigenvalues,
        stable=stable,
        num_points=c.k,
        special_kind=c.special_kind,
        special_parameter=c.special_parameter,
        special_states=c.special_states,
        special_frequency=c.special_frequency,
        special_index=c.special_index,
        num_special=c.num_special,
        stop=c.stop,
    )


_continuation_jit = analysis_jit(_continuation_impl)


def continuation(
    f: Field,
    x0: ArrayLike,
    params: PyTree,
    where: Where,
    algorithm: AbstractContinuationAlgorithm = PseudoArclength(),
    *,
    max_points: int = 200,
    parameter_bounds: tuple[float, float] = (-np.inf, np.inf),
    direction: int = 1,
    max_special: int = 8,
    throw: bool = True,
) -> Branch:
    r"""Continue a branch of equilibria $f(x, \mu) = 0$ in the parameter
    $\mu$ = `where(params)`, detecting and refining folds and Hopf points.

    The first point is $x_0$ corrected by Newton at fixed $\mu_0$ = `where(params)`;
    the branch then leaves in the direction of increasing (`direction=1`) or decreasing
    (`direction=-1`) $\mu$. After each accepted step:

    - a **fold** is flagged when the $\mu$-component of the tangent changes sign;
    - a **Hopf point** is flagged when [`jaxwheel.hopf_test_function`][] changes sign.

    Both are refined by Newton (`algorithm.refine_solver`) on the defining system
    $f(x,\mu) = 0,\ f_x q = i\omega q,\ c^H q = 1$ in real form
    ($q = q_r + iq_i$): from the interpolated eigenvector at a Hopf point, and from
    $q = v_0$ (the tangent's state part), $\omega = 0$ at a fold, where it reduces to
    the Moore-Spence system $f = 0,\ f_x v = 0,\ \langle v_0, v\rangle = 1$.
    Neutral saddles (real $\lambda_i = -\lambda_j$), where the Hopf system has no
    solution with $\omega > 0$, are discarded.

    The run ends at `max_points`, when $\mu$ leaves `parameter_bounds` (the last point
    is then corrected onto the bound), or when the step falls below `ds_min`.

    The whole run is one `jax.lax.while_loop` inside `equinox.filter_jit`: it compiles
    once per (`f`, `algorithm`, shapes, options), and not again for new values of
    `x0`, `params` or `parameter_bounds`, nor for another lens `where` (it enters as
    data, a boolean mask pytree); pass the same `f` object (not a fresh lambda) to
    reuse the compilation.

    **Arguments:**

    - `f`: the field, `f(x, params)` with `x` a 1-D float array.
    - `x0`: an (approximate) equilibrium at `where(params)`.
    - `params`: any pytree of parameters (a `WheelsetParams`, a dict, an array...).
    - `where`: lens selecting the scalar leaf to continue in, as for
      `equinox.tree_at` (`lambda p: p.conicity`), or its field name (`"conicity"`,
      a dict key for a dict).
    - `algorithm`: the continuation method, e.g. [`jaxwheel.PseudoArclength`][].
    - `max_points`: length of the output arrays (including the first point).
    - `parameter_bounds`: `(lower, upper)` for $\mu$.
    - `direction`: `+1` or `-1`, the initial sense of $\mu$.
    - `max_special`: capacity for special points.
    - `throw`: raise if Newton fails at the initial point (otherwise `num_points = 0`
      and `stop` says so).

    **Returns:** a [`jaxwheel.Branch`][].

    **Example:**

    ```python
    import jax.numpy as jnp, jaxwheel as jw
    brusselator = lambda x, p: jnp.array([
        p["a"] - (p["b"] + 1) * x[0] + x[0] ** 2 * x[1],
        p["b"] * x[0] - x[0] ** 2 * x[1],
    ])
    params = {"a": jnp.array(1.0), "b": jnp.array(1.0)}
    branch = jw.continuation(brusselator, jnp.array([1.0, 1.0]), params,
                             lambda p: p["b"], parameter_bounds=(0.0, 3.0))
    # branch.special_parameter[0] == 2.0 (= 1 + a^2), a Hopf point
    ```
    """
    if direction not in (1, -1):
        raise ValueError("direction must be +1 or -1.")
    if max_points < 1 or max_special < 1:
        raise ValueError("max_points and max_special must be positive.")
    if not isinstance(algorithm, PseudoArclength):
        hint = (
            " (it continues cycles: use jaxwheel.continue_cycles)"
            if isinstance(algorithm, AbstractContinuationAlgorithm)
            else ""
        )
        raise NotImplementedError(
            f"{type(algorithm).__name__} is not an algorithm for equilibria{hint}."
        )
    x0 = jnp.asarray(x0, dtype=float)
    if x0.ndim != 1:
        raise ValueError(f"x0 must be a 1-D array, got shape {x0.shape}.")
    params = traced_numbers(params)
    where = as_lens(where, params)
    mu0 = jnp.asarray(where(params), dtype=float)
    if mu0.shape != ():
        raise ValueError(f"where must select a scalar leaf, got shape {mu0.shape}.")
    lower, upper = (jnp.asarray(b, dtype=float) for b in parameter_bounds)
    return _continuation_jit(
        f,
        x0,
        params,
        lens_mask(params, where),
        mu0,
        algorithm,
        max_points,
        lower,
        upper,
        direction,
        max_special,
        throw,
    )
