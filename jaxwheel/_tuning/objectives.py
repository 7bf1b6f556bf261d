r"""Scalar objectives of the wheelset parameters, for sensitivity studies and tuning.

An objective may carry a larger system that holds the wheelset's parameters as its
`params` (a [`jaxwheel.systems.Vehicle`][]): it is then evaluated on that system with
`params` put in, so that `tune` varies the same `WheelsetParams` fields.

Each objective is a Module: `objective(params)` returns the scalar $J(p)$,
differentiable with `jax.grad` and `jax.jacfwd`; `objective.evaluate(params)` returns
`(value, differentiable)` where `differentiable` says whether the derivative exists
there (False at a bifurcation: a fold of the cycle, a crossing-sliding or grazing
event, a failed solve). Every objective runs under `jax.jit` and `jax.vmap`.
"""

import abc
from typing import ClassVar, Literal

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import ArrayLike

from .._comfort.vehicle import vehicle_comfort
from .._engine.solution import RESULTS
from .._misc.custom_types import Array, Bool, Float
from .._misc.repr import pretty_repr
from .._periodic.critical import critical_speed
from .._periodic.critical_result import CriticalSpeed, FoldSearch
from .._periodic.hunting_cycle import hunting_cycle
from .._periodic.orbit import Shooting
from .._stationary.hopf import boundary_hopf
from .._systems.vehicle import Vehicle
from .._wheelset.params import WheelsetParams
from .response import Quantity, rms_response


@pretty_repr
class AbstractObjective(eqx.Module):
    """A scalar function $J(p)$ of the wheelset parameters, for
    [`jaxwheel.sensitivity`][] and [`jaxwheel.tune`][].

    `objective(params)` returns $J$, differentiable with `jax.grad` and
    `jax.jacfwd`; `objective.evaluate(params)` returns `(value, differentiable)`,
    where `differentiable` is False where the derivative does not exist (a fold of the
    cycle, a crossing-sliding or grazing event, a failed solve). The built-in
    objectives' `objective(params)` is NaN where their solve failed (a search, a
    Newton iteration, an integration), never a number that reads as a value; a
    value at a fold or a grazing event is returned as it is. A subclass sets the
    class variables `name` and `unit` and implements `evaluate`, which must run under
    `jax.jit` and `jax.vmap` (as every built-in objective does).

    **Example:**

    ```python
    class StuckYaw(jw.AbstractObjective):
        name = "psi_star"
        unit = "rad"

        def evaluate(self, params):
            return jw.boundary_yaw(params), jnp.array(True)

    print(jw.sensitivity(StuckYaw(), jw.WheelsetParams()).table())
    ```
    """

    name: ClassVar[str]
    unit: ClassVar[str]

    @abc.abstractmethod
    def evaluate(
        self, params: WheelsetParams
    ) -> tuple[Float[Array, ""], Bool[Array, ""]]:
        r"""`(value, differentiable)` at `params`.

        **Arguments:**

        - `params`: a scalar [`jaxwheel.WheelsetParams`][].

        **Returns:** `(value, differentiable)`, a float scalar $J(p)$ and a bool
        scalar (whether $\partial J/\partial p$ exists there).
        """

    def __call__(self, params: WheelsetParams) -> Float[Array, ""]:
        return self.evaluate(params)[0]


class _SolvedObjective(AbstractObjective):
    """An objective found by a solve that can fail (a search, a Newton iteration,
    an integration): `objective(params)` is NaN where it failed, so that a failure
    never reads as a value (0 m/s, the last Newton iterate); `evaluate` keeps the
    number it gives `tune` and flags the failure as not differentiable. A value at
    a fold or a grazing event is a value: only a failed solve is NaN."""

    @abc.abstractmethod
    def _solve(
        self, params: WheelsetParams
    ) -> tuple[Float[Array, ""], Bool[Array, ""], Bool[Array, ""]]:
        """`(value, differentiable, found)`: `found` is False where the solve
        failed."""

    def evaluate(self, params):
        value, differentiable, found = self._solve(params)
        return value, differentiable & found

    def __call__(self, params: WheelsetParams) -> Float[Array, ""]:
        value, _, found = self._solve(params)
        return jnp.where(found, value, jnp.nan)


