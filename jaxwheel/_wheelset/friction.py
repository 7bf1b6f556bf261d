"""The dry-friction damper law."""

import jax.numpy as jnp

from .._misc.custom_types import ArrayLike, Scalar
from .._misc.elementary import exp_nonpositive
from .coefficients import _coefficients
from .params import WheelsetParams


def sech(z: ArrayLike) -> Scalar:
    r"""$\operatorname{sech} z = 2e^{-|z|}/(1 + e^{-2|z|})$: overflow-free, NaN-free
    derivative for any $z$ (the naive $1/\cosh z$ gives inf/inf in its gradient).
    One exponential: XLA would turn `jnp.exp(a) ** 2` into a second `exp(2a)`."""
    e = exp_nonpositive(-jnp.abs(z))
    return 2 * e / (1 + e * e)


def friction_magnitude(ydot: ArrayLike, params: WheelsetParams) -> Scalar:
    r"""Magnitude of the damper friction force as a function of the sliding velocity.

    $$F_\mu(\dot y) = F_s\,\operatorname{sech}(\alpha\dot y)
        + F_k\,(1 - \operatorname{sech}(\alpha\dot y))$$

    with $F_s$ = `static_friction` (the value at $\dot y = 0$, the stick bound) and
    $F_k$ = `kinetic_friction` (the limit for $|\dot y| \to \infty$). The force
    acting on the wheelset is $-\operatorname{sign}(\dot y) F_\mu(\dot y)$; the sign is
    handled by the mode of the Filippov system, never by `sign()` in a smooth solver.

    **Arguments:**

    - `ydot`: the sliding velocity $\dot y$ [m/s], any shape.
    - `params`: a [`jaxwheel.WheelsetParams`][] (uses $F_s$, $F_k$, $\alpha$).

    **Returns:** $F_\mu(\dot y)$ [N], the shape of `ydot`.

    **Example:**

    ```python
    p = jw.WheelsetParams()
    jw.friction_magnitude(0.0, p)  # F_s = 1200 N
    jw.friction_magnitude(jnp.linspace(-0.2, 0.2, 81), p)  # falls towards F_k = 1000 N
    ```
    """
    c = _coefficients(params)
    s = sech(c.alpha * ydot)
    return c.kinetic_friction + (c.static_friction - c.kinetic_friction) * s
