r"""The Filippov system: the two smooth side fields, the stick field, and the rules on
the switching surface $\Sigma = \{\dot y = 0\}$.

State $x = [y, \dot y, \psi, \dot\psi]$. Equations of motion (docs/model.md, the sign
errata of the printed eqs. (5)-(6) corrected):

$$m\ddot y = -2F_y - 2K_s y - \operatorname{sign}(\dot y)F_\mu(\dot y),\qquad
  I\ddot\psi = -2aF_x.$$
"""

import jax.numpy as jnp

from .._engine.system import SigmaKind
from .._misc.custom_types import ArrayLike, IntScalar, Scalar, State
from .coefficients import _coefficients
from .contact import creep_forces_parts
from .friction import friction_magnitude
from .params import WheelsetParams


def mode_field(x: State, mode: ArrayLike, params: WheelsetParams) -> State:
    r"""The vector field of mode `mode` (+1, -1 or 0), written once for all three.

    For $s = \pm 1$ this is $f_s$ with friction $-sF_\mu(\dot y)$,

    $$f_s(x) = \Bigl[\dot y,\ \frac{-2F_y - 2K_s y - sF_\mu(\dot y)}{m},\ \dot\psi,\
      \frac{-2aF_x}{I}\Bigr];$$

    for $s = 0$ it is the stick field $[0, 0, \dot\psi, -2aF_x/I]$ with
    $\xi_y = -\psi$ (since $\dot y = 0$ on $\Sigma$). `mode` may be a traced float, so
    an integrator carries the mode as data instead of branching.

    **Arguments:**

    - `x`: the state `[y, ydot, psi, psidot]`, shape `(..., 4)`.
    - `mode`: +1, -1 or 0 (a [`jaxwheel.Mode`][], an int or a float array that
        broadcasts against `x[..., 0]`).
    - `params`: a [`jaxwheel.WheelsetParams`][].

    **Returns:** $\dot x$, the same shape as `x`.

    **Example:**

    ```python
    p = jw.WheelsetParams()
    x = jnp.array([0.001, 0.01, 0.0, 0.0])
    jw.mode_field(x, jw.Mode.PLUS, p)  # = jw.f_plus(0.0, x, p)
    jax.jacfwd(jw.mode_field)(x, 1.0, p)  # the 4 x 4 Jacobian of f_+
    ```
    """
    x = jnp.asarray(x)
    mode = jnp.asarray(mode, dtype=x.dtype)
    parts = (x[..., 0], x[..., 1], x[..., 2], x[..., 3])
    return jnp.stack(mode_field_parts(parts, mode, params), axis=-1)


def mode_field_parts(x: tuple, mode, params, forces=None) -> tuple:
    """[`jaxwheel.mode_field`][] on the tuple of the state's four components.

    `params` is a `WheelsetParams` or its precomputed `Coefficients`; `forces`
    optionally gives the creep forces `(F_x, F_y)` at `x` already computed."""
    c = _coefficients(params)
    y, ydot, psi, psidot = x
    if forces is None:
        forces = creep_forces_parts(y, ydot, psi, psidot, c)
    fx, fy = forces
    sliding = jnp.abs(mode)
    # -R, spelt out rather than -lateral_force_parts(...): XLA contracts the
    # negated sum differently, which moves integrated states by ~1e-6 (measured)
    lateral = -2 * fy - c.two_ks * y
    # divide, not multiply by a stored 1/m: in the integrator loop XLA fuses the
    # latter so that the creep law is recomputed per consumer (measured 3x slower)
    yddot = sliding * (lateral - mode * friction_magnitude(ydot, c)) / c.mass
    psiddot = -c.two_a * fx / c.yaw_inertia
    return sliding * ydot, yddot, psidot, psiddot


def f_plus(t: ArrayLike, x: State, args: WheelsetParams) -> State:
    r"""Side field $f_+$ ($\dot y > 0$, friction $-F_\mu$), diffrax signature.

    $$f_+(x) = \Bigl[\dot y,\ \frac{-2F_y - 2K_s y - F_\mu(\dot y)}{m},\ \dot\psi,\
      \frac{-2aF_x}{I}\Bigr]$$

    **Arguments:**

    - `t`: time (unused; the system is autonomous).
    - `x`: the state `[y, ydot, psi, psidot]`, shape `(..., 4)`.
    - `args`: a [`jaxwheel.WheelsetParams`][].

    **Returns:** $f_+(x)$, the same shape as `x`.

    **Example:**

    ```python
    import diffrax
    term = diffrax.ODETerm(jw.f_plus)  # valid while ydot > 0
    jw.f_plus(0.0, jnp.array([0.0, 0.01, 0.0, 0.0]), jw.WheelsetParams())
    ```
    """
    del t
    return mode_field(x, 1.0, args)


def f_minus(t: ArrayLike, x: State, args: WheelsetParams) -> State:
    r"""Side field $f_-$ ($\dot y < 0$, friction $+F_\mu$), diffrax signature.

    $$f_-(x) = \Bigl[\dot y,\ \frac{-2F_y - 2K_s y + F_\mu(\dot y)}{m},\ \dot\psi,\
      \frac{-2aF_x}{I}\Bigr] = -f_+(-x)$$

    **Arguments:**

    - `t`: time (unused; the system is autonomous).
    - `x`: the state `[y, ydot, psi, psidot]`, shape `(..., 4)`.
    - `args`: a [`jaxwheel.WheelsetParams`][].

    **Returns:** $f_-(x)$, the same shape as `x`.

    **Example:**

    ```python
    p, x = jw.WheelsetParams(), jnp.array([0.001, -0.01, 0.0, 0.0])
    jw.f_minus(0.0, x, p)  # equals -jw.f_plus(0.0, -x, p)
    ```
    """
    del t
    return mode_field(x, -1.0, args)


