r"""Filippov systems with a dry-friction switching surface $\Sigma = \{x_2 = 0\}$.

The event-driven integrator runs any system of this family, the wheelset being one:
a state $x = (x_1, x_2, x_3, x_4)$ whose component $x_2$ is a sliding velocity, a
smooth field for each side of $\Sigma$ and for sticking (mode $s = +1, -1, 0$), and
the force $R(x)$ that the friction must balance on $\Sigma$. The rules (Filippov's
convex method specialised to dry friction, docs/model.md):

- arriving on $\Sigma$ from side $s$: cross into $-s$ if $sR > F_s$, else stick;
- stuck: leave into the side $\operatorname{sign}(-R)$ once $|R|$ reaches $F_s$.
"""

import abc
from typing import Any

import equinox as eqx
import jax.numpy as jnp

from ._coefficients import Coefficients
from ._contact import creep_forces_parts
from ._model import mode_field_parts, SigmaKind


class AbstractFilippovSystem(eqx.Module):
    r"""A dry-friction Filippov system on four state components.

    Subclasses give `field(x, mode)` (for mode $s \in \{+1, -1, 0\}$, on the tuple of
    the four components; in stick mode it must keep $x_2 = 0$, i.e. return 0 for
    $\dot x_2$ and for whatever the sticking freezes), `switching_force(x)` ($R$ on
    $\Sigma$) and `stick_bound` ($F_s$, the largest $|R|$ the friction holds).
    `after_event` may be overridden to share work between $R$ and the new field.

    **Example** (a 1-DOF Coulomb oscillator
    $m\ddot q + kq = -F\operatorname{sign}\dot q$, padded with two idle components):

    ```python
    class Coulomb(jw.AbstractFilippovSystem):
        k: float; m: float; stick_bound: float
        def field(self, x, mode):
            q, v, a, b = x
            return (abs(mode) * v, abs(mode) * (-self.k * q - mode * self.stick_bound)
                    / self.m, 0 * a, 0 * b)
        def switching_force(self, x):
            return self.k * x[0]
    ```
    """

    stick_bound: eqx.AbstractVar[Any]

    @abc.abstractmethod
    def field(self, x: tuple, mode) -> tuple:
        r"""The smooth field of mode `mode` (a float +1, -1 or 0).

        $$\dot x = f_s(x),\qquad s \in \{+1, -1, 0\}$$

        **Arguments:**

        - `x`: the state as a tuple of its four components $(x_1, x_2, x_3, x_4)$,
            each an array of the same shape (a scalar per lane in the integrator).
        - `mode`: $s$, a float array: +1 or -1 (the side $\operatorname{sign}x_2$
            of $\Sigma$) or 0 (stick).

        **Returns:** the tuple $(\dot x_1, \dot x_2, \dot x_3, \dot x_4)$ of the
        mode's field at `x`; in stick mode its $\dot x_2$ (and the derivatives of
        whatever the sticking freezes) must be 0.
        """

    @abc.abstractmethod
    def switching_force(self, x: tuple):
        r"""$R(x)$: every force on $x_2$ but the friction, at $x_2 = 0$, with the sign
        of a force opposing $x_2$: on side $s$ the field's $\dot x_2$ is proportional
        to $-R - sF$, $F$ the friction magnitude.

        **Arguments:**

        - `x`: the state as a tuple of its four components (called with $x_2 = 0$ on
            $\Sigma$, and along a stick phase).

        **Returns:** $R$ at `x`, an array of the components' shape. The friction
        holds the motion while $|R| < F_s$ (`stick_bound`); for the wheelset
        $R = 2F_y + 2K_s y$, the force the dampers must balance.
        """

    def after_event(self, x: tuple, mode):
        r"""Apply the rules at an event state `x` reached in `mode`.

        **Arguments:**

        - `x`: the event state on $\Sigma$, a tuple of the four components with
            $x_2 = 0$ exactly.
        - `mode`: the mode the event was reached in, an int array (+1 or -1: an
            arrival on $\Sigma$ from that side; 0: the end of a stick phase).

        **Returns:** `(new_mode, kind, field)`: the mode entered (int), the
        [`jaxwheel.SigmaKind`][] of the event, and the new mode's field at `x`.
        """
        new, kind = filippov_rule(mode, self.switching_force(x), self.stick_bound)
        return new, kind, self.field(x, new.astype(x[0].dtype))


