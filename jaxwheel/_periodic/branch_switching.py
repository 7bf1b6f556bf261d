"""Branch switching at a cycle bifurcation: `switch_branch` starts the emanating
branch of a `CycleSpecialPoint` of `jaxwheel._periodic.cycle_continuation` (a
pitchfork's asymmetric mirror pair, a period doubling's doubled cycle) from the
critical eigenvector of the (half) map."""

import numpy as np

from .._continuation.lens import _speed, as_lens, Where
from .._continuation.types import bifurcation_name, SpecialPoint
from .cycle_continuation import _Continuer
from .cycle_types import CycleContinuation, CycleSpecialPoint
from .orbit import _half_jacobian, _mirror, _orbit, _symmetric_tolerance, PeriodicOrbit
from .shooting import _Z


# ---------------------------------------------------------------------------------
# Branch switching
# ---------------------------------------------------------------------------------


def _critical_vector(matrix, value):
    """The real unit eigenvector of `matrix` for its eigenvalue nearest `value`,
    its largest component positive (a reproducible sense for `amplitude`)."""
    eig, vec = np.linalg.eig(matrix)
    j = int(np.argmin(np.abs(eig - value)))
    v = np.real(vec[:, j])
    v = v / np.linalg.norm(v)
    return v * np.sign(v[int(np.argmax(np.abs(v)))])


