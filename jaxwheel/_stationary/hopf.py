r"""Hopf points: the nonsmooth criterion $B = 0$ at the boundary equilibria and the
wheelset's first Lyapunov coefficient there (the smooth Hopf point of any field is in
`jaxwheel._stationary.smooth_hopf`, batched Hopf studies along a second parameter
such as conicity in `jaxwheel._stationary.hopf_sweep`).

**The wheelset's two Hopf criteria.** Each side field $f_\pm$ has its boundary
equilibrium $x_\pm = (0, 0, \pm\psi^*, 0)$ on $\Sigma$; it depends on the creep law and
$F_s$ only, not on $V$ or $\lambda$ (there $\xi_x = 0$, $\xi_y = \mp\psi^*$). Following
Zhang, True & Dai (2018), after Zou, Küpper & Beyn (2006), the nonsmooth Hopf point is
the zero of

$$B = \frac{\alpha_+}{\omega_+} + \frac{\alpha_-}{\omega_-},$$

$\alpha_\pm \pm i\omega_\pm$ the critical (complex, largest real part) eigenvalues of
$\partial f_\pm/\partial x$ at $x_\pm$. The model is mirror-symmetric,
$f_-(x) = -f_+(-x)$, so both Jacobians are equal and $B = 2\alpha_+/\omega_+$: $B = 0$
is exactly the smooth Hopf point of $f_+$ at $x_+$ (and of $f_-$ at $x_-$), which is
why its first Lyapunov coefficient is that of $f_+$ at $x_+$.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import optimistix as optx
from jaxtyping import Array, ArrayLike, Complex, Float

from .._continuation.continuation import lens_mask, set_by_mask
from .._continuation.lens import _speed, as_lens, Where
from .._continuation.special_points import _sorted_eigenvalues
from .._engine.solution import RESULTS
from .._misc.compile import analysis_jit
from .._misc.repr import pretty_repr
from .._wheelset.model import mode_field
from .._wheelset.params import check_params, WheelsetParams
from .lyapunov_coefficient import first_lyapunov_coefficient, LyapunovCoefficient


_NUM_SEARCH = 64  # grid points of the sign-change search for the Newton guess
_DEFAULT_SOLVER = optx.Newton(rtol=1e-12, atol=1e-12)


def _conicity(p):
    return p.conicity


def side_field(x: Float[Array, " 4"], args: tuple) -> Float[Array, " 4"]:
    r"""The side field $f_s(x)$, $s = \pm 1$, in the signature `f(x, args)` of the
    continuation, the Hopf location and $l_1$, `args = (params, side)`: the side is
    data, so both sides share a compilation (the one such wrapper of
    [`jaxwheel.mode_field`][])."""
    params, side = args
    return mode_field(x, side, params)


def critical_eigenvalue(eigenvalues: Complex[Array, "... n"]) -> Complex[Array, "..."]:
    r"""The critical eigenvalue $\alpha + i\omega$: among those with
    $\operatorname{Im} > 0$, the one with the largest real part (NaN if all are
    real).

    $$\lambda_c = \operatorname*{arg\,max}_{\lambda:\ \operatorname{Im}\lambda > 0}
      \operatorname{Re}\lambda$$

    **Arguments:**

    - `eigenvalues`: complex array, shape `(..., n)`.

    **Returns:** complex array of shape `(...)`.

    **Example:**

    ```python
    jac_plus, _ = jw.boundary_jacobians(jw.WheelsetParams())
    jw.critical_eigenvalue(jnp.linalg.eigvals(jac_plus))  # alpha + i omega of f_+
    ```
    """
    complex_ = eigenvalues.imag > 0
    k = jnp.argmax(jnp.where(complex_, eigenvalues.real, -jnp.inf), axis=-1)
    lam = jnp.take_along_axis(eigenvalues, k[..., None], axis=-1)[..., 0]
    return jnp.where(jnp.any(complex_, axis=-1), lam, jnp.nan)


def _critical_ratio(jac: Float[Array, "n n"]) -> Float[Array, ""]:
    lam = critical_eigenvalue(jnp.linalg.eigvals(jac))
    return lam.real / lam.imag


def _boundary_equilibria(params: WheelsetParams):
    # The boundary equilibria with psi* in closed form. On Sigma at y = psidot = 0,
    # xi_x = 0 and 2 F_y = -2 F_R(psi/Psi); the cubic law is
    # F_R = mu N (1 - (1 - u/3)^3) for u < 3, so F_R = F_s/2 gives
    # u* = 3 (1 - (1 - F_s/(2 mu N))^(1/3)), psi* = u* Psi mu N / C. Equal to
    # jaxwheel.boundary_equilibria (tested) without an inner Newton solve inside the
    # Hopf residuals, which halves their compile time; NaN if F_s >= 2 mu N.
    a = params.static_friction / (2 * params.adhesion_force)
    u = -3 * jnp.expm1(jnp.log1p(-a) / 3)
    psi = u * params.lateral_contact * params.adhesion_force / params.creep_constant
    zero = jnp.zeros_like(psi)
    x_plus = jnp.stack([zero, zero, psi, zero])
    return x_plus, -x_plus


def _jacobians_at(x_plus, x_minus, params):
    return (
        jax.jacfwd(side_field)(x_plus, (params, 1.0)),
        jax.jacfwd(side_field)(x_minus, (params, -1.0)),
    )


def boundary_jacobians(
    params: WheelsetParams,
) -> tuple[Float[Array, "4 4"], Float[Array, "4 4"]]:
    r"""The Jacobians of the side fields at their boundary equilibria.

    $$J_\pm = \frac{\partial f_\pm}{\partial x}(x_\pm),\qquad
      x_\pm = (0, 0, \pm\psi^*, 0)$$

    ($\psi^*$ in closed form from the cubic creep law; equal to
    [`jaxwheel.boundary_yaw`][]). `params` is not validated here.

    **Arguments:**

    - `params`: a [`jaxwheel.WheelsetParams`][].

    **Returns:** `(J_plus, J_minus)`, each of shape `(4, 4)`.

    **Example:**

    ```python
    j_plus, j_minus = jw.boundary_jacobians(jw.WheelsetParams(speed=44.0))
    jnp.linalg.eigvals(j_plus)  # equal to those of j_minus (mirror symmetry)
    ```
    """
    return _jacobians_at(*_boundary_equilibria(params), params)


def boundary_hopf_function(params: WheelsetParams) -> Float[Array, ""]:
    r"""$B = \alpha_+/\omega_+ + \alpha_-/\omega_-$ at the boundary equilibria
    (module docstring). $B < 0$: both boundary equilibria are linearly stable foci;
    differentiable in every parameter (through $\psi^*$ and the eigenvalues). Meant
    for inner loops: `params` is not validated here (NaN for invalid values).

    $$B = \frac{\alpha_+}{\omega_+} + \frac{\alpha_-}{\omega_-}$$

    **Arguments:**

    - `params`: a [`jaxwheel.WheelsetParams`][].

    **Returns:** $B$, a scalar (NaN if a Jacobian has no complex pair).

    **Example:**

    ```python
    speeds = jnp.linspace(40.0, 50.0, 11)
    p = jw.WheelsetParams()
    b = jax.vmap(lambda v: jw.boundary_hopf_function(p.replace(speed=v)))(speeds)
    # changes sign at V_H = 44.3788 m/s
    ```
    """
    jac_plus, jac_minus = boundary_jacobians(params)
    return _critical_ratio(jac_plus) + _critical_ratio(jac_minus)


@pretty_repr
class BoundaryHopf(eqx.Module):
    r"""The nonsmooth Hopf point $B = 0$ of the wheelset.

    **Fields:**

    - `parameter`: value of the located parameter (`where(params)`) at $B = 0$.
    - `params`: the parameters with that value set (with the start value where the
      location failed).
    - `x_plus`, `x_minus`: the boundary equilibria there.
    - `eigenvalues_plus`, `eigenvalues_minus`: of each side's Jacobian, by decreasing
      real part.
    - `frequency`: $\omega_+$ [rad/s].
    - `result`: a [`jaxwheel.RESULTS`][].

    **Example:**

    ```python
    hopf = jw.boundary_hopf(jw.WheelsetParams(), search=(1.0, 1000.0))
    hopf.parameter, hopf.frequency  # 44.3788 m/s, 29.2733 rad/s
    ```
    """

    parameter: Float[Array, ""]
    params: WheelsetParams
    x_plus: Float[Array, " 4"]
    x_minus: Float[Array, " 4"]
    eigenvalues_plus: Complex[Array, " 4"]
    eigenvalues_minus: Complex[Array, " 4"]
    frequency: Float[Array, ""]
    result: RESULTS


def _grid(search: tuple[float, float], num: int, dtype) -> Float[Array, " num"]:
    lo, hi = search
    if lo > 0 and hi > 0:
        return jnp.geomspace(lo, hi, num, dtype=dtype)
    return jnp.linspace(lo, hi, num, dtype=dtype)


def _locate(test, params, mask, guess, search, num_search, solver, max_steps):
    # Zero of test(params) in the parameter marked by `mask` (a lens as data): Newton
    # from `guess`, or from the linear interpolation at the first sign change over a
    # grid of `search`.
    dtype = jnp.result_type(float)
    found = jnp.array(True)
    options = {}
    if search is not None:
        grid = _grid(search, num_search, dtype)
        frozen = jax.lax.stop_gradient(params)
        values = jax.vmap(lambda v: test(set_by_mask(frozen, mask, v)))(grid)
        change = values[:-1] * values[1:] < 0
        i = jnp.argmax(change)
        found = jnp.any(change)
        v0, v1, b0, b1 = grid[i], grid[i + 1], values[i], values[i + 1]
        guess = jnp.where(found, v0 - b0 * (v1 - v0) / (b1 - b0), guess)
        # Newton's iterates stay in the search interval (optx.Newton clips them), so a
        # lane without a root cannot wander to invalid parameter values.
        options = dict(lower=jnp.asarray(search[0]), upper=jnp.asarray(search[1]))
    guess = jax.lax.stop_gradient(guess)

    def residual(v, p):
        # In a vmapped solve the loop body also runs on lanes that have already
        # stopped, possibly at a NaN iterate; evaluate those at the start value so
        # that runtime checks inside a user's `test` do not fire for them.
        v = jnp.where(jnp.isfinite(v), v, guess)
        return test(set_by_mask(p, mask, v))

    sol = optx.root_find(
        residual,
        solver,
        guess,
        args=params,
        options=options,
        max_steps=max_steps,
        throw=False,
        adjoint=optx.ImplicitAdjoint(),
    )
    converged = (sol.result == optx.RESULTS.successful) & jnp.isfinite(sol.value)
    result = RESULTS.where(
        found,
        RESULTS.where(converged, RESULTS.successful, RESULTS.root_find_failed),
        RESULTS.no_sign_change,
    )
    return jnp.where(result == RESULTS.successful, sol.value, jnp.nan), result


def _raise_if_failed(point):
    # `throw` of the Hopf entries, applied outside their kernels: its host callback
    # was the last in boundary_hopf's, and JAX does not cache a kernel holding one
    # (smooth_hopf's still holds others)
    parameter = point.result.error_if(
        point.parameter, point.result != RESULTS.successful
    )
    return eqx.tree_at(lambda h: h.parameter, point, parameter)


def _check_search(search):
    if search is None:
        return None
    lo, hi = (float(s) for s in search)
    if not lo < hi:
        raise ValueError(f"search must be (low, high) with low < high, got {search}.")
    return lo, hi


def _boundary_hopf_impl(params, guess, mask, search, num_search, solver, max_steps):
    value, result = _locate(
        boundary_hopf_function,
        params,
        mask,
        guess,
        search,
        num_search,
        solver,
        max_steps,
    )
    # Where the location failed, report at the start value (a valid parameter set).
    p = set_by_mask(params, mask, jnp.where(jnp.isfinite(value), value, guess))
    x_plus, x_minus = _boundary_equilibria(p)
    jac_plus, jac_minus = _jacobians_at(x_plus, x_minus, p)
    eig_plus = _sorted_eigenvalues(jac_plus)
    return BoundaryHopf(
        parameter=value,
        params=p,
        x_plus=x_plus,
        x_minus=x_minus,
        eigenvalues_plus=eig_plus,
        eigenvalues_minus=_sorted_eigenvalues(jac_minus),
        frequency=critical_eigenvalue(eig_plus).imag,
        result=result,
    )


_boundary_hopf = analysis_jit(_boundary_hopf_impl)


def boundary_hopf(
    params: WheelsetParams,
    where: Where = _speed,
    *,
    guess: ArrayLike | None = None,
    search: tuple[float, float] | None = None,
    num_search: int = _NUM_SEARCH,
    solver: optx.AbstractRootFinder = _DEFAULT_SOLVER,
    max_steps: int = 64,
    throw: bool = True,
) -> BoundaryHopf:
    r"""Locate the nonsmooth Hopf point $B = 0$ (module docstring) in the parameter
    `where(params)` (the speed by default) by Newton's method (`optimistix`).

    $$B(\mu_H) = \frac{\alpha_+}{\omega_+} + \frac{\alpha_-}{\omega_-} = 0,
      \qquad \mu = \texttt{where(params)}$$

    The result is differentiable in every other parameter by the implicit function
    theorem (`optimistix.ImplicitAdjoint`):
    $\partial V_H/\partial\theta = -B_\theta/B_V$, exact, through $\psi^*(\theta)$ and
    the eigenvalue derivatives. Default parameters: $V_H = 44.37880$ m/s with
    eigenvalues $\pm 29.2733i$, $-409.745$, $-501.463$.

    **Arguments:**

    - `params`: the wheelset parameters (other values held fixed).
    - `where`: lens of the located parameter, or its field name (`"conicity"`).
    - `guess`: Newton's start (default: the current `where(params)`).
    - `search`: `(low, high)`: start instead from the first sign change of $B$ over
      `num_search` points (geometric spacing if both are positive), and keep Newton's
      iterates in that interval - robust for sweeps. Without it Newton is
      unconstrained and fails (NaN) if it wanders to invalid values (e.g. $V \le 0$).
    - `solver`, `max_steps`: the root finder.
    - `throw`: raise on failure; otherwise `result` says and `parameter` is NaN.

    **Returns:** a [`jaxwheel.BoundaryHopf`][].

    **Example:**

    ```python
    hopf = jw.boundary_hopf(jw.WheelsetParams(), search=(1.0, 1000.0))
    hopf.parameter  # 44.3788 m/s
    dvdfs = jax.grad(lambda fs: jw.boundary_hopf(
        jw.WheelsetParams(static_friction=fs), guess=44.0).parameter)(1200.0)
    ```
    """
    where = as_lens(where, params)
    if guess is None:
        guess = where(params)
    guess = jnp.asarray(guess, dtype=float)
    # the checks outside the kernel: raised now for concrete values, in the caller's
    # program under its jit, and no host callback in the kernel (JAX does not write
    # a kernel holding one to the compilation cache)
    hopf = _boundary_hopf(
        check_params(params),
        guess,
        lens_mask(params, where),
        _check_search(search),
        num_search,
        solver,
        max_steps,
    )
    return _raise_if_failed(hopf) if throw else hopf


@analysis_jit
def _boundary_lyapunov_coefficient(params, side):
    params = check_params(params)
    x_plus, x_minus = _boundary_equilibria(params)
    x = jnp.where(side > 0, x_plus, x_minus)
    return first_lyapunov_coefficient(side_field, x, (params, side))


def boundary_lyapunov_coefficient(
    params: WheelsetParams, side: int = 1
) -> LyapunovCoefficient:
    r"""First Lyapunov coefficient of the side field $f_\pm$ at its boundary
    equilibrium $x_\pm$ (`side=+1` or `-1`), by
    [`jaxwheel.first_lyapunov_coefficient`][].

    Meaningful at the nonsmooth Hopf point (`boundary_hopf(...).params`), where
    $B = 0$ makes $x_\pm$ a Hopf point of $f_\pm$. By the mirror symmetry
    $f_-(x) = -f_+(-x)$ both sides give the same value (the mirror maps $q \to -q$,
    which leaves $\langle q, q\rangle$ and $l_1$ unchanged). The normalisation is
    $\langle q, q\rangle = 1$ in the SI state $[y, \dot y, \psi, \dot\psi]$ (m, m/s,
    rad, rad/s); the sign is normalisation-free. The damper law enters through
    $F_\mu''(0) = -(F_s - F_k)\alpha^2$, the creep law through its curvature at
    $\xi_R = \psi^*/\Psi$. Both sides share one compilation. The value is that of
    Kuznetsov's formula (see [`jaxwheel.first_lyapunov_coefficient`][]) for
    $f_\pm(\cdot)$ at $x_\pm$.

    **Arguments:**

    - `params`: a scalar [`jaxwheel.WheelsetParams`][], usually at the Hopf point.
    - `side`: +1 ($f_+$ at $x_+$) or -1 ($f_-$ at $x_-$).

    **Returns:** a [`jaxwheel.LyapunovCoefficient`][].

    **Example:**

    ```python
    hopf = jw.boundary_hopf(jw.WheelsetParams(), search=(1.0, 1000.0))
    lc = jw.boundary_lyapunov_coefficient(hopf.params)
    jw.criticality(lc.l1)
    ```
    """
    if side not in (1, -1):
        raise ValueError(f"side must be +1 or -1, got {side}.")
    return _boundary_lyapunov_coefficient(params, jnp.asarray(float(side)))
