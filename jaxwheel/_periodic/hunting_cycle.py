r"""The hunting cycle at a given speed as a differentiable function of the parameters.

The cycle is a fixed point $z^*(p)$ of the $k$-th return map, $F(z, p) = P^k(z; p) - z
= 0$, found by Newton's method with the Jacobian $D_zP^k$ from forward mode through
the event-driven flow. Its derivatives follow from the implicit function theorem,

$$\frac{\partial z^*}{\partial p} = -(D_zP^k - I)^{-1}\,\partial_p P^k,$$

and a quantity $q(z, p)$ measured along one period (the period $T$, the amplitude,
the stick time) has $\mathrm{d}q/\mathrm{d}p = q_z\,\partial z^*/\partial p + q_p$.
When the cycle is differentiated, every Newton evaluation carries three state and
fourteen parameter tangents, so the last one, at the converged point, gives both.
They are contracted with the parameter tangent, which is linear: so `jax.jvp`,
`jax.jacfwd` and `jax.grad` all work, under `jit` and `vmap`.

The derivative exists while $D_zP^k - I$ is invertible (no fold of cycles: its
smallest singular value `condition` is reported) and the event sequence is
structurally stable (no grazing, no crossing-sliding: the smallest relative margin
$|sR - F_s|/F_s$ at the arrivals on $\Sigma$ is reported as `arrival_margin`). Where
either vanishes `differentiable` is False and the derivative is not meaningful.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.tree_util as jtu
import numpy as np
from jaxtyping import Complex

from .._engine.poincare import _run_section
from .._engine.sections import SystemSection
from .._engine.simulate import as_results
from .._engine.solution import RESULTS
from .._misc.autodiff import leaf_basis, tangent_vector
from .._misc.compile import analysis_jit
from .._misc.custom_types import Array, ArrayLike, Bool, Float, Int
from .._misc.repr import pretty_repr
from .._misc.traced import as_float_leaves, traced_float, traced_numbers
from .._wheelset.params import check_params, WheelsetParams
from .shooting import _Z, newton, Shooting


_DEFAULT_STATE = (0.01, 0.0, 0.0, 0.0)
_MARGIN = 1e-6  # relative arrival margin below which the event sequence may change
_CONDITION = 1e-6  # smallest singular value of DP - I below which we call it a fold


@pretty_repr
class HuntingCycle(eqx.Module):
    r"""Result of [`jaxwheel.hunting_cycle`][] (leading `*batch` axes under `vmap`).

    **Fields:**

    - `point`: the first section point $z^* = (y, \psi, \dot\psi)$ of the cycle on
        $\{\dot y = 0, y \ge 0\}$ reached from $\dot y > 0$.
    - `amplitude`: the largest lateral displacement $y$ over the $k$ section points
        [m] (for $k = 1$, $y$ at the section: the cycle's peak).
    - `period`: $T$ [s]; `stick_time`: total stick time per period [s];
        `num_stick`: stick segments per period.
    - `map_jacobian`, `map_multipliers`: $D_zP^k$ and its eigenvalues.
    - `condition`: smallest singular value of $D_zP^k - I$ (0 at a fold).
    - `arrival_margin`: $\min |sR - F_s|/F_s$ over the arrivals on $\Sigma$
        (0 at a crossing-sliding bifurcation).
    - `residual`: $\max_i |F_i|$; `newton_steps`: Newton steps taken; `result`: a
        [`jaxwheel.RESULTS`][] (`converged` is `result == successful`).
    - `differentiable`: converged, `condition` and `arrival_margin` above 1e-6, so
        that the derivatives are meaningful.

    It is the JAX part of a [`jaxwheel.PeriodicOrbit`][], with the same names and
    meanings: `orbit.cycle` is the `HuntingCycle` of a host-analysed orbit (the same
    damped Newton of `jaxwheel._periodic.shooting` finds both).

    `amplitude`, `period` and `stick_time` (and `point`) carry derivatives in the
    parameters (module docstring); the other fields do not.

    **Example:**

    ```python
    cycle = jw.hunting_cycle(jw.WheelsetParams(speed=50.0))
    cycle.period, cycle.stick_time, bool(cycle.differentiable)
    jnp.abs(cycle.map_multipliers)  # all < 1: a stable cycle
    ```
    """

    point: Float[Array, "*batch 3"]
    amplitude: Float[Array, "*batch"]
    period: Float[Array, "*batch"]
    stick_time: Float[Array, "*batch"]
    num_stick: Int[Array, "*batch"]
    map_jacobian: Float[Array, "*batch 3 3"]
    map_multipliers: Complex[Array, "*batch 3"]
    condition: Float[Array, "*batch"]
    arrival_margin: Float[Array, "*batch"]
    residual: Float[Array, "*batch"]
    newton_steps: Int[Array, "*batch"]
    result: RESULTS
    differentiable: Bool[Array, "*batch"]

    @property
    def converged(self) -> Bool[Array, "*batch"]:
        """Newton converged (`result == RESULTS.successful`)."""
        return self.result == RESULTS.successful


def _solve(params, guess, k, sh, dparams=None):
    u0 = jnp.concatenate([guess, jnp.zeros((1,), guess.dtype)])
    e_mu = jnp.zeros((4,), guess.dtype).at[3].set(1.0)
    sol = newton(u0, e_mu, 0.0, params, None, k, sh, dparams=dparams)
    ev = sol.eval
    info = (
        jnp.max(jnp.abs(ev.residual)),
        ev.jacobian[:, :3],
        sol.steps.astype(guess.dtype),
        sol.result.astype(guess.dtype),
        ev.num_stick.astype(guess.dtype),
        ev.closeness,
    )
    return (sol.u[:3], ev.period, ev.amplitude, ev.stick_time), info, ev.columns


def _cycle(params, guess, k, sh):
    r"""Newton's solution and its measures, with the implicit derivatives in
    `params` (module docstring); `guess` is not differentiated."""

    # the options' arrays (traced tolerances) enter as an argument, not closed over:
    # a custom_jvp rule must not capture the tracers of an enclosing jit
    options, static = eqx.partition(sh, eqx.is_array)

    @jax.custom_jvp
    def cycle(p, guess, options):
        return _solve(p, guess, k, eqx.combine(options, static))[:2]

    @cycle.defjvp
    def _jvp(primals, tangents):
        (p, guess, options), (dp, _, _) = primals, tangents
        sh = eqx.combine(options, static)
        # every Newton evaluation carries the three state directions of z and one
        # per parameter leaf, so the last one (at the solution) gives the columns:
        # one integration with tangents in the differentiated program, not a
        # Newton's and then a period's (`jax.grad` of the amplitude compiles 33004
        # optimised HLO instructions against 49071)
        values, info, cols = _solve(p, guess, k, sh, dparams=leaf_basis(p))
        z = values[0]
        cols_z = [c[..., :3] for c in cols]
        cols_p = [c[..., 3:] for c in cols]
        v = tangent_vector(dp).astype(z.dtype)
        dz = -jnp.linalg.solve(cols_z[0], cols_p[0] @ v)
        dq = tuple(cz @ dz + cp @ v for cz, cp in zip(cols_z[1:], cols_p[1:]))
        zeros = jtu.tree_map(jnp.zeros_like, info)
        return (values, info), ((dz,) + dq, zeros)

    return cycle(params, guess, options)


@analysis_jit
def _hunting_cycle(params, guess, x0, transient, k, sh: Shooting):
    if guess is None:
        _, lanes = _run_section(
            jax.lax.stop_gradient(params),
            x0,
            transient=transient,
            n_points=k,
            t_max=transient + 50.0 + 2.0 * k,
            rtol=1e-8,
            atol=1e-8,
            solver=sh.solver,
            section=SystemSection(),
            max_steps=sh.max_steps,
            max_events=sh.max_steps,  # a limit only (no record): one per step at most
            throw=False,
            t0=0.0,
            check=False,  # hunting_cycle checked them
        )
        x = lanes.section_points[0, 0]
        guess = jnp.where(jnp.isfinite(x), x, 0.0)[_Z]
    (z, period, amplitude, stick), info = _cycle(
        params, jax.lax.stop_gradient(guess), k, sh
    )
    residual, a, it, code, num_stick, margin = map(jax.lax.stop_gradient, info)
    mult = jnp.linalg.eigvals(a + jnp.eye(3))
    mult = mult[jnp.argsort(-jnp.abs(mult))]
    code = code.astype(jnp.int32)
    result = as_results(code)
    return cycle_result(
        point=z,
        amplitude=amplitude,
        period=period,
        stick_time=stick,
        num_stick=num_stick.astype(jnp.int32),
        map_jacobian=a + jnp.eye(3),
        map_multipliers=mult,
        arrival_margin=margin,
        residual=residual,
        newton_steps=it.astype(jnp.int32),
        result=result,
    )


def cycle_result(*, map_jacobian, arrival_margin, result, **fields) -> HuntingCycle:
    """A [`jaxwheel.HuntingCycle`][] with `condition` and `differentiable` derived
    from the map Jacobian, the arrival margin and the result (the one definition,
    for `hunting_cycle` and `PeriodicOrbit.cycle`)."""
    n = map_jacobian.shape[-1]
    condition = jnp.linalg.svd(map_jacobian - jnp.eye(n), compute_uv=False)[..., -1]
    converged = result == RESULTS.successful
    return HuntingCycle(
        map_jacobian=map_jacobian,
        arrival_margin=arrival_margin,
        result=result,
        condition=condition,
        differentiable=converged
        & (condition > _CONDITION)
        & (arrival_margin > _MARGIN),
        **fields,
    )


def hunting_cycle(
    params: WheelsetParams,
    guess: Float[ArrayLike, " 3"] | Float[ArrayLike, " 4"] | None = None,
    *,
    transient: float = 20.0,
    k: int = 1,
    shooting: Shooting = Shooting(),
) -> HuntingCycle:
    r"""The period-$k$ cycle at `params` (speed included) and its differentiable
    measures (module docstring).

    Newton's method on $P^k(z) - z = 0$ starts from `guess`: section coordinates
    $(y, \psi, \dot\psi)$, or a state of 4 from which the motion is simulated for
    `transient` seconds and its $k$-th section point taken (as in
    [`jaxwheel.periodic_orbit`][]; the default state is $(0.01, 0, 0, 0)$).
    Everything runs in JAX: `jax.jit`, `jax.vmap` over stacked parameters,
    `jax.grad` and `jax.jacfwd` of `amplitude`, `period`, `stick_time` and `point`
    in the parameters (the guess is not differentiated).

    **Arguments:**

    - `params`: the wheelset parameters.
    - `guess`, `transient`: where Newton starts.
    - `k`: returns per period.
    - `shooting`: integrator tolerances (1e-10 by default: the Jacobian, and so the
        derivatives, are accurate to about 1e-6 relative) and Newton options.

    **Returns:** a [`jaxwheel.HuntingCycle`][]; check `converged` and
    `differentiable`.

    **Example:**

    ```python
    p = jw.WheelsetParams(speed=50.0)
    cycle = jw.hunting_cycle(p)
    cycle.amplitude, cycle.period  # ~22.4 mm, ~0.194 s
    jax.grad(lambda fs: jw.hunting_cycle(p.replace(static_friction=fs)).amplitude)(
        1200.0
    )
    ```
    """
    if int(k) < 1:
        raise ValueError(f"k must be a positive integer, got {k}.")
    if not np.isfinite(transient) or transient < 0:
        raise ValueError(f"transient must be finite and >= 0, got {transient}.")
    params = check_params(as_float_leaves(params))
    # traced: a new transient or tolerance reuses the compiled kernel
    transient = traced_float(transient)
    shooting = traced_numbers(shooting)
    guess = jnp.asarray(_DEFAULT_STATE if guess is None else guess, dtype=float)
    if guess.shape[-1:] not in ((3,), (4,)):
        raise ValueError(
            "guess must be section coordinates (y, psi, psidot) or a state of 4, got "
            f"shape {guess.shape}."
        )
    if guess.shape[-1] == 4:
        return _hunting_cycle(params, None, guess, transient, int(k), shooting)
    x0 = jnp.asarray(_DEFAULT_STATE, dtype=float)
    return _hunting_cycle(params, guess, x0, transient, int(k), shooting)
