r"""Scalar objectives of the wheelset parameters, for sensitivity studies and tuning.

Each objective is a Module: `objective(params)` returns the scalar $J(p)$,
differentiable with `jax.grad` and `jax.jacfwd`; `objective.evaluate(params)` returns
`(value, differentiable)` where `differentiable` says whether the derivative exists
there (False at a bifurcation: a fold of the cycle, a crossing-sliding or grazing
event, a failed solve). `jittable` objectives also run under `jax.jit` and `jax.vmap`;
the nonlinear critical speed does not (its continuation is driven from Python) and is
evaluated one parameter set at a time.
"""

import abc
from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import ArrayLike

from ._critical import critical_speed, CriticalSpeed
from ._custom_types import Array, Bool, Float
from ._hopf import boundary_hopf, HopfResult
from ._hunting_cycle import hunting_cycle
from ._params import WheelsetParams
from ._periodic import Shooting
from ._response import Quantity, rms_response


class AbstractObjective(eqx.Module):
    """A scalar function of the wheelset parameters (module docstring)."""

    name: ClassVar[str]
    unit: ClassVar[str]
    jittable: ClassVar[bool] = True

    @abc.abstractmethod
    def evaluate(
        self, params: WheelsetParams
    ) -> tuple[Float[Array, ""], Bool[Array, ""]]:
        """`(value, differentiable)` at `params`."""

    def __call__(self, params: WheelsetParams) -> Float[Array, ""]:
        return self.evaluate(params)[0]


class HopfSpeed(AbstractObjective):
    r"""The nonsmooth Hopf speed $V_H$, $B(V_H) = 0$ ([`jaxwheel.boundary_hopf`][]),
    differentiable by the implicit function theorem $\partial V_H/\partial p =
    -B_p/B_V$. `params.speed` is ignored; `search` brackets $V_H$ [m/s]."""

    search: tuple[float, float] = eqx.field(default=(1.0, 1000.0), static=True)
    name: ClassVar[str] = "hopf"
    unit: ClassVar[str] = "m/s"

    def evaluate(self, params):
        result = boundary_hopf(params, search=self.search, throw=False)
        ok = result.result == HopfResult.successful
        value = jnp.where(ok, result.parameter, 0.0)
        return value, ok


class NonlinearCriticalSpeed(AbstractObjective):
    r"""The nonlinear critical speed $V^*$: the fold of the hunting-cycle branch
    ([`jaxwheel.critical_speed`][]), differentiable through the fold's defining
    system. Not `jit`-able; each evaluation continues the cycle branch (tens of
    seconds cold, a few with `start`, a result for nearby parameters); its gradient
    costs one more period per parameter."""

    start: CriticalSpeed | None = None
    start_speed: float = 50.0
    x0: tuple[float, float, float, float] = (0.01, 0.0, 0.0, 0.0)
    transient: float = 20.0
    name: ClassVar[str] = "critical"
    unit: ClassVar[str] = "m/s"
    jittable: ClassVar[bool] = False

    def evaluate(self, params):
        cs = critical_speed(
            params,
            start=self.start,
            start_speed=self.start_speed,
            x0=self.x0,
            transient=self.transient,
            hopf=False,
        )
        return cs.speed, jnp.isfinite(cs.speed)


class _CycleObjective(AbstractObjective):
    speed: float | None = None
    guess: ArrayLike | None = None
    x0: tuple[float, float, float, float] = (0.01, 0.0, 0.0, 0.0)
    transient: float = 20.0
    k: int = eqx.field(default=1, static=True)
    shooting: Shooting = Shooting()
    measure: ClassVar[str]  # the HuntingCycle field this objective is

    def evaluate(self, params):
        if self.speed is not None:
            params = params.replace(speed=self.speed)
        c = hunting_cycle(
            params,
            guess=self.guess,
            x0=self.x0,
            transient=self.transient,
            k=self.k,
            shooting=self.shooting,
        )
        return getattr(c, self.measure), c.differentiable


class CycleAmplitude(_CycleObjective):
    r"""Amplitude [m] (largest $y$ at the section) of the hunting cycle at `speed`
    (default `params.speed`), by shooting from `guess` or from a simulation of
    `transient` seconds from `x0` ([`jaxwheel.hunting_cycle`][])."""

    name: ClassVar[str] = "amplitude"
    unit: ClassVar[str] = "m"
    measure: ClassVar[str] = "amplitude"


class CyclePeriod(_CycleObjective):
    """Period [s] of the hunting cycle (as [`jaxwheel.CycleAmplitude`][])."""

    name: ClassVar[str] = "period"
    unit: ClassVar[str] = "s"
    measure: ClassVar[str] = "period"


class CycleStickTime(_CycleObjective):
    """Total stick time per period [s] of the hunting cycle (as
    [`jaxwheel.CycleAmplitude`][]); zero, with zero derivative, for a cycle that
    never sticks."""

    name: ClassVar[str] = "stick_time"
    unit: ClassVar[str] = "s"
    measure: ClassVar[str] = "stick_time"


class RMSResponse(AbstractObjective):
    r"""RMS of `quantity` over `window` of the motion from `x0` at `speed` (default
    `params.speed`) ([`jaxwheel.rms_response`][]): ride comfort with the default
    lateral acceleration [m/s^2]."""

    speed: float | None = None
    x0: tuple[float, float, float, float] = (0.01, 0.0, 0.0, 0.0)
    window: tuple[float, float] = eqx.field(default=(5.0, 10.0), static=True)
    quantity: Quantity = eqx.field(default="lateral_acceleration", static=True)
    rtol: float = eqx.field(default=1e-9, static=True)
    atol: float = eqx.field(default=1e-9, static=True)
    name: ClassVar[str] = "rms"
    unit: ClassVar[str] = "quantity"

    def evaluate(self, params):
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
        return r.rms, r.differentiable


_BY_NAME = {
    "hopf": HopfSpeed,
    "critical": NonlinearCriticalSpeed,
    "amplitude": CycleAmplitude,
    "period": CyclePeriod,
    "stick_time": CycleStickTime,
    "rms": RMSResponse,
}


def objective_by_name(name: str, **kwargs) -> AbstractObjective:
    """The objective called `name` (`hopf`, `critical`, `amplitude`, `period`,
    `stick_time`, `rms`), built with `kwargs`."""
    if name not in _BY_NAME:
        raise ValueError(f"objective must be one of {sorted(_BY_NAME)}, got {name!r}.")
    return _BY_NAME[name](**kwargs)
