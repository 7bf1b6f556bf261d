r"""Filippov systems with a dry-friction switching surface $\Sigma = \{x_2 = 0\}$.

The event-driven integrator runs any system of this family, the wheelset being one:
a state $x = (x_1, x_2, x_3, x_4)$ whose component $x_2$ is a sliding velocity, a
smooth field for each side of $\Sigma$ and for sticking (mode $s = +1, -1, 0$), and
the force $R(x)$ that the friction must balance on $\Sigma$. The rules (Filippov's
convex method specialised to dry friction, MODEL.md):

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
        """The smooth field of mode `mode` (a float +1, -1 or 0)."""

    @abc.abstractmethod
    def switching_force(self, x: tuple):
        """$R(x)$: every force on $x_2$ but the friction, at $x_2 = 0$."""

    def after_event(self, x: tuple, mode):
        """Apply the rules at an event state `x` reached in `mode`.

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
    """The wheelset of MODEL.md as a Filippov system (built from `Coefficients`)."""

    coefficients: Coefficients

    @property
    def stick_bound(self):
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
