"""Wheel-rail kinematics and the Vermeulen-Johnson creep-force law."""

import jax.numpy as jnp

from .._misc.custom_types import Array, Scalar, State
from .coefficients import _coefficients, Coefficients
from .params import WheelsetParams


_SATURATION_U = 3.0  # u = C xi_R / (mu N) at which the cubic law reaches mu N


def creepages(x: State, params: WheelsetParams) -> tuple[Scalar, Scalar]:
    r"""Longitudinal and lateral creepages from linear kinematics.

    $$\xi_x = \frac{a\dot\psi}{V} + \frac{\lambda y}{r_0},\qquad
      \xi_y = \frac{\dot y}{V} - \psi$$

    (docs/model.md: the extracted paper lost the $a\dot\psi/V$ term.)

    **Arguments:**

    - `x`: the state `[y, ydot, psi, psidot]`, shape `(..., 4)`.
    - `params`: a [`jaxwheel.WheelsetParams`][].

    **Returns:** `(xi_x, xi_y)`, each of shape `x.shape[:-1]`.

    **Example:**

    ```python
    xi_x, xi_y = jw.creepages(jnp.array([0.001, 0.0, 1e-4, 0.0]), jw.WheelsetParams())
    # xi_x = lambda y / r0 = 3.28e-4, xi_y = -psi = -1e-4
    ```
    """
    c = _coefficients(params)
    return _creepage_parts(x[..., 0], x[..., 1], x[..., 2], x[..., 3], c)


def _creepage_parts(y, ydot, psi, psidot, c: Coefficients):
    return c.a_over_v * psidot + c.lambda_over_r0 * y, c.inv_v * ydot - psi


def _ratio_scaled(sx, sy, c: Coefficients):
    # F_R/xi_R from the scaled creepages sx = xi_x/Phi, sy = xi_y/Psi. 1/sqrt has an
    # infinite derivative at 0: it is evaluated only where s > 0 so that forward and
    # reverse derivatives are finite (zero) at zero creepage.
    s = sx * sx + sy * sy
    positive = s > 0
    inv_xi_r = jnp.where(positive, 1 / jnp.sqrt(jnp.where(positive, s, 1.0)), 0.0)
    u = c.c_over_mun * s * inv_xi_r
    cubic = c.c * (1 - u * (1 / 3) + u * u * (1 / 27))
    return jnp.where(u >= _SATURATION_U, c.mun * inv_xi_r, cubic)


def creep_force_ratio(xi_x: Array, xi_y: Array, params: WheelsetParams) -> Scalar:
    r"""$F_R/\xi_R$ of the Vermeulen-Johnson law, finite at zero creepage.

    With $\xi_R = \sqrt{(\xi_x/\Phi)^2 + (\xi_y/\Psi)^2}$ and $u = C\xi_R/(\mu N)$:

    $$\frac{F_R}{\xi_R} = C\left(1 - \frac{u}{3} + \frac{u^2}{27}\right)\ (u < 3),
      \qquad \frac{F_R}{\xi_R} = \frac{\mu N}{\xi_R}\ (u \ge 3).$$

    The limit at $\xi_R \to 0$ is $C$. The square root is guarded so that the value and
    all derivatives are finite (no NaN) at $\xi_R = 0$; the law itself has a cone there
    (the $u/3$ term), so second derivatives jump across it.

    **Arguments:**

    - `xi_x`, `xi_y`: longitudinal and lateral creepages (broadcast together).
    - `params`: a [`jaxwheel.WheelsetParams`][] (uses $C$, $\mu N$, $\Phi$, $\Psi$).

    **Returns:** $F_R/\xi_R$ [N], the broadcast shape of `xi_x` and `xi_y`.

    **Example:**

    ```python
    p = jw.WheelsetParams()
    jw.creep_force_ratio(0.0, 0.0, p)  # = p.creep_constant
    jax.grad(jw.creep_force_ratio)(0.0, 0.0, p)  # finite (no NaN) at zero creepage
    ```
    """
    c = _coefficients(params)
    return _ratio_scaled(xi_x * c.inv_phi, xi_y * c.inv_psi, c)


def resultant_creep_force(xi_x: Array, xi_y: Array, params: WheelsetParams) -> Scalar:
    r"""The resultant creep force of the Vermeulen-Johnson law (for tests and plots;
    the dynamics use [`jaxwheel.creep_force_ratio`][]).

    $$F_R = \mu N\left(u - \frac{u^2}{3} + \frac{u^3}{27}\right)\ (u < 3),\qquad
      F_R = \mu N\ (u \ge 3),$$

    with $u = C\xi_R/(\mu N)$, $\xi_R = \sqrt{(\xi_x/\Phi)^2 + (\xi_y/\Psi)^2}$.

    **Arguments:**

    - `xi_x`, `xi_y`: longitudinal and lateral creepages (broadcast together).
    - `params`: a [`jaxwheel.WheelsetParams`][].

    **Returns:** $F_R$ [N], the broadcast shape of `xi_x` and `xi_y`.

    **Example:**

    ```python
    xi = jnp.linspace(0.0, 0.01, 101)
    f_r = jw.resultant_creep_force(xi, 0.0, jw.WheelsetParams())  # saturates at mu N
    ```
    """
    c = _coefficients(params)
    sx, sy = xi_x * c.inv_phi, xi_y * c.inv_psi
    s = sx * sx + sy * sy
    positive = s > 0
    xi_r = jnp.where(positive, jnp.sqrt(jnp.where(positive, s, 1.0)), 0.0)
    return xi_r * _ratio_scaled(sx, sy, c)


def creep_forces_parts(y, ydot, psi, psidot, params: WheelsetParams | Coefficients):
    """[`jaxwheel.creep_forces`][] on the state's components (the integrator keeps
    the four components as separate arrays, which vectorises better over lanes)."""
    c = _coefficients(params)
    xi_x, xi_y = _creepage_parts(y, ydot, psi, psidot, c)
    sx, sy = xi_x * c.inv_phi, xi_y * c.inv_psi
    ratio = _ratio_scaled(sx, sy, c)
    return sx * ratio, sy * ratio


def creep_forces(x: State, params: WheelsetParams) -> tuple[Scalar, Scalar]:
    r"""Longitudinal and lateral creep forces $(F_x, F_y)$ at state $x$.

    $$F_x = \frac{\xi_x}{\Phi}\frac{F_R}{\xi_R},\qquad
      F_y = \frac{\xi_y}{\Psi}\frac{F_R}{\xi_R}$$

    For small creepage $F_x \approx C\xi_x/\Phi$, $F_y \approx C\xi_y/\Psi$. The
    creepages are those of [`jaxwheel.creepages`][].

    **Arguments:**

    - `x`: the state `[y, ydot, psi, psidot]`, shape `(..., 4)`.
    - `params`: a [`jaxwheel.WheelsetParams`][].

    **Returns:** `(F_x, F_y)` [N], each of shape `x.shape[:-1]`.

    **Example:**

    ```python
    fx, fy = jw.creep_forces(jnp.array([0.0, 0.0, 1e-5, 0.0]), jw.WheelsetParams())
    # fx = 0, fy ~ -C 1e-5 / Psi (1 - u/3) = -120.5 N
    ```
    """
    return creep_forces_parts(x[..., 0], x[..., 1], x[..., 2], x[..., 3], params)
