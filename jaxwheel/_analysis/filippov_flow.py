"""`FilippovFlow`: the wheelset's flow map for the Lyapunov estimates, the
event-driven integration of the Filippov system over one renormalisation interval,
with its step cap for the tangents."""

import equinox as eqx
import jax.lax as lax
import jax.numpy as jnp

from .._engine.friction_system import AbstractDryFrictionSystem
from .._engine.simulate import broadcast_inputs, simulate
from .._engine.solver import EventDrivenSolver
from .._engine.system import AbstractFilippovSystem, start_mode
from .._misc.repr import pretty_repr
from .._misc.traced import traced_float
from .._wheelset.params import WheelsetParams
from .._wheelset.system import WheelsetSystem


# Largest step for the wheelset's tangents: the creep modes contract at up to
# ~700 /s for V >= 35 m/s (lateral 2C/(m V Psi), yaw 2a^2 C/(I V Phi)), and Dopri5 is
# stable for |h lambda| < 3.3. Stability alone would allow 4 ms, but then at a stuck
# state (where nothing else limits the step) the discrete decay exp(h lambda) is
# Dopri5's polynomial R(h lambda), 5 % off at h lambda = -1.8 (measured: -423.5
# against -448.2 /s); at 2 ms, h lambda = -0.9, the error is 4e-4 (R - exp ~ z^6/3600)
# for ~35 % more steps on a cycle at 1e-7 (measured at 50 m/s).
_WHEELSET_MAX_STEP = 2e-3


@pretty_repr
class FilippovFlow(eqx.Module):
    r"""The flow map $\varphi(x, \Delta t)$ of a Filippov system through
    [`jaxwheel.simulate`][], in the form the generic Lyapunov functions take.

    States of shape `(*batch, n)` (`n` the system's `state_size`, 4 for the
    wheelset) run as lanes of one integration. A failed lane (a limit of the
    integrator) returns NaN. Each call integrates from $t = 0$: a system whose
    fields depend on time is flowed as if each interval started at 0.

    Stuck states ($x_2 = 0$, $|R| < F_s$) are handled as the Filippov flow has them:
    a perturbation of $x_2$ off $\Sigma$ is absorbed back into the stick phase at once,
    so the derivative with respect to $x_2$ there is zero (the stick field assumes
    $x_2 = 0$ and would otherwise carry a tangent it has no dynamics for). For an
    [`jaxwheel.AbstractDryFrictionSystem`][] the same holds for each contact stuck
    at the start (`initial_state`): the engine puts the state on those contacts'
    surfaces by the projection $x - c_iv_i/|c_i|^2$, whose derivative drops the
    tangent's components along $c_i$.

    The solver's `StepSizeController.dtmax` bounds the integrator's steps (the
    Lyapunov functions set 2 ms for the wheelset). The controller sees only the
    state, not its tangents: at an exact equilibrium (a stuck stationary state) the
    error estimate is zero, the steps grow past the explicit stability limit of the
    fast modes ($|h\lambda| \approx 3.3$ for Dopri5), and the tangents blow up while
    the state stays put. On a moving orbit the state's own error keeps the steps
    inside that limit.

    $$\varphi(x_0, \Delta t) = x(\Delta t),\qquad \dot x = f_{s(t)}(x),\quad
      x(0) = x_0$$

    **Fields:**

    - `system`: a [`jaxwheel.WheelsetParams`][] (leaves may be batched, broadcast
        against the states) or an [`jaxwheel.AbstractFilippovSystem`][].
    - `solver`: the [`jaxwheel.EventDrivenSolver`][] of each integration.
    - `rtol`, `atol`, `max_steps`, `max_events`: of each [`jaxwheel.simulate`][]
        call.

    Called as `flow(x, dt)`: `x` of shape `(*batch, n)`, `dt` a Python float (the
    time of flight, concrete); returns the states `dt` later, same shape.
    Differentiable in both modes, as [`jaxwheel.simulate`][]. Its `noise(x)` gives
    the integration noise [`jaxwheel.flow_largest_exponent`][] compares the
    separation with.

    **Example:**

    ```python
    solver = jw.EventDrivenSolver(controller=jw.StepSizeController(dtmax=2e-3))
    flow = jw.FilippovFlow(jw.WheelsetParams(speed=50.0), solver)
    x0 = jnp.array([0.01, 0.0, 0.0, 0.0])
    x1 = flow(x0, 0.5)
    jac = jax.jacfwd(lambda x: flow(x, 0.5))(x0)  # saltation terms included
    spec = jw.flow_lyapunov_spectrum(flow, x0, time=5.0, num_exponents=2)
    ```
    """

    system: WheelsetParams | AbstractFilippovSystem
    solver: EventDrivenSolver = EventDrivenSolver()
    # traced: a new tolerance reuses the compiled flow
    rtol: float = eqx.field(default=1e-7, converter=traced_float)
    atol: float = eqx.field(default=1e-7, converter=traced_float)
    max_steps: int = eqx.field(static=True, default=1_000_000)
    max_events: int = eqx.field(static=True, default=4096)

    def __call__(self, x, dt):
        _, _, system, flat, _ = broadcast_inputs(self.system, lax.stop_gradient(x))
        if not isinstance(system, AbstractDryFrictionSystem):
            parts = tuple(flat[:, i] for i in range(flat.shape[-1]))
            stuck = (start_mode(system, parts) == 0).reshape(x.shape[:-1])
            ydot = jnp.where(stuck, lax.stop_gradient(x[..., 1]), x[..., 1])
            x = x.at[..., 1].set(ydot)
        # (a system with contacts needs nothing here: the engine's start puts the
        # stuck contacts on their surfaces by a projection, whose derivative drops
        # the tangent's components off them)
        traj = simulate(
            self.system,
            x,
            float(dt),
            rtol=self.rtol,
            atol=self.atol,
            solver=self.solver,
            max_steps=self.max_steps,
            max_events=self.max_events,
            throw=False,
        )
        ok = traj.result._value == 0
        return jnp.where(ok[..., None], traj.x_final, jnp.nan)

    def noise(self, x):
        r"""Norm of the per-component tolerance $\mathrm{atol} + \mathrm{rtol}|x|$.

        $$\eta(x) = \bigl|\mathrm{atol} + \mathrm{rtol}\,|x|\bigr|_2$$

        **Arguments:**

        - `x`: state(s), shape `(*batch, n)`.

        **Returns:** $\eta$, shape `*batch` (the Euclidean norm over the last axis).
        """
        return jnp.linalg.norm(self.atol + self.rtol * jnp.abs(x), axis=-1)


def _filippov_flow(params, solver, rtol, atol, max_steps, max_events):
    """The flow of the Lyapunov functions: the wheelset's steps capped at 2 ms where
    the solver's controller sets no `dtmax`."""
    wheelset = isinstance(params, (WheelsetParams, WheelsetSystem))
    if wheelset and solver.controller.dtmax is None:
        solver = eqx.tree_at(
            lambda s: s.controller.dtmax,
            solver,
            _WHEELSET_MAX_STEP,
            is_leaf=lambda x: x is None,
        )
    return FilippovFlow(
        params, solver, float(rtol), float(atol), int(max_steps), int(max_events)
    )
