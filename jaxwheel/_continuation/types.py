"""The types every continuation shares: the kinds of special point (`SpecialPoint`,
`bifurcation_name`), the stop reasons (`ContinuationStop`), the step-control fields
(`AbstractContinuationAlgorithm`, and `PseudoArclength` for equilibria) and the
result (`AbstractBranch`, and `Branch` for equilibria). The continuation of cycles,
`jaxwheel._periodic.cycle_continuation`, builds on the same ones."""

import enum
from collections.abc import Callable

import equinox as eqx
import jax
import optimistix as optx
from jaxtyping import Array, ArrayLike, Bool, Complex, Float, Int, PyTree

from .._misc.repr import pretty_repr
from .._misc.traced import traced_float


Field = Callable[[Float[Array, " n"], PyTree], Float[Array, " n"]]
"""A vector field `f(x, params) -> dx/dt` with `x` a 1-D array."""


class SpecialPoint(enum.IntEnum):
    r"""Kind of a special point of a branch, of equilibria ([`jaxwheel.Branch`][]) or
    of cycles ([`jaxwheel.CycleBranch`][]); `NONE` pads the arrays.

    Equilibria: `FOLD`, $f_x$ singular and $\mu$ extremal along the branch; `HOPF`, a
    simple pair $\pm i\omega$ of eigenvalues of $f_x$. Cycles: `FOLD`, a multiplier
    $+1$ and $\mu$ extremal; `PERIOD_DOUBLING`, a multiplier $-1$;
    `NEIMARK_SACKER`, a complex pair on the unit circle; `SYMMETRY_BREAKING`, a
    multiplier $-1$ of the half map of a symmetric cycle; `CROSSING_SLIDING`, the
    orbit reaches the boundary of the stick region (see
    [`jaxwheel.CycleContinuation`][]). The values are fixed (0 to 6): branches store
    them as integers.

    **Example:**

    ```python
    branch = jw.boundary_branch(jw.WheelsetParams(speed=30.0),
                                parameter_bounds=(30.0, 60.0))
    hopf = branch.special_kind == jw.SpecialPoint.HOPF
    ```
    """

    NONE = 0
    FOLD = 1
    HOPF = 2
    PERIOD_DOUBLING = 3
    NEIMARK_SACKER = 4
    SYMMETRY_BREAKING = 5
    CROSSING_SLIDING = 6


def bifurcation_name(kind: int) -> str:
    """The identifier of a special point's kind: `"fold"`, `"hopf"`,
    `"period_doubling"`, `"neimark_sacker"`, `"symmetry_breaking"` or
    `"crossing_sliding"` (the lower-case name of the [`jaxwheel.SpecialPoint`][]).

    **Arguments:**

    - `kind`: a [`jaxwheel.SpecialPoint`][] or its integer value, not `NONE`.

    **Returns:** the name, a string.
    """
    kind = SpecialPoint(int(kind))
    if kind == SpecialPoint.NONE:
        raise ValueError("SpecialPoint.NONE (padding) has no bifurcation name.")
    return kind.name.lower()


class ContinuationStop(eqx.Enumeration):
    """Why a continuation run stopped (`Branch.stop`, `CycleBranch.stop`). The last
    three occur for cycles only.

    **Example:**

    ```python
    branch = jw.boundary_branch(jw.WheelsetParams(speed=30.0),
                                parameter_bounds=(30.0, 60.0))
    bool(branch.stop == jw.ContinuationStop.parameter_bound)  # True
    ```
    """

    max_points = "The branch reached `max_points` points."
    parameter_bound = "The parameter reached a bound of the run."
    step_size_too_small = (
        "The corrector failed with a step below `ds_min` (a branch point, a singular "
        "Jacobian, or a too-large `ds_min`; a cycle may also vanish, e.g. into the "
        "stuck state or a grazing)."
    )
    initial_point_failed = "Newton's method did not converge at the initial point."
    stop_point = "A special point listed in `stop_at` was located."
    period_limit = (
        "The period exceeded `period_limit` times the first one: the branch approaches "
        "a homoclinic orbit (for the wheelset: to the stuck set)."
    )
    branch_point = (
        "The branch reached the one it bifurcated from: a doubled branch a cycle that "
        "repeats after half its returns, an asymmetric branch a symmetric cycle (the "
        "period-doubling or symmetry-breaking point, see `switch_branch`)."
    )