class HopfSpeed(_SolvedObjective):
    r"""The nonsmooth Hopf speed $V_H$, $B(V_H) = 0$ ([`jaxwheel.boundary_hopf`][]),
    differentiable by the implicit function theorem

    $$\frac{\partial V_H}{\partial p} = -\frac{B_p}{B_V}.$$

    `params.speed` is ignored. Name `"hopf"`, unit m/s, `jit`-able; NaN where no
    Hopf point is found in `search`.

    **Arguments:**

    - `search`: `(low, high)` bracketing $V_H$ [m/s].

    **Example:**

    ```python
    objective = jw.HopfSpeed(search=(10.0, 200.0))
    objective(jw.WheelsetParams())  # 44.3788
    jax.grad(objective)(jw.WheelsetParams()).conicity  # dV_H / dlambda
    ```
    """

    search: tuple[float, float] = eqx.field(default=(1.0, 1000.0), static=True)
    name: ClassVar[str] = "hopf"
    unit: ClassVar[str] = "m/s"

    def _solve(self, params):
        result = boundary_hopf(params, search=self.search, throw=False)
        ok = result.result == RESULTS.successful
        return jnp.where(ok, result.parameter, 0.0), ok, ok


def _put_params(system, params):
    # the system with the tuned wheelset parameters in place of its own
    return eqx.tree_at(lambda s: s.params, system, params)


def _speeds(value):
    # one speed or several (a tuple, a list, an array), kept as a tuple of leaves
    if isinstance(value, (tuple, list)) or getattr(value, "ndim", 0):
        return tuple(value)
    return (value,)