def stick_field(t: ArrayLike, x: State, args: WheelsetParams) -> State:
    r"""Sliding (stick) field on $\Sigma$: $y$ frozen, $\dot y = 0$,
    $\ddot\psi = -2aF_x/I$ with $\xi_y = -\psi$. Diffrax signature.

    $$f_0(x) = \Bigl[0,\ 0,\ \dot\psi,\ \frac{-2aF_x}{I}\Bigr]$$

    **Arguments:**

    - `t`: time (unused; the system is autonomous).
    - `x`: the state `[y, ydot, psi, psidot]`, shape `(..., 4)` (`ydot` is ignored:
        the creepage uses $\dot y = 0$).
    - `args`: a [`jaxwheel.WheelsetParams`][].

    **Returns:** $f_0(x)$, the same shape as `x`.

    **Example:**

    ```python
    jw.stick_field(0.0, jnp.array([0.001, 0.0, 1e-5, 0.0]), jw.WheelsetParams())
    ```
    """
    del t
    return mode_field(x, 0.0, args)


def switching_function(x: State) -> Scalar:
    r"""The switching function of the Filippov system.

    $$h(x) = x_2 = \dot y,\qquad \Sigma = \{h = 0\}$$

    **Arguments:**

    - `x`: the state `[y, ydot, psi, psidot]`, shape `(..., 4)`.

    **Returns:** $h(x)$, shape `x.shape[:-1]`.

    **Example:**

    ```python
    jw.switching_function(jnp.array([0.01, -0.2, 0.0, 0.0]))  # -0.2: on the f_- side
    ```
    """
    return x[..., 1]


def lateral_force(x: State, params: WheelsetParams) -> Scalar:
    r"""Every lateral force on the wheelset but friction.

    $$R(x) = 2F_y(x) + 2K_s y$$

    On $\Sigma$ the damper sticks while $|R| < F_s$ and the motion leaves into the side
    of $\operatorname{sign}(-R)$ once $|R|$ reaches $F_s$.

    **Arguments:**

    - `x`: the state `[y, ydot, psi, psidot]`, shape `(..., 4)`.
    - `params`: a [`jaxwheel.WheelsetParams`][].

    **Returns:** $R(x)$ [N], shape `x.shape[:-1]`.

    **Example:**

    ```python
    p = jw.WheelsetParams()
    r = jw.lateral_force(jnp.array([0.001, 0.0, 0.0, 0.0]), p)
    bool(abs(r) < p.static_friction)  # False: this point of Sigma crosses
    ```
    """
    x = jnp.asarray(x)
    return lateral_force_parts(tuple(x[..., i] for i in range(4)), params)


def lateral_force_parts(x: tuple, params, forces=None):
    r"""[`jaxwheel.lateral_force`][] on the tuple of the state's components: the one
    place $R = 2F_y + 2K_s y$ is written ([`jaxwheel.lateral_force`][], the
    switching force of `WheelsetSystem` and its rules on $\Sigma$ call it; the
    fields spell out $-R$ for the compiled loop's sake, see `mode_field_parts`).

    `params` is a `WheelsetParams` or its `Coefficients`; `forces` optionally gives
    the creep forces `(F_x, F_y)` at `x` already computed."""
    c = _coefficients(params)
    if forces is None:
        forces = creep_forces_parts(*x, c)
    return 2 * forces[1] + c.two_ks * x[0]


def classify_on_sigma(
    x: State, params: WheelsetParams, *, rtol: float = 1e-9
) -> IntScalar:
    r"""Classify a point of $\Sigma$ by the Filippov rules of docs/model.md.

    With $R = R(x)$ and $F_s = F_\mu(0)$ = `static_friction`:

    - $R < -F_s$: both side fields point to $\dot y > 0$: `SigmaKind.CROSSING_UP`.
    - $R > F_s$: `SigmaKind.CROSSING_DOWN`.
    - $|R| < F_s$: both fields point into $\Sigma$: `SigmaKind.STICK`.
    - $|R| = F_s$ (within `rtol` of $F_s$): the boundary of the stick region, where a
      stuck motion leaves into the side of $\operatorname{sign}(-R)$:
      `SigmaKind.LEAVING_UP` or `SigmaKind.LEAVING_DOWN`.

    The component $x_2$ is ignored (the point is taken on $\Sigma$).

    **Arguments:**

    - `x`: the state `[y, ydot, psi, psidot]`, shape `(..., 4)`.
    - `params`: a [`jaxwheel.WheelsetParams`][].
    - `rtol`: relative width of the boundary band $|R| = F_s$.

    **Returns:** an int32 array of shape `x.shape[:-1]`, the
    [`jaxwheel.SigmaKind`][] value.

    **Example:**

    ```python
    p = jw.WheelsetParams()
    xs = jnp.array([[0.0, 0.0, 1e-5, 0.0], [0.001, 0.0, 0.0, 0.0]])
    jw.classify_on_sigma(xs, p)  # [STICK, CROSSING_DOWN] = [0, 2]
    ```
    """
    r = lateral_force(jnp.asarray(x).at[..., 1].set(0.0), params)
    fs = params.static_friction
    boundary = jnp.abs(jnp.abs(r) - fs) <= rtol * jnp.maximum(fs, 1.0)
    kind = jnp.where(
        r < -fs,
        SigmaKind.CROSSING_UP,
        jnp.where(r > fs, SigmaKind.CROSSING_DOWN, SigmaKind.STICK),
    )
    leaving = jnp.where(r < 0, SigmaKind.LEAVING_UP, SigmaKind.LEAVING_DOWN)
    return jnp.where(boundary, leaving, kind).astype(jnp.int32)
