r"""The wheelset of docs/model.md under a car body, on a track with lateral alignment
irregularity: a [`jaxwheel.AbstractDryFrictionSystem`][] of six states."""

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from .._engine.friction_system import AbstractDryFrictionSystem
from .._engine.system import CHOOSE_MODE
from .._track.irregularity import TrackIrregularity
from .._wheelset.coefficients import _coefficients, Coefficients
from .._wheelset.contact import creep_forces_parts
from .._wheelset.friction import friction_magnitude
from .._wheelset.params import WheelsetParams
from .converters import _positive, _scalar
from .flange import Flange


class Vehicle(AbstractDryFrictionSystem):
    r"""The wheelset under its share of a car body, on an irregular track.

    State $x = (y, \dot y, \psi, \dot\psi, y_c, \dot y_c)$: the wheelset's lateral
    displacement and yaw, and the car body's lateral displacement. The primary
    lateral spring ($2K_s$) and the dry-friction damper act on the relative motion
    $y - y_c$ (one contact, sliding with $\dot y - \dot y_c$, friction law
    $F_\mu$ of [`jaxwheel.friction_magnitude`][]):

    $$m\ddot y = -2F_y - 2K_s(y - y_c) - F_T(y - y_t) + \lambda,\qquad
      I\ddot\psi = -2aF_x - K_\psi\psi,\qquad
      m_c\ddot y_c = 2K_s(y - y_c) - \lambda - K_c y_c - C_c\dot y_c$$

    ($F_T$, the flange force, is 0 without a `flange`).

    The body's secondary suspension ($K_c$, $C_c$) holds it to the track's mean
    line, where the vehicle's other wheelsets keep it: without it the wheelset and
    body drift sideways together (a free wheelset has no lateral restoring force
    of its own).

    The track's lateral alignment $y_t(s)$ at $s = Vt$ enters the creepages as the
    wheelset's displacement and yaw relative to the rails:

    $$\xi_x = \frac{a}{V}\bigl(\dot\psi - V y_t''\bigr)
      + \frac{\lambda_e}{r_0}(y - y_t),\qquad
      \xi_y = \frac{\dot y - V y_t'}{V} - (\psi - y_t') = \frac{\dot y}{V} - \psi,$$

    (the track's slope cancels from the lateral creepage: a wheelset running along
    the rail's direction does not slip sideways). With `body_fixed=True` the body
    is held ($\ddot y_c = 0$) and, with $K_\psi = 0$ and no flange on a perfect
    track, the system is the seed's wheelset with two idle states.

    **Arguments:**

    - `params`: a [`jaxwheel.WheelsetParams`][] (the wheelset, its primary spring
        and damper, the speed).
    - `body_mass`: $m_c$ [kg], the car body's mass per wheelset (default 8000 kg:
        the 32 t body of the Manchester benchmark passenger vehicle over four
        wheelsets; Iwnicki 1998).
    - `body_stiffness`, `body_damping`: $K_c$ [N/m], $C_c$ [N s/m] (defaults:
        a 1 Hz lateral body mode with 20 % damping at the default mass, typical of
        passenger coaches' lateral suspension).
    - `yaw_stiffness`: $K_\psi$ [N m/rad], the primary yaw stiffness (default
        1e6: $2k_xb^2$ with a soft longitudinal primary $k_x$ = 0.5 MN/m per axle
        box at $b$ = 1 m; the seed has none). It is a choice, not a specific
        vehicle's value: with it the vehicle on a perfect track is stable from
        low speed and hunts between 60 and 70 m/s; with $K_\psi = 0$ the free
        body and the yaw-free wheelset show low-speed car-body hunting (measured:
        cycles of 0.18 m at 20-30 m/s).
    - `track`: a [`jaxwheel.TrackIrregularity`][], or `None` for a perfect track.
    - `flange`: a [`jaxwheel.systems.Flange`][], the flange force
        $-F_T(y - y_t)$ on the wheelset once its play to the rails is used up, or
        `None` (the default, as the seed: no flange contact; the cycles can then
        grow to amplitudes no wheelset reaches on rails).
    - `body_fixed`: hold the body.

    **Example:**

    ```python
    track = jw.track_irregularity(jw.ERRISpectrum(level="low"), 0)
    car = jw.systems.Vehicle(jw.WheelsetParams(speed=40.0), track=track)
    traj = jw.simulate(car, jnp.zeros(6), 2.0, ts=jnp.linspace(0.0, 2.0, 201))
    ```
    """

    params: WheelsetParams
    body_mass: Float[Array, ""] = eqx.field(
        converter=_positive("body_mass"), default=8000.0
    )
    body_stiffness: Float[Array, ""] = eqx.field(converter=_scalar, default=3.16e5)
    body_damping: Float[Array, ""] = eqx.field(converter=_scalar, default=2.0e4)
    yaw_stiffness: Float[Array, ""] = eqx.field(converter=_scalar, default=1.0e6)
    track: TrackIrregularity | None = None
    flange: Flange | None = None
    body_fixed: bool = eqx.field(static=True, default=False)
    state_size = 6

    def __check_init__(self):
        if not isinstance(self.params, WheelsetParams):
            raise TypeError(
                f"params must be a jw.WheelsetParams, got {type(self.params).__name__}."
            )

    @property
    def coefficients(self) -> Coefficients:
        """The wheelset's coefficients at `params` (the speed among them)."""
        return _coefficients(self.params)

    def _prepared(self):
        # the vehicle the integrator runs holds the coefficients in place of the
        # parameters, formed once per run: 5-12 % of a lane-step at 512 lanes
        # (measured) went to forming them in every field evaluation
        return eqx.tree_at(lambda v: v.params, self, _coefficients(self.params))

    @property
    def static_friction(self):
        """$F_s$, the damper's static friction [N]."""
        return jnp.atleast_1d(self.coefficients.static_friction)

    @property
    def kinetic_friction(self):
        """$F_k$, the damper's kinetic friction [N] (the limit of $F_\\mu$)."""
        return jnp.atleast_1d(self.coefficients.kinetic_friction)

    def slip_friction(self, t, x, velocity):
        return (friction_magnitude(velocity[0], self.coefficients),)

    def body_acceleration(self, traj) -> Float[Array, "*batch nsave"]:
        r"""The car body's lateral acceleration $\ddot y_c$ at the save times of a
        trajectory of this vehicle, from the field of the mode each save time
        falls in (the mode after the last event before it): exact, with the
        damper's jumps, and differentiable along with the trajectory.

        **Arguments:**

        - `traj`: a [`jaxwheel.Trajectory`][] of `jw.simulate(vehicle, x0, t1,
            ts=...)` whose event record holds every event (`max_events` not
            reached).

        **Returns:** $\ddot y_c$ [m/s^2] at `traj.ts`.
        """
        start = self.initial_state(
            traj.ts[..., 0],
            tuple(traj.ys[..., 0, i] for i in range(self.state_size)),
            CHOOSE_MODE,
        )[1]

        def one(ts, ys, times, modes, start):
            index = jnp.searchsorted(jnp.where(jnp.isnan(times), jnp.inf, times), ts)
            previous = jnp.concatenate([start[None], modes])
            mode = previous[index]
            field = jax.vmap(lambda t, x, s: self.vector_field(t, tuple(x), s)[5])(
                ts, ys, mode
            )
            return field

        batch = traj.ts.shape[:-1]
        flat = lambda a: a.reshape((-1,) + a.shape[len(batch) :])  # noqa: E731
        out = jax.vmap(one)(
            flat(traj.ts),
            flat(traj.ys),
            flat(traj.event_times),
            flat(traj.event_modes),
            start.reshape(-1),
        )
        return out.reshape(traj.ts.shape)

    def _track(self, t):
        if self.track is None:
            return 0.0, 0.0
        speed = self.params.speed
        s = speed * t
        # the rails' yaw rate: d/dt y_t'(Vt) = V y_t''(Vt)
        return self.track(s), speed * self.track.curvature(s)

    def dynamics(self, t, x, friction):
        c = self.coefficients
        y, ydot, psi, psidot, yc, ycdot = x
        (lam,) = friction
        y_t, yaw_rate_t = self._track(t)
        fx, fy = creep_forces_parts(y - y_t, ydot, psi, psidot - yaw_rate_t, c)
        spring = c.two_ks * (y - yc)
        lateral = -2 * fy - spring + lam
        if self.flange is not None:
            lateral = lateral - self.flange(y - y_t)
        yddot = lateral / c.mass
        psiddot = (-c.two_a * fx - self.yaw_stiffness * psi) / c.yaw_inertia
        body = self.body_stiffness * yc + self.body_damping * ycdot
        ycddot = (spring - lam - body) / self.body_mass
        if self.body_fixed:
            ycdot, ycddot = 0 * ycdot, 0 * ycddot
        return ydot, yddot, psidot, psiddot, ycdot, ycddot

    def sliding_velocity(self, t, x):
        return (x[1] - x[5],)

    def fast_rate(self, x):
        # as the wheelset's: the creep law is steepest at zero creepage
        return super().fast_rate(tuple(jnp.zeros_like(c) for c in x))

    def on_section(self, x, mode, new_mode):
        """The seed's section: arrivals from $\\dot y > \\dot y_c$ with $y \\ge 0$."""
        return (mode == 1) & (new_mode != 1) & (x[0] >= 0)

    def section_state(self, z):
        z = jnp.asarray(z, dtype=jnp.result_type(float))
        return jnp.concatenate([z[..., :1], z[..., 4:5], z[..., 1:]], -1)

    def section_coordinates(self, x):
        x = jnp.asarray(x)
        return jnp.concatenate([x[..., :1], x[..., 2:]], -1)