class NonlinearCriticalSpeed(_SolvedObjective):
    r"""The nonlinear critical speed $V^*$: the fold of the hunting-cycle branch
    ([`jaxwheel.critical_speed`][]), differentiable through the fold's defining
    system, in JAX (`jit`, `vmap`, `grad`); each evaluation continues the cycle
    branch (a few tens of integrations of a period, fewer with `start`, a result for
    nearby parameters); its gradient costs one more period with a tangent per
    parameter. Name `"critical"`, unit m/s. Where the search fails (no cycle
    found from the warm start, a step limit) `objective(params)` is NaN, not a
    number that reads as a speed; `evaluate` flags it (`tune` uses the flag).

    $$V^*:\ P(z^*, V^*) = z^*,\quad \det(D_zP(z^*, V^*) - I) = 0$$

    **Arguments:** `start`, `start_speed`, `guess`, `transient`: as
    [`jaxwheel.critical_speed`][] (`start` is a [`jaxwheel.CriticalSpeed`][] for
    nearby parameters); `guess` defaults to $x_1 = 0.01$, the other states 0.

    - `system`: a system holding the wheelset's parameters as `params` (a
        [`jaxwheel.systems.Vehicle`][]), whose critical speed is meant, with the
        evaluated parameters put in; it needs `start` or `start_speed`. Default: the
        wheelset itself.
    - `search`: the search's options ([`jaxwheel.FoldSearch`][]); with its
        `hunting_amplitude` the objective is the lowest speed of the branch's cycles
        of at least that amplitude, not the first fold met.
    - `cold_starts`: speeds [m/s] at which further searches start cold (from the
        motion simulated from `guess`, as with `start_speed`), beside the search
        from `start` or `start_speed`. The objective is the lowest $V^*$ that any
        of them finds, and its derivative that search's (the mean of the
        searches' where several meet exactly the same speed, as they do when they
        find the same fold). Each search follows one branch of cycles and
        reports its lowest point; a warm start follows the branch of nearby
        parameters, and where the cycles of high speed lie on another branch
        only a start there finds its lower speeds (the vehicle without a flange
        at notebook 08's dampers of high friction, docs/hunting_study.py; with
        a [`jaxwheel.systems.Flange`][] the warm and cold searches agree there).
        The cold searches run as one batch (`jax.vmap`), in one more kernel.

    **Example:**

    ```python
    cs = jw.critical_speed(jw.WheelsetParams())
    objective = jw.NonlinearCriticalSpeed(start=cs)  # warm start
    jw.sensitivity(objective, jw.WheelsetParams(static_friction=1300.0))
    car = jw.systems.Vehicle(jw.WheelsetParams())
    jw.NonlinearCriticalSpeed(system=car, start_speed=75.0)  # the vehicle's V*
    ```
    """

    start: CriticalSpeed | None = None
    start_speed: float | None = None
    guess: tuple[float, ...] | None = None
    transient: float = 20.0
    system: Vehicle | None = None
    search: FoldSearch = FoldSearch()
    cold_starts: tuple[float, ...] = eqx.field(converter=_speeds, default=())
    name: ClassVar[str] = "critical"
    unit: ClassVar[str] = "m/s"

    def __check_init__(self):
        if self.system is not None:
            if not isinstance(getattr(self.system, "params", None), WheelsetParams):
                raise TypeError(
                    "system must hold the wheelset's parameters as `params` (a "
                    f"jw.systems.Vehicle), got {type(self.system).__name__}."
                )
            if self.start is None and self.start_speed is None:
                raise ValueError(
                    "NonlinearCriticalSpeed of a system needs start or start_speed."
                )
        starts = jnp.asarray(self.cold_starts, dtype=float)
        bad = starts.ndim != 1 or (
            not isinstance(starts, jax.core.Tracer)
            and not bool(jnp.all(jnp.isfinite(starts) & (starts > 0)))
        )
        if bad:
            raise ValueError(
                "cold_starts must be a sequence of finite speeds > 0, got "
                f"{self.cold_starts}."
            )

    def _solve(self, params):
        if self.system is None:
            target, guess = params, self.guess or (0.01, 0.0, 0.0, 0.0)
        else:
            target, guess = _put_params(self.system, params), self.guess

        def speed_from(start, start_speed):
            cs = critical_speed(
                target,
                start=start,
                start_speed=start_speed,
                guess=guess,
                transient=self.transient,
                search=self.search,
                hopf=False,
            )
            # a failed search (NaN) never wins the min
            return jnp.where(cs.result == RESULTS.successful, cs.speed, jnp.inf)

        speed = speed_from(self.start, self.start_speed)
        if self.cold_starts:
            starts = jnp.asarray(self.cold_starts, dtype=float)
            colds = jax.vmap(lambda s: speed_from(None, s))(starts)
            speed = jnp.minimum(speed, jnp.min(colds))
        ok = jnp.isfinite(speed)
        return jnp.where(ok, speed, 0.0), ok, ok


_COMFORT_UNITS = {
    "sperling": "1",
    "weighted_rms": "m/s^2",
    "rms": "m/s^2",
    "stick_fraction": "1",
}
ComfortQuantity = Literal["sperling", "weighted_rms", "rms", "stick_fraction"]