def filippov_rule(mode, r, bound):
    """The mode after an event in `mode` with force `r` on Sigma, and its kind."""
    sliding_new = jnp.where(mode * r > bound, -mode, 0)
    leave_new = jnp.where(r < 0, 1, -1)
    new = jnp.where(mode == 0, leave_new, sliding_new).astype(jnp.int32)
    kind = jnp.where(
        mode == 0,
        jnp.where(new > 0, SigmaKind.LEAVING_UP, SigmaKind.LEAVING_DOWN),
        jnp.where(
            new == 0,
            SigmaKind.STICK,
            jnp.where(new > 0, SigmaKind.CROSSING_UP, SigmaKind.CROSSING_DOWN),
        ),
    )
    return new, kind.astype(jnp.int32)


def start_mode(system: AbstractFilippovSystem, x: tuple):
    r"""Mode at the start: $\operatorname{sign}(x_2)$ off $\Sigma$; on $\Sigma$ stick
    if $|R| < F_s$, else $\operatorname{sign}(-R)$."""
    on = (x[0], jnp.zeros_like(x[1]), *x[2:])
    r = system.switching_force(on)
    on_sigma = jnp.where(jnp.abs(r) < system.stick_bound, 0, jnp.where(r < 0, 1, -1))
    return jnp.where(x[1] == 0, on_sigma, jnp.sign(x[1])).astype(jnp.int32)


class WheelsetSystem(AbstractFilippovSystem):
    r"""The wheelset of docs/model.md as a Filippov system (built from `Coefficients`).

    The state is $x = (y, \dot y, \psi, \dot\psi)$, the fields are those of
    [`jaxwheel.mode_field`][], $R = 2F_y + 2K_s y$ and $F_s$ the static friction.
    This is what [`jaxwheel.simulate`][] and the other solvers build (one lane per
    parameter set) when given a [`jaxwheel.WheelsetParams`][].

    **Fields:**

    - `coefficients`: the parameters as the equations of motion use them, a
        `Coefficients` made by `Coefficients.of(params)` (in `jaxwheel._coefficients`,
        not exported).

    **Example:**

    ```python
    from jaxwheel._coefficients import Coefficients
    p = jw.WheelsetParams(speed=50.0)
    system = jw.WheelsetSystem(Coefficients.of(p))
    x = tuple(jnp.array(c) for c in (0.01, 0.0, 0.0, 0.0))
    system.switching_force(x), system.stick_bound  # R = 2 K_s y = 2e4 N, F_s = 1200 N
    traj = jw.simulate(system, [0.01, 0, 0, 0], 2.0)  # the same run as with p
    ```
    """

    coefficients: Coefficients

    @property
    def stick_bound(self):
        """$F_s$, the static friction force [N] (`coefficients.static_friction`)."""
        return self.coefficients.static_friction

    def field(self, x, mode):
        return mode_field_parts(x, mode, self.coefficients)

    def switching_force(self, x):
        c = self.coefficients
        return 2 * creep_forces_parts(*x, c)[1] + c.two_ks * x[0]

    def after_event(self, x, mode):
        # one creep-force evaluation serves both R and the new field
        c = self.coefficients
        forces = creep_forces_parts(*x, c)
        r = 2 * forces[1] + c.two_ks * x[0]
        new, kind = filippov_rule(mode, r, c.static_friction)
        return new, kind, mode_field_parts(x, new.astype(x[0].dtype), c, forces)
