"""The options and the result of `jaxwheel.critical_speed`: how the fold of the cycle
branch is searched (`FoldSearch`) and the result (`CriticalSpeed`, its codes
`jaxwheel.RESULTS`)."""

import equinox as eqx
import numpy as np
from jaxtyping import Array, Bool, Complex, Float, Int

from .._engine.solution import RESULTS
from .._misc.repr import pretty_repr
from .shooting import Shooting


@pretty_repr
class FoldSearch(eqx.Module):
    r"""How [`jaxwheel.critical_speed`][] finds the fold (notes of
    `jaxwheel._periodic.critical`).

    **Arguments:**

    - `ratio`: the first amplitude step, $a_{j+1} = a_j\cdot$`ratio` (in (0, 1)).
    - `min_ratio`, `max_ratio`: the step adapts in between (halved in $\log a$ after
        a failed correction, grown by 1.5 after one of at most 3 Newton steps).
    - `min_amplitude`: the search stops (no fold) below this fraction of the start
        amplitude.
    - `hunting_amplitude`: the smallest cycle counted as hunting [in the units of
        the first section coordinate: m for the wheelset and the `Vehicle`]. With
        0 (the default) the search stops at the first fold it meets. Above 0 it
        goes on through every fold down to a cycle of this amplitude, and $V^*$ is
        the lowest parameter of the branch's cycles of at least this amplitude: the
        lowest fold above it, or the cycle of exactly this amplitude where the
        branch is still lower there (`CriticalSpeed.at_hunting_amplitude`). A
        branch that folds twice (an S), or that goes on as small stick-slip cycles
        below the fold it first meets, has its lowest hunting speed below the
        first fold.
    - `max_points`: continuation points at most.
    - `locate_rtol`: the fold's amplitude is located to this relative tolerance
        (the speed, quadratic in it there, to about its square).
    - `max_locate_steps`: iterations of each location (fold, crossing-sliding).
    - `steep`: where the branch is steep, $|\mathrm{d}\mu/\mathrm{d}a|\,a >$
        `steep` $\cdot\max(|\mu|, 1)$ (near an extremum of the amplitude along
        the branch, which the amplitude cannot parametrise: a vehicle's cycle
        whose section value of $y$ turns before the fold), the next point is
        taken at a parameter 5 % lower instead, and a change of sign of
        $\mathrm{d}\mu/\mathrm{d}a$ there is the extremum, not the fold.
    - `shooting`: the integrator and Newton options ([`jaxwheel.Shooting`][]).
    """

    ratio: float = 0.7
    min_ratio: float = 0.999
    max_ratio: float = 0.5
    min_amplitude: float = 1e-3
    hunting_amplitude: float = 0.0
    max_points: int = 400
    locate_rtol: float = 1e-9
    max_locate_steps: int = 60
    steep: float = 10.0
    shooting: Shooting = Shooting()

    def __check_init__(self):
        if not (0 < self.max_ratio <= self.ratio <= self.min_ratio < 1):
            raise ValueError(
                "FoldSearch needs 0 < max_ratio <= ratio <= min_ratio < 1, got "
                f"{self.max_ratio}, {self.ratio}, {self.min_ratio}."
            )
        if not (0 < self.min_amplitude < 1):
            raise ValueError(
                "FoldSearch.min_amplitude must lie in (0, 1), got "
                f"{self.min_amplitude}."
            )
        if not (np.isfinite(self.hunting_amplitude) and self.hunting_amplitude >= 0):
            raise ValueError(
                "FoldSearch.hunting_amplitude must be finite and >= 0, got "
                f"{self.hunting_amplitude}."
            )
        if not (0 < self.locate_rtol < 1e-2):
            raise ValueError(
                f"FoldSearch.locate_rtol must lie in (0, 1e-2), got {self.locate_rtol}."
            )
        if not self.steep > 0:
            raise ValueError(f"FoldSearch.steep must be positive, got {self.steep}.")
        if int(self.max_points) < 2 or int(self.max_locate_steps) < 1:
            raise ValueError("FoldSearch needs max_points >= 2, max_locate_steps >= 1.")


@pretty_repr
class CriticalSpeed(eqx.Module):
    r"""Result of [`jaxwheel.critical_speed`][] (leading `*batch` axes under `vmap`).

    **Fields:**

    - `speed`: the nonlinear critical speed $V^*$ [m/s] (the value of the continued
        parameter at the fold, or at the cycle of `FoldSearch.hunting_amplitude`);
        differentiable in the parameters (notes of `jaxwheel._periodic.critical`).
        NaN where `result` is not successful.
    - `at_hunting_amplitude`: `True` where $V^*$ is the parameter of the cycle of
        amplitude `FoldSearch.hunting_amplitude` (the branch is lower there than
        at any fold above it), `False` where it is a fold.
    - `hopf_speed`: the nonsmooth Hopf speed $B(V) = 0$ of the boundary equilibria
        ([`jaxwheel.boundary_hopf`][]), differentiable too; NaN if not found or not
        asked for.
    - `state`: the section state of the cycle at the fold, or at the hunting
        amplitude (the wheelset's $(y, 0, \psi, \dot\psi)$; $n$ states for a system
        of $n$); `amplitude`: its $y$ there [m]; `period`: its period [s];
        `map_multipliers`: its return-map multipliers ($n - 1$ of them; one is 1 at
        a fold);
        `stick_time`: its total stick time per period [s]. These carry no
        derivatives.
    - `crossing_sliding_speed`, `crossing_sliding_state`: where the stick segments of
        the hunting cycle appeared on the way down (NaN if none did).
    - `approach_speed`, `approach_point`: a cycle of the branch just above the fold
        (or above the hunting amplitude's cycle: the last point before it; its
        $n - 1$ section coordinates), a warm start for nearby parameters (`start=`).
    - `num_points`: continuation points; `evaluations`: integrations of a period.
    - `result`: a [`jaxwheel.RESULTS`][].

    **Example:**

    ```python
    cs = jw.critical_speed(jw.WheelsetParams())
    cs.speed - cs.hopf_speed  # the cycle branch folds 0.066 m/s above V_H
    cs2 = jw.critical_speed(jw.WheelsetParams(conicity=0.16), start=cs)  # warm start
    ```
    """

    speed: Float[Array, "*batch"]
    at_hunting_amplitude: Bool[Array, "*batch"]
    hopf_speed: Float[Array, "*batch"]
    state: Float[Array, "*batch n"]
    amplitude: Float[Array, "*batch"]
    period: Float[Array, "*batch"]
    map_multipliers: Complex[Array, "*batch m"]
    stick_time: Float[Array, "*batch"]
    crossing_sliding_speed: Float[Array, "*batch"]
    crossing_sliding_state: Float[Array, "*batch n"]
    approach_speed: Float[Array, "*batch"]
    approach_point: Float[Array, "*batch m"]
    num_points: Int[Array, "*batch"]
    evaluations: Int[Array, "*batch"]
    result: RESULTS