class ComfortMeasure(_SolvedObjective):
    r"""Ride comfort of a vehicle on its (fixed) track at `speed` (default
    `params.speed`), by [`jaxwheel.vehicle_comfort`][] with the evaluated
    parameters put in `vehicle.params`: the quantity `quantity` of the car body's
    lateral acceleration $\ddot y_c$ over the record. Its derivative is the pathwise
    one through the event-driven flow (the same track realisation for every
    parameter value). Its `name` is `quantity`.

    - `"sperling"` [1]: Sperling's ride index $W_z$;
    - `"weighted_rms"` [m/s^2]: the ISO 2631-1 $W_d$-weighted RMS $a_w$;
    - `"rms"` [m/s^2]: the unweighted RMS;
    - `"stick_fraction"` [1]: the fraction of the record the damper sticks.

    Not differentiable where the damper's event sequence changes with the
    parameters (an event grazes); a failed run (e.g. an event record too short:
    raise `max_events`) is NaN, and `evaluate` reports it as not differentiable.

    **Arguments:**

    - `quantity`: one of the above.
    - `vehicle`: a [`jaxwheel.systems.Vehicle`][] with its track.
    - `speed`: the service speed [m/s] (default: `params.speed`).
    - `duration`, `transient`, `sample_rate`, `rtol`, `atol`, `max_events`: as
        [`jaxwheel.vehicle_comfort`][].

    **Example:**

    ```python
    track = jw.track_irregularity(jw.ERRISpectrum(level="low"), 0)
    car = jw.systems.Vehicle(jw.WheelsetParams(), track=track)
    objective = jw.ComfortMeasure("sperling", car, speed=40.0, duration=2.0)
    jax.jacfwd(objective)(jw.WheelsetParams()).kinetic_friction  # dW_z/dF_k
    ```
    """

    quantity: ComfortQuantity = eqx.field(static=True)
    vehicle: Vehicle
    speed: float | None = None
    duration: float = eqx.field(default=20.0, static=True)
    transient: float = eqx.field(default=5.0, static=True)
    sample_rate: float = eqx.field(default=200.0, static=True)
    rtol: float = 1e-8
    atol: float = 1e-9
    max_events: int = eqx.field(default=20_000, static=True)

    def __check_init__(self):
        if self.quantity not in _COMFORT_UNITS:
            raise ValueError(
                f"quantity must be one of {sorted(_COMFORT_UNITS)}, got "
                f"{self.quantity!r}."
            )
        if not isinstance(self.vehicle, Vehicle):
            raise TypeError(
                f"vehicle must be a jw.systems.Vehicle, got {type(self.vehicle)}."
            )

    @property
    def name(self) -> str:  # pyright: ignore[reportIncompatibleVariableOverride]
        return self.quantity

    @property
    def unit(self) -> str:  # pyright: ignore[reportIncompatibleVariableOverride]
        return _COMFORT_UNITS[self.quantity]

    def _solve(self, params):
        if self.speed is not None:
            params = params.replace(speed=self.speed)
        ride = vehicle_comfort(
            _put_params(self.vehicle, params),
            duration=self.duration,
            transient=self.transient,
            sample_rate=self.sample_rate,
            rtol=self.rtol,
            atol=self.atol,
            max_events=self.max_events,
            throw=False,
        )
        if self.quantity == "stick_fraction":
            value = ride.stick_fraction
        else:
            value = getattr(ride.comfort, self.quantity)
        ok = ride.result == RESULTS.successful
        return value, ok, ok


_CYCLE_UNITS = {"amplitude": "m", "period": "s", "stick_time": "s"}
CycleQuantity = Literal["amplitude", "period", "stick_time"]


class CycleMeasure(_SolvedObjective):
    r"""A measure of the hunting cycle at `speed` (default `params.speed`), by
    shooting from `guess` (a section point, or a state simulated for `transient`
    seconds: [`jaxwheel.hunting_cycle`][]): the [`jaxwheel.HuntingCycle`][] field
    `quantity`, `jit`-able; NaN where Newton does not converge. Its `name` is
    `quantity`.

    - `"amplitude"` [m]: the largest $y$ at the section,
        $J = \max_{i < k} y_i$ with $P^k(z^*) = z^*$;
    - `"period"` [s]: the period $T$;
    - `"stick_time"` [s]: the total stick time per period (zero, with zero
        derivative, for a cycle that never sticks).

    **Arguments:**

    - `quantity`: `"amplitude"`, `"period"` or `"stick_time"`.
    - `speed`: the speed [m/s] (default: `params.speed`).
    - `guess`, `transient`: where shooting starts, as in
        [`jaxwheel.hunting_cycle`][] (default: a simulation from $(0.01, 0, 0, 0)$).
    - `k`: returns per period; `shooting`: a [`jaxwheel.Shooting`][].

    **Example:**

    ```python
    objective = jw.CycleMeasure("amplitude", speed=50.0)
    objective(jw.WheelsetParams())  # y at the peak [m]
    jw.sensitivity(objective).table()
    jw.CycleMeasure("period", speed=50.0)(jw.WheelsetParams())  # T [s]
    ```
    """

    quantity: CycleQuantity = eqx.field(static=True)
    speed: float | None = None
    guess: ArrayLike | None = None
    transient: float = 20.0
    k: int = eqx.field(default=1, static=True)
    shooting: Shooting = Shooting()

    def __check_init__(self):
        if self.quantity not in _CYCLE_UNITS:
            raise ValueError(
                f"quantity must be one of {sorted(_CYCLE_UNITS)}, got "
                f"{self.quantity!r}."
            )

    @property
    def name(self) -> str:  # pyright: ignore[reportIncompatibleVariableOverride]
        return self.quantity

    @property
    def unit(self) -> str:  # pyright: ignore[reportIncompatibleVariableOverride]
        return _CYCLE_UNITS[self.quantity]

    def _solve(self, params):
        if self.speed is not None:
            params = params.replace(speed=self.speed)
        c = hunting_cycle(
            params,
            self.guess,
            transient=self.transient,
            k=self.k,
            shooting=self.shooting,
        )
        return getattr(c, self.quantity), c.differentiable, c.converged


