r"""Filippov systems with a dry-friction switching surface $\Sigma = \{x_2 = 0\}$.

The event-driven integrator runs any system of this family, the wheelset being one:
a state $x = (x_1, x_2, x_3, x_4)$ whose component $x_2$ is a sliding velocity, a
smooth field for each side of $\Sigma$ and for sticking (mode $s = +1, -1, 0$), and
the force $R(x)$ that the friction must balance on $\Sigma$. The rules (Filippov's
convex method specialised to dry friction, docs/model.md):

- arriving on $\Sigma$ from side $s$: stick if $|R| < F_s$ (both fields point into
  $\Sigma$); otherwise cross into $-s$ if $sR > 0$ (both fields point to $-s$), or
  return into side $s$ if $sR < 0$ (both point back to $s$: a tangency, or
  integration error in a tiny slip);
- stuck: leave into the side $\operatorname{sign}(-R)$ once $|R|$ reaches $F_s$.

A stick phase is therefore only ever entered with $|R| < F_s$, so its exit function
$F_s - |R|$ starts positive and its zero is found.
"""

import abc
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp

from .._misc.custom_types import IntScalar, State
from .._misc.repr import pretty_repr
from .._wheelset.coefficients import Coefficients
from .._wheelset.contact import creep_forces_parts
from .._wheelset.model import lateral_force_parts, mode_field_parts, SigmaKind
from .._wheelset.params import WheelsetParams


@pretty_repr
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

    def fast_rate(self, x: tuple):
        r"""An estimate of the field's fastest rate $\rho$ [1/s] (the spectral radius
        of its Jacobian) over the motion that starts at `x`.

        The integrator bounds its steps by $2/\rho$, inside the explicit stability
        region ($|h\lambda| \lesssim 3.3$ for Dopri5): the step-size controller sees
        only the state's error, which vanishes at an exact equilibrium, and the
        tangents of `jax.jvp` (not error-controlled) would otherwise be integrated
        with steps on which their fast modes blow up. The default is the spectral
        radius of the Jacobian of $f_{+1}$ at `x`; override it where the field is
        stiffer elsewhere than at the start.

        **Arguments:**

        - `x`: the initial state, a tuple of the four components (scalars).

        **Returns:** $\rho \ge 0$, a scalar (0 or non-finite: no bound).
        """
        return _field_spectral_radius(self, x)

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


def _field_spectral_radius(system, x, squarings: int = 10):
    r"""Spectral radius of the Jacobian of the +1 field at `x`, by Gelfand's formula
    $\rho = \lim \|J^{2^k}\|^{2^{-k}}$ with the matrix rescaled at each squaring (no
    eigenvalue solver: it runs per lane and on any backend). Mixed state units make
    $\|J\|$ a poor bound, but their effect on the estimate is raised to $2^{-k}$."""
    system, x = jax.lax.stop_gradient((system, x))
    n = len(x)

    def field(v):
        return jnp.stack(
            system.field(tuple(v[i] for i in range(n)), jnp.ones_like(v[0]))
        )

    a = jax.jacfwd(field)(jnp.stack(x))
    log_rho = jnp.zeros((), a.dtype)
    for k in range(squarings):
        size = jnp.max(jnp.abs(a))
        ok = (size > 0) & jnp.isfinite(size)
        size = jnp.where(ok, size, 1.0)
        log_rho = log_rho + jnp.where(ok, jnp.log(size), -jnp.inf) / 2**k
        a = a / size
        a = a @ a
    log_rho = log_rho + jnp.log(jnp.maximum(jnp.max(jnp.abs(a)), 1e-300)) / 2**squarings
    return jnp.where(jnp.isfinite(log_rho), jnp.exp(log_rho), 0.0)


def filippov_rule(mode, r, bound):
    r"""The mode after an event in `mode` with force `r` on $\Sigma$, and its kind.

    From side $s = \pm 1$: stick if $|R| < F_s$, else $-s$ (crossing) if $sR > 0$,
    else $s$ (returning). From stick ($s = 0$): $\operatorname{sign}(-R)$."""
    leave = _leaving_side(r)
    arrive = sigma_side(r, bound)
    new = jnp.where(mode == 0, leave, arrive).astype(jnp.int32)
    kind = jnp.where(
        mode == 0,
        jnp.where(new > 0, SigmaKind.LEAVING_UP, SigmaKind.LEAVING_DOWN),
        jnp.where(
            new == 0,
            SigmaKind.STICK,
            jnp.where(
                new == mode,
                SigmaKind.RETURNING,
                jnp.where(new > 0, SigmaKind.CROSSING_UP, SigmaKind.CROSSING_DOWN),
            ),
        ),
    )
    return new, kind.astype(jnp.int32)


def _leaving_side(r):
    # the side both fields point to when |R| > F_s: sign(-R)
    return jnp.where(r < 0, 1, -1)


def sigma_side(r, bound):
    r"""The mode motion continues in from a point of $\Sigma$ with force $R$ = `r`:
    stick if $|R| < F_s$ (`bound`), else $\operatorname{sign}(-R)$ (an int array)."""
    return jnp.where(jnp.abs(r) < bound, 0, _leaving_side(r))


def start_mode(system: AbstractFilippovSystem, x: tuple):
    r"""Mode at the start: $\operatorname{sign}(x_2)$ off $\Sigma$; on $\Sigma$ stick
    if $|R| < F_s$, else $\operatorname{sign}(-R)$. The one implementation of the
    start rule ([`jaxwheel.initial_mode`][] and [`jaxwheel.sigma_mode`][] call it)."""
    on = (x[0], jnp.zeros_like(x[1]), *x[2:])
    on_sigma = sigma_side(system.switching_force(on), system.stick_bound)
    return jnp.where(x[1] == 0, on_sigma, jnp.sign(x[1])).astype(jnp.int32)


class WheelsetSystem(AbstractFilippovSystem):
    r"""The wheelset of docs/model.md as a Filippov system (built from `Coefficients`).

    The state is $x = (y, \dot y, \psi, \dot\psi)$, the fields are those of
    [`jaxwheel.mode_field`][], $R = 2F_y + 2K_s y$ and $F_s$ the static friction.
    This is what [`jaxwheel.simulate`][] and the other solvers build (one lane per
    parameter set) when given a [`jaxwheel.WheelsetParams`][].

    **Fields:**

    - `coefficients`: the parameters as the equations of motion use them, a
        `Coefficients` made by `Coefficients.of(params)` (in
        `jaxwheel._wheelset.coefficients`, not exported).

    **Example:**

    ```python
    from jaxwheel._wheelset.coefficients import Coefficients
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
    return start_mode(WheelsetSystem(Coefficients.of(params)), on)