@pretty_repr
class AbstractContinuationAlgorithm(eqx.Module):
    r"""Base class of the continuation algorithms (the method and its knobs; the run
    options are arguments of [`jaxwheel.continuation`][] and
    [`jaxwheel.continue_cycles`][]): [`jaxwheel.PseudoArclength`][] for equilibria,
    [`jaxwheel.CycleContinuation`][] for cycles.

    Both control the step the same way, with these fields: a step of arclength
    $\Delta s$ = `ds` in the $\theta$-weighted norm
    $\|(x, \mu)\|_\theta^2 = \frac{\theta}{n}|x|^2 + (1 - \theta)\mu^2$ (cycles
    measure $x$ relative to the cycle's size) is accepted or rejected; after an
    accepted one whose corrector took at most `fast_steps` iterations it grows,
    $\Delta s \leftarrow \min(\text{grow}\,\Delta s,\ \text{ds\_max})$; after a
    rejected one it shrinks, $\Delta s \leftarrow \text{shrink}\,\Delta s$, and the run
    stops below `ds_min`.

    - `ds`, `ds_min`, `ds_max`: initial, smallest and largest step (array leaves:
      new values do not recompile).
    - `theta`: weight of the state in the arclength norm, in (0, 1).
    - `grow`, `shrink`: step factors after an easy and after a failed correction,
      `grow >= 1`, `0 < shrink < 1`.
    - `fast_steps`: corrector iterations at or below which the step grows.
    """

    ds: eqx.AbstractVar[Array]
    ds_min: eqx.AbstractVar[Array]
    ds_max: eqx.AbstractVar[Array]
    theta: eqx.AbstractVar[Array]
    grow: eqx.AbstractVar[Array]
    shrink: eqx.AbstractVar[Array]
    fast_steps: eqx.AbstractVar[int]

    def __check_init__(self):
        name = type(self).__name__
        try:
            ds, lo, hi, theta, grow, shrink = (
                float(v)
                for v in (
                    self.ds,
                    self.ds_min,
                    self.ds_max,
                    self.theta,
                    self.grow,
                    self.shrink,
                )
            )
        except (jax.errors.ConcretizationTypeError, TypeError):
            return  # traced values: not checked
        if not (0 < lo <= ds <= hi):
            raise ValueError(f"{name} needs 0 < ds_min <= ds <= ds_max.")
        if not (0 < theta < 1):
            raise ValueError(f"{name}.theta must lie in (0, 1).")
        if not (grow >= 1 and 0 < shrink < 1):
            raise ValueError(f"{name} needs grow >= 1 and 0 < shrink < 1.")
        if int(self.fast_steps) != self.fast_steps or self.fast_steps < 0:
            raise ValueError(f"{name}.fast_steps must be an integer >= 0.")


class PseudoArclength(AbstractContinuationAlgorithm):
    r"""Keller's pseudo-arclength continuation with a Newton corrector.

    With $u = (x, \mu)$ and the weighted inner product
    $\langle u, v\rangle_\theta = \frac{\theta}{n} x\cdot y + (1 - \theta)\mu\nu$,
    one step from $u_k$ with unit tangent $t_k$ is

    $$u^{(0)} = u_k + \Delta s\, t_k,\qquad
      f(x, \mu) = 0,\quad \langle t_k, u - u^{(0)}\rangle_\theta = 0,$$

    solved by `solver` (an `optimistix` root finder, Newton by default). The tangent
    solves the bordered system
    $\begin{bmatrix} f_x & f_\mu \\ (W t_k)^T \end{bmatrix} t = e_{n+1}$ with the
    autodiff Jacobian, normalised in $\langle\cdot,\cdot\rangle_\theta$, so its
    orientation is kept through folds. A step is accepted when Newton converges and the
    corrected point lies within `2 ds` of the last one (so the corrector cannot jump to
    a distant branch); then $\Delta s$ grows by `grow` (up to `ds_max`) if Newton took
    at most `fast_steps` iterations. A failed step shrinks $\Delta s$ by `shrink`;
    below `ds_min` the run stops.

    **Arguments:**

    - `ds`, `ds_min`, `ds_max`, `theta`, `grow`, `shrink`, `fast_steps`: the step
      control, shared with [`jaxwheel.CycleContinuation`][] (see
      [`jaxwheel.AbstractContinuationAlgorithm`][]); `ds` is measured in the
      $\theta$-norm, and the first six are array leaves: changing them does not
      recompile.
    - `solver`: root finder of the corrector.
    - `refine_solver`: root finder of the fold and Hopf defining systems.
    - `max_newton_steps`: iteration limit of both.

    Reference: H. B. Keller, *Numerical solution of bifurcation and nonlinear
    eigenvalue problems* (1977); the algorithm/options split follows BifurcationKit's
    `PALC` and `ContinuationPar`.

    **Example:**

    ```python
    algorithm = jw.PseudoArclength(ds=0.05, ds_max=0.5, theta=0.5)
    branch = jw.boundary_branch(jw.WheelsetParams(speed=30.0), algorithm=algorithm,
                                parameter_bounds=(30.0, 60.0))
    ```
    """

    # Array leaves, so that new step sizes do not recompile the loop.
    ds: Array = eqx.field(default=0.01, converter=traced_float)
    ds_min: Array = eqx.field(default=1e-8, converter=traced_float)
    ds_max: Array = eqx.field(default=0.1, converter=traced_float)
    theta: Array = eqx.field(default=0.5, converter=traced_float)
    grow: Array = eqx.field(default=1.5, converter=traced_float)
    shrink: Array = eqx.field(default=0.5, converter=traced_float)
    fast_steps: int = eqx.field(default=4, static=True)
    solver: optx.AbstractRootFinder = optx.Newton(rtol=1e-10, atol=1e-10)
    refine_solver: optx.AbstractRootFinder = optx.Newton(rtol=1e-12, atol=1e-12)
    max_newton_steps: int = eqx.field(default=32, static=True)