class RMSResponse(_SolvedObjective):
    r"""RMS of `quantity` over `window` of the motion from `x0` at `speed` (default
    `params.speed`) ([`jaxwheel.rms_response`][]): ride comfort with the default
    lateral acceleration [m/s^2]. Name `"rms"`, `jit`-able; NaN where the
    integration fails.

    $$J = \sqrt{\frac{1}{t_b - t_a}\int_{t_a}^{t_b} q(x(t))^2\,\mathrm{d}t}$$

    **Arguments:**

    - `speed`: the speed [m/s] (default: `params.speed`).
    - `x0`: the initial state.
    - `window`: $(t_a, t_b)$ [s].
    - `quantity`: $q$, one of `"lateral_displacement"`, `"lateral_velocity"`,
        `"lateral_acceleration"`, `"yaw"`, `"yaw_rate"`, `"yaw_acceleration"`.
    - `rtol`, `atol`: integrator tolerances.

    **Example:**

    ```python
    objective = jw.RMSResponse(speed=40.0, window=(5.0, 10.0))
    jw.tune(objective, jw.WheelsetParams(), ["spring_stiffness"])
    ```
    """

    speed: float | None = None
    x0: tuple[float, float, float, float] = (0.01, 0.0, 0.0, 0.0)
    window: tuple[float, float] = eqx.field(default=(5.0, 10.0), static=True)
    quantity: Quantity = eqx.field(default="lateral_acceleration", static=True)
    rtol: float = eqx.field(default=1e-9, static=True)
    atol: float = eqx.field(default=1e-9, static=True)
    name: ClassVar[str] = "rms"
    unit: ClassVar[str] = "quantity"

    def _solve(self, params):
        if self.speed is not None:
            params = params.replace(speed=self.speed)
        r = rms_response(
            params,
            self.x0,
            window=self.window,
            quantity=self.quantity,
            rtol=self.rtol,
            atol=self.atol,
        )
        return r.rms, r.differentiable, r.result == RESULTS.successful


_BY_NAME = {
    "hopf": HopfSpeed,
    "critical": NonlinearCriticalSpeed,
    "amplitude": lambda **kwargs: CycleMeasure("amplitude", **kwargs),
    "period": lambda **kwargs: CycleMeasure("period", **kwargs),
    "stick_time": lambda **kwargs: CycleMeasure("stick_time", **kwargs),
    "rms": RMSResponse,
}


def objective_by_name(name: str, **kwargs) -> AbstractObjective:
    """The objective called `name`, built with `kwargs` (for the command line).

    **Arguments:**

    - `name`: `"hopf"` ([`jaxwheel.HopfSpeed`][]), `"critical"`
        ([`jaxwheel.NonlinearCriticalSpeed`][]), `"amplitude"`, `"period"`,
        `"stick_time"` ([`jaxwheel.CycleMeasure`][] of that quantity) or `"rms"`
        ([`jaxwheel.RMSResponse`][]).
    - `**kwargs`: the fields of that objective.

    **Returns:** an [`jaxwheel.AbstractObjective`][].

    **Example:**

    ```python
    objective = jw.objective_by_name("rms", speed=40.0, quantity="yaw_rate")
    ```
    """
    if name not in _BY_NAME:
        raise ValueError(f"objective must be one of {sorted(_BY_NAME)}, got {name!r}.")
    return _BY_NAME[name](**kwargs)
