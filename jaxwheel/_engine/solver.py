"""The algorithm of the event-driven integrator: the Runge-Kutta method, its
step-size controller and its event location (`jaxwheel._engine.integrate` runs it)."""

import diffrax
import equinox as eqx

from .._misc.repr import pretty_repr


@pretty_repr
class EventDrivenSolver(eqx.Module):
    r"""The algorithm: a diffrax Runge-Kutta method inside each mode, an ode45-style
    controller, and event location on the dense output.

    **Arguments:**

    - `solver`: an explicit adaptive diffrax solver with dense output
        (`diffrax.Dopri5()` default, `diffrax.Tsit5()`, `diffrax.Dopri8()`).
    - `safety`, `factormin`, `factormax`: the step-size controller
        $h_{n+1} = h_n\,\mathrm{clip}(\text{safety}\cdot\text{err}^{-1/(p+1)},
        \text{factormin}, \text{factormax})$ after *every* step, accepted or not (as
        MATLAB's ode45 does; diffrax's PID controller never shrinks after an accepted
        step, which here costs accuracy near switches).
    - `event_samples`: sub-intervals of each step on which the event function's sign
        is checked (the guard against two crossings in one step).
    - `root_iterations`: safeguarded Newton iterations on the dense output (Newton
        converges quadratically from the secant start on a sub-interval of the step:
        4 reach machine precision).
    - `dtmax`: the largest step [s] (`None`: only the stability bound). Steps are
        always bounded by $2/\rho$, $\rho$ the system's fast rate
        (`AbstractFilippovSystem.fast_rate`): the controller sees only the state's
        error, which is 0 at an exact equilibrium (a stuck stationary state), and
        anything carried along without error control (tangents of `jax.jvp`, a
        perturbation) must stay inside the explicit stability region
        $|h\lambda| \lesssim 3.3$ (Dopri5) of the fast modes. `dtmax` bounds them
        further.

    **Example:**

    ```python
    import diffrax
    solver = jw.EventDrivenSolver(diffrax.Tsit5(), event_samples=16, dtmax=0.01)
    traj = jw.simulate(jw.WheelsetParams(), [0.01, 0, 0, 0], 5.0, solver=solver)
    ```
    """

    solver: diffrax.AbstractAdaptiveSolver = diffrax.Dopri5()
    safety: float = eqx.field(default=0.9, static=True)
    factormin: float = eqx.field(default=0.2, static=True)
    factormax: float = eqx.field(default=10.0, static=True)
    event_samples: int = eqx.field(default=8, static=True)
    root_iterations: int = eqx.field(default=4, static=True)
    dtmax: float | None = eqx.field(default=None, static=True)

    def __check_init__(self):
        if not (0 < self.safety <= 1):
            raise ValueError(f"safety must be in (0, 1], got {self.safety}.")
        if not (0 < self.factormin < 1 < self.factormax):
            raise ValueError("need 0 < factormin < 1 < factormax.")
        if self.event_samples < 1 or self.root_iterations < 1:
            raise ValueError("event_samples and root_iterations must be >= 1.")
        if self.dtmax is not None and not (0 < self.dtmax < float("inf")):
            raise ValueError(f"dtmax must be None or finite and > 0, got {self.dtmax}.")