@pretty_repr
class AbstractBranch(eqx.Module):
    r"""Base class of the continuation results: a branch of equilibria
    ([`jaxwheel.Branch`][]) or of cycles ([`jaxwheel.CycleBranch`][]). Both answer
    the same questions with the same names:

    - `parameter`: $\mu$ at each point; `states`: the state(s) there (the equilibrium;
      the cycle's section states); `stable`: whether the point is stable;
      `num_points`: how many points are valid.
    - `special_kind` ([`jaxwheel.SpecialPoint`][] values), `special_parameter`,
      `special_index` (the special point lies between the branch points `index` and
      `index + 1`) and `num_special`: the located special points.
    - `stop`: a [`jaxwheel.ContinuationStop`][], why the run ended.

    **Example:**

    ```python
    k = int(branch.num_special)  # any branch
    fold = branch.special_kind[:k] == jw.SpecialPoint.FOLD
    folds = branch.special_parameter[:k][fold]
    ```
    """

    parameter: eqx.AbstractVar[Float[Array, " points"]]
    states: eqx.AbstractVar[Float[Array, "points ..."]]
    stable: eqx.AbstractVar[Bool[Array, " points"]]
    num_points: eqx.AbstractVar[Int[ArrayLike, ""]]
    special_kind: eqx.AbstractVar[Int[Array, " special"]]
    special_parameter: eqx.AbstractVar[Float[Array, " special"]]
    special_index: eqx.AbstractVar[Int[Array, " special"]]
    num_special: eqx.AbstractVar[Int[ArrayLike, ""]]
    stop: eqx.AbstractVar[ContinuationStop]


@pretty_repr(codes={"special_kind": SpecialPoint})
class Branch(AbstractBranch):
    r"""A branch of equilibria, with fixed shapes.

    Arrays of length `max_points` hold the first `num_points` points; the rest is
    padding (NaN, and `stable = False`). Special points fill the first `num_special`
    entries of the `special_*` arrays (kind `SpecialPoint.NONE`, NaN and index -1
    beyond).

    **Fields:**

    - `parameter`: $\mu$ at each point.
    - `states`: the equilibria $x$, shape `(max_points, n)`.
    - `eigenvalues`: eigenvalues of $f_x$ at each point, by decreasing real part.
    - `stable`: all eigenvalues have negative real part.
    - `num_points`: number of valid points.
    - `special_kind`: a `SpecialPoint` value (`FOLD`: $f_x$ singular, $\mu$ extremal;
      `HOPF`: a simple pair $\pm i\omega$).
    - `special_parameter`, `special_states`: the refined special points.
    - `special_frequency`: $\omega$ at a Hopf point (NaN at a fold).
    - `special_index`: the special point lies between the branch points `index` and
      `index + 1`.
    - `num_special`: number of special points found.
    - `stop`: a `ContinuationStop` item, why the run ended.

    **Example:**

    ```python
    import numpy as np
    n = int(branch.num_points)  # branch = jw.continuation(...) or jw.boundary_branch
    mu, x, stable = branch.parameter[:n], branch.states[:n], branch.stable[:n]
    k = int(branch.num_special)
    np.asarray(branch.special_parameter[:k]), np.asarray(branch.special_kind[:k])
    ```
    """

    parameter: Float[Array, " max_points"]
    states: Float[Array, "max_points n"]
    eigenvalues: Complex[Array, "max_points n"]
    stable: Bool[Array, " max_points"]
    num_points: Int[Array, ""]
    special_kind: Int[Array, " max_special"]
    special_parameter: Float[Array, " max_special"]
    special_states: Float[Array, "max_special n"]
    special_frequency: Float[Array, " max_special"]
    special_index: Int[Array, " max_special"]
    num_special: Int[Array, ""]
    stop: ContinuationStop