def switch_branch(
    point: CycleSpecialPoint,
    *,
    where: Where = _speed,
    amplitude: float = 1e-3,
    algorithm: CycleContinuation = CycleContinuation(),
) -> PeriodicOrbit:
    r"""Switch from a located period-doubling or symmetry-breaking point onto the
    branch that bifurcates there: the period-doubled cycle, or an asymmetric cycle.

    Both are pitchforks of a fixed-point problem $F(z, \mu) = 0$ through the old
    cycle $(z^*, \mu^*)$, with a critical eigenvector $v$ ($|v| = 1$):

    - period doubling of a period-$k$ cycle: $D_zP^k v = -v$, and the new problem is
        $F(z, \mu) = P^{2k}(z;\mu) - z$, in which $D_zP^{2k} = (D_zP^k)^2$ has the
        multiplier $+1$ with the same $v$;
    - symmetry breaking of a symmetric cycle ($P^k = G^2$, $G$ the half map; see the
        notes of `jaxwheel._periodic.orbit`): $DG\,v = -v$, so $D_zP^k v = v$, and
        the new problem is $F(z, \mu) = P^k(z;\mu) - z$ itself.

    In either, $(v, 0)$ and the old branch's tangent $t_1 = (z^{*\prime}, 1)$ span
    the null space of $[D_zF,\ \partial_\mu F]$ at the branch point, and the new
    branch leaves it along $(v, 0)$. As in AUTO's branch switching (Doedel, Keller
    & Kernevez 1991), the predictor is a step $\varepsilon$ along $v$,

    $$u^{(0)} = (z^* + \varepsilon v,\ \mu^*),\qquad
    \varepsilon = \text{amplitude}\cdot|z^*| ,$$

    and Newton's method (the corrector of [`jaxwheel.continue_cycles`][], $\mu$ free)
    solves

    $$F(z, \mu) = 0,\qquad \langle n, u - u^{(0)}\rangle = 0,\qquad
    n = (v, 0) - \frac{\langle (v, 0), t_1\rangle}{\langle t_1, t_1\rangle}\,t_1 ,$$

    in the weighted inner product of [`jaxwheel.CycleContinuation`][]. Making $n$
    orthogonal to $t_1$ keeps the old branch off the hyperplane near $u^*$ (with
    $n = (v, 0)$ it would cross it at $\mu - \mu^* = \varepsilon /
    (v\cdot z^{*\prime})$, which a large $\varepsilon$ can reach first); $t_1$ comes
    from $(D_zP^k - I)z^{*\prime} = -\partial_\mu P^k$ at a period doubling and from
    the half map, $(DG - I)z^{*\prime} = -\partial_\mu G$, at a symmetry breaking
    (where $D_zP^k - I$ is singular). On a pitchfork the new cycle lies at
    $\mu - \mu^* = O(\varepsilon^2)$; the sign of `amplitude` selects the half of
    it: (near $\mu^*$) the doubled cycle started at its other section point, or the
    mirror image.

    The result is checked to be new: a doubled orbit must not repeat after $k$
    returns, $|z_k - z_0| > \delta|z_0|$, and an asymmetric one must not be its own
    mirror image (`mirror_distance` $> \delta$), with $\delta$ the tolerance by
    which [`jaxwheel.PeriodicOrbit`][] decides symmetry
    ($\max(10^{-6}, 10^3\,$`newton_rtol`$)$).

    **Arguments:**

    - `point`: a [`jaxwheel.CycleSpecialPoint`][] of kind `PERIOD_DOUBLING` or
        `SYMMETRY_BREAKING`, from [`jaxwheel.continue_cycles`][].
    - `where`: the lens (or field name) of the continuation parameter that located
        it.
    - `amplitude`: $\varepsilon/|z^*|$, the size of the predictor step relative to
        the cycle (Euclidean norm of the section coordinates); negative for the other
        half of the new branch. Small enough for the pitchfork's leading terms to
        dominate: at the wheelset's period doubling of the asymmetric period-2 cycle
        (60.128 m/s), $\pm 10^{-2}$ already lands 0.2 and 1 m/s away, and
        $5\cdot 10^{-2}$ on another cycle at 46 m/s.
    - `algorithm`: the corrector's options and shooting tolerances.

    **Returns:** the new [`jaxwheel.PeriodicOrbit`][] (`k` doubled at a period
    doubling), a start for [`jaxwheel.continue_cycles`][]. Away from the branch
    point, `direction` $= \operatorname{sign}(\mu - \mu^*)$, the run follows the
    new branch. Towards it, the run reaches the branch point, where the corrector
    may either turn onto the branch's other half (a fold there) or cross onto the
    old branch, whose cycles then repeat after $k$ returns or are symmetric
    (the wheelset's period-4 branch from 60.128 m/s does the latter even at
    `ds = 0.002`): the other half is better reached by the opposite `amplitude`.
    For a period doubling it is the same set of orbits anyway.

    **Example:**

    ```python
    branch = jw.continue_cycles(orbit, stop_at=(jw.SpecialPoint.PERIOD_DOUBLING,))
    (pd,) = branch.special
    doubled = jw.switch_branch(pd)  # doubled.k == 2 * orbit.k
    jw.continue_cycles(doubled, parameter_bounds=(pd.parameter, pd.parameter + 0.5))
    ```
    """
    kind = SpecialPoint(int(point.kind))
    if kind not in (
        SpecialPoint.PERIOD_DOUBLING,
        SpecialPoint.SYMMETRY_BREAKING,
    ):
        raise ValueError(
            "switch_branch starts from a period_doubling or symmetry_breaking point, "
            f"got a {bifurcation_name(kind)}."
        )
    if not np.isfinite(amplitude) or amplitude == 0:
        raise ValueError(f"amplitude must be finite and nonzero, got {amplitude}.")
    orbit = point.orbit
    where = as_lens(where, orbit.params)
    c = _Continuer(orbit, where, algorithm)
    sh = c.sh
    mu0 = float(where(orbit.params))
    z0 = np.asarray(orbit.points[0], dtype=float)
    ev = c.evaluate(np.concatenate([z0, [mu0]]))
    if not ev.ok:
        raise RuntimeError("The cycle at the special point does not return.")
    eye = np.eye(3)
    if kind == SpecialPoint.PERIOD_DOUBLING:
        matrix, d_mu = ev.jacobian, ev.d_mu
        k_new = 2 * c.k
    else:
        i, dist = _mirror(ev, c.params)
        if i is None or dist >= _symmetric_tolerance(sh):
            raise ValueError("A symmetry-breaking point needs a symmetric cycle.")
        matrix = _half_jacobian(ev, i)
        d_mu = -ev.run.devent_states[4, i][_Z]
        k_new = c.k
    nu = np.linalg.eigvals(matrix)
    if np.min(np.abs(nu + 1)) > 1e-2:
        raise ValueError(
            f"No multiplier near -1 at the {bifurcation_name(kind)} point (nearest "
            f"{nu[int(np.argmin(np.abs(nu + 1)))]:.6g}): locate it first."
        )
    v = _critical_vector(matrix, -1.0)
    t_old = np.concatenate([np.linalg.solve(matrix - eye, -d_mu), [1.0]])
    w = c._weights(z0)
    e_v = np.concatenate([v, [0.0]])
    normal = e_v - np.sum(w * e_v * t_old) / np.sum(w * t_old * t_old) * t_old
    u_pred = np.concatenate([z0 + amplitude * np.linalg.norm(z0) * v, [mu0]])
    # the same corrector and shooting kernel, on the new problem (k_new returns)
    c.k = k_new
    out = c.correct(u_pred, w * normal)
    if out is None:
        raise RuntimeError(
            f"The corrector did not converge from the {bifurcation_name(kind)} point "
            f"with amplitude {amplitude:g}: try a smaller amplitude (or raise "
            "CycleContinuation.max_corrector_steps)."
        )
    u, ev_new, steps = out
    params = c.params_at(u[3])
    new = _orbit(ev_new, params, c.dparams, sh, steps, True)
    pts = np.asarray(new.points)
    if kind == SpecialPoint.PERIOD_DOUBLING:
        gap = float(np.linalg.norm(pts[orbit.k] - pts[0]) / np.linalg.norm(pts[0]))
        repeated = gap <= _symmetric_tolerance(sh)
        what = f"a period-{orbit.k} cycle (|z_k - z_0|/|z_0| = {gap:.2e})"
    else:
        repeated = bool(new.symmetric)
        what = f"a symmetric cycle (mirror distance {float(new.mirror_distance):.2e})"
    if repeated:
        # near the start the step was too small to leave the old cycle; far from it
        # Newton left the neighbourhood of the branch point (a step too large)
        moved = np.sqrt(np.sum(w * (u - u_pred) ** 2))
        step = np.sqrt(np.sum(w * (u_pred - np.concatenate([z0, [mu0]])) ** 2))
        hint = (
            "use a larger amplitude"
            if moved <= 10 * step
            else f"far from the {bifurcation_name(kind)} at {mu0:.8g}: use a smaller "
            "amplitude"
        )
        raise RuntimeError(
            f"switch_branch converged onto {what} at {float(u[3]):.8g}, {hint}."
        )
    return new
