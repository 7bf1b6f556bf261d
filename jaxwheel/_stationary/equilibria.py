r"""Boundary equilibria and the stuck stationary set."""

import equinox as eqx
import jax.numpy as jnp
import optimistix as optx

from .._misc.custom_types import Scalar, State
from .._wheelset.contact import creep_forces
from .._wheelset.params import check_params, WheelsetParams


def _lateral_creep_at_yaw(psi: Scalar, params: WheelsetParams) -> Scalar:
    x = jnp.stack([jnp.zeros_like(psi), jnp.zeros_like(psi), psi, jnp.zeros_like(psi)])
    return creep_forces(x, params)[1]


def boundary_yaw(
    params: WheelsetParams, *, rtol: float = 1e-13, atol: float = 1e-13
) -> Scalar:
    r"""$\psi^* > 0$ with $2F_y(\xi_x = 0, \xi_y = -\psi^*) = -F_s$.

    On $\Sigma$ at $y = 0$, $\dot\psi = 0$ the only lateral force besides friction is
    $2F_y = -2\psi\,(F_R/\xi_R)/\Psi$, so the side field $f_+$ has its boundary
    equilibrium at $\psi = +\psi^*$ and $f_-$ at $-\psi^*$, and the stuck stationary set
    is $|\psi| \le \psi^*$. Found by `optimistix.Newton` from the linear-creep guess
    $\psi_0 = F_s\Psi/(2C)$, solving in the scaled unknown $\psi/\psi_0$; differentiable
    in the parameters by the implicit function theorem (optimistix's implicit adjoint).
    Requires $F_s < 2\mu N$ (the saturated lateral force), else no such point exists.

    Default parameters: $\psi^* = 5.05937\times10^{-5}$ rad.

    **Arguments:**

    - `params`: a scalar [`jaxwheel.WheelsetParams`][] (vmap for a batch).
    - `rtol`, `atol`: tolerances of the Newton solve (in the scaled unknown).

    **Returns:** $\psi^*$ [rad], a scalar.

    **Example:**

    ```python
    jw.boundary_yaw(jw.WheelsetParams())  # 5.05937e-5
    jax.grad(lambda fs: jw.boundary_yaw(jw.WheelsetParams(static_friction=fs)))(1200.0)
    ```
    """
    params = check_params(params)
    fs = params.static_friction
    scale = jnp.where(
        fs > 0, fs * params.lateral_contact / (2 * params.creep_constant), 1e-6
    )

    def residual(s, p):
        return (
            2 * _lateral_creep_at_yaw(s * scale, p) + p.static_friction
        ) / jnp.maximum(p.static_friction, 1.0)

    solver = optx.Newton(rtol=rtol, atol=atol)
    sol = optx.root_find(residual, solver, jnp.asarray(1.0), args=params, max_steps=64)
    psi = sol.value * scale
    return eqx.error_if(
        psi,
        fs >= 2 * params.adhesion_force,
        "static_friction >= 2 * adhesion_force: the creep force cannot balance the "
        "stick bound, so there is no boundary equilibrium (every psi sticks).",
    )


def boundary_equilibria(params: WheelsetParams) -> tuple[State, State]:
    r"""The boundary equilibria $(0, 0, +\psi^*, 0)$ of $f_+$ and $(0, 0, -\psi^*, 0)$
    of $f_-$, both on $\Sigma$.

    $$x_\pm = (0, 0, \pm\psi^*, 0),\qquad f_\pm(x_\pm) = 0,$$

    with $\psi^*$ from [`jaxwheel.boundary_yaw`][].

    **Arguments:**

    - `params`: a scalar [`jaxwheel.WheelsetParams`][].

    **Returns:** `(x_plus, x_minus)`, two states of shape `(4,)`.

    **Example:**

    ```python
    p = jw.WheelsetParams()
    x_plus, x_minus = jw.boundary_equilibria(p)
    jw.f_plus(0.0, x_plus, p)  # ~ 0
    ```
    """
    psi = boundary_yaw(params)
    zero = jnp.zeros_like(psi)
    x_plus = jnp.stack([zero, zero, psi, zero])
    return x_plus, -x_plus


def stuck_set(params: WheelsetParams) -> tuple[Scalar, Scalar]:
    r"""The yaw interval $[-\psi^*, \psi^*]$ of the stuck stationary set

    $$\{y = \dot y = \dot\psi = 0,\ |2F_y(\xi_x = 0, \xi_y = -\psi)| \le F_s\}.$$

    **Arguments:**

    - `params`: a scalar [`jaxwheel.WheelsetParams`][].

    **Returns:** `(psi_min, psi_max)` $= (-\psi^*, \psi^*)$ [rad].

    **Example:**

    ```python
    lo, hi = jw.stuck_set(jw.WheelsetParams())  # (-5.05937e-5, 5.05937e-5)
    ```
    """
    psi = boundary_yaw(params)
    return -psi, psi
