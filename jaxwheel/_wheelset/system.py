r"""The wheelset of docs/model.md as a Filippov system of the engine."""

import equinox as eqx
import jax.numpy as jnp

from .._engine.system import (
    _field_spectral_radius,
    AbstractFilippovSystem,
    as_system,
    filippov_rule,
    start_mode,
)
from .._misc.custom_types import IntScalar, State
from .coefficients import _coefficients, Coefficients
from .contact import creep_forces_parts
from .model import lateral_force_parts, mode_field_parts
from .params import check_params, WheelsetParams


class WheelsetSystem(AbstractFilippovSystem):
    r"""The wheelset of docs/model.md as a Filippov system: `WheelsetSystem(params)`.

    The state is $x = (y, \dot y, \psi, \dot\psi)$, the fields are those of
    [`jaxwheel.mode_field`][], $R = 2F_y + 2K_s y$ and $F_s$ the static friction.
    This is what [`jaxwheel.simulate`][] and the other solvers build (one lane per
    parameter set) when given a [`jaxwheel.WheelsetParams`][].

    **Arguments:**

    - `params`: a [`jaxwheel.WheelsetParams`][] (leaves may carry a lane axis). It
        is kept as the coefficients the equations of motion use (the field
        `coefficients`, a private type).

    **Example:**

    ```python
    p = jw.WheelsetParams(speed=50.0)
    system = jw.WheelsetSystem(p)
    x = tuple(jnp.array(c) for c in (0.01, 0.0, 0.0, 0.0))
    system.switching_force(x), system.stick_bound  # R = 2 K_s y = 2e4 N, F_s = 1200 N
    traj = jw.simulate(system, [0.01, 0, 0, 0], 2.0)  # the same run as with p
    ```
    """

    coefficients: Coefficients = eqx.field(converter=_coefficients)

    @property
    def stick_bound(self):
        """$F_s$, the static friction force [N] (`coefficients.static_friction`)."""
        return self.coefficients.static_friction

    def field(self, x, mode):
        return mode_field_parts(x, mode, self.coefficients)

    def switching_force(self, x):
        return lateral_force_parts(x, self.coefficients)

    def fast_rate(self, x):
        # at zero creepage the creep law is steepest (its slope F_R/xi_R = C falls
        # as it saturates), so the linearisation at the origin bounds the rates of
        # every state (the friction law adds (F_s - F_k) alpha / m ~ 10 /s)
        return _field_spectral_radius(self, tuple(jnp.zeros_like(c) for c in x))

    def after_event(self, x, mode):
        # one creep-force evaluation serves both R and the new field
        c = self.coefficients
        forces = creep_forces_parts(*x, c)
        r = lateral_force_parts(x, c, forces)
        new, kind = filippov_rule(mode, r, c.static_friction)
        return new, kind, mode_field_parts(x, new.astype(x[0].dtype), c, forces)


def sigma_mode(x: State, params: WheelsetParams) -> IntScalar:
    r"""The mode in which motion continues from a point of $\Sigma$.

    $$s(x) = \begin{cases} \operatorname{sign}(-R(x)) & |R(x)| \ge F_s \\
      0\ \text{(stick)} & |R(x)| < F_s \end{cases}$$

    The component $x_2$ is ignored (the point is taken on $\Sigma$): this is
    [`jaxwheel.initial_mode`][] at $x_2 = 0$.

    **Arguments:**

    - `x`: the state `[y, ydot, psi, psidot]`, shape `(..., 4)`.
    - `params`: a [`jaxwheel.WheelsetParams`][].

    **Returns:** an int32 array of shape `x.shape[:-1]` with values in
    `{-1, 0, 1}` (a [`jaxwheel.Mode`][] value).

    **Example:**

    ```python
    jw.sigma_mode(jnp.array([0.001, 0.0, 0.0, 0.0]), jw.WheelsetParams())  # -1
    ```
    """
    x = jnp.asarray(x)
    on = (x[..., 0], jnp.zeros_like(x[..., 1]), x[..., 2], x[..., 3])
    return start_mode(WheelsetSystem(params), on)


@as_system.register
def _(params: WheelsetParams, *, check: bool = True) -> WheelsetSystem:
    return WheelsetSystem(check_params(params) if check else params)
