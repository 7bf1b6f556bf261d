r"""Branch switching at period-doubling and symmetry-breaking points of cycles.

Independent references: closed forms of a Stuart-Landau circle with a transverse pair
$w = (x_3, x_4)$, run through the same shooting code as a Filippov system (no
friction: every arrival on $\{x_2 = 0\}$ crosses). On the circle $r = 1$ the phase
$\phi$ ($\cos\phi = x_1/r$, $\sin\phi = -x_2/r$) turns at $\dot\phi = 1$, so the
section $\{x_2 = 0, x_1 \ge 0\}$ is reached once per $2\pi$, and $w$ carries

- (twisted, `twist = 1`) a Mobius band: $v = R(-\phi/2)w$ obeys
    $\dot a = (\mu - a^2)a$, $\dot b = -b$, so after one turn $R(\pi) = -I$ gives the
    return map $(a, b) \mapsto (-\varphi_{2\pi}(a), -e^{-2\pi}b)$, $\varphi_t$ the flow
    of $\dot a = \mu a - a^3$. The cycle $w = 0$ has the multipliers $-e^{2\pi\mu}$,
    $-e^{-2\pi}$, $e^{-4\pi}$ (radial): a period doubling at $\mu = 0$. For
    $\mu > 0$, $P^2$ is the time-$4\pi$ flow (the flow is odd), with fixed points
    $a = \pm\sqrt\mu$, $b = 0$: the doubled cycle, of period $4\pi$, section points
    $w = (\pm\sqrt\mu, 0)$, multipliers of $P^2$ $e^{-8\pi\mu}$ ($\dot a$ linearised,
    $\mu - 3a^2 = -2\mu$, over $4\pi$), $e^{-4\pi}$, $e^{-8\pi}$.
- (untwisted, `twist = 0`) the odd field $\dot w = ((\mu - w_1^2)w_1, -w_2)$: the
    cycle $w = 0$ is symmetric, $x(t + \pi) = -x(t)$, with half-map multipliers
    $-e^{\pi\mu}$, $-e^{-\pi}$, $e^{-2\pi}$ (half a turn, then the mirror): a symmetry
    breaking at $\mu = 0$. For $\mu > 0$ the asymmetric cycles $w = (\pm\sqrt\mu, 0)$
    have the multipliers $e^{-4\pi\mu}$, $e^{-2\pi}$, $e^{-4\pi}$ and period $2\pi$.

Both variants are one class (a `twist` leaf), so one compiled integrator per $k$
serves the file.
"""

import jax.numpy as jnp
import numpy as np
import pytest
from jaxtyping import Array

import jaxwheel as jw
from jaxwheel import SpecialPoint


TWO_PI = 2 * np.pi


def _mu(s):
    return s.mu


class TwistedCircle(jw.AbstractFilippovSystem):
    r"""$\dot x_1 = x_2 + x_1(1 - r^2)$, $\dot x_2 = -x_1 + x_2(1 - r^2)$ and, with
    $M = \begin{pmatrix} c & s\\ s & -c\end{pmatrix}$ ($c = \cos\phi$,
    $s = \sin\phi$), $J = \begin{pmatrix} 0 & -1\\ 1 & 0\end{pmatrix}$,
    $a^2 = (|w|^2 + w\cdot Mw)/2$,

    $$\dot w = \tau\Big[\tfrac{\mu - a^2 - 1}{2} + \tfrac{\mu - a^2 + 1}{2}M +
    \tfrac{\dot\phi}{2}J\Big]w + (1 - \tau)\big((\mu - w_1^2)w_1, -w_2\big),$$

    the first term $R(\phi/2)\,\mathrm{diag}(\mu - a^2, -1)\,R(-\phi/2)w +
    \tfrac{\dot\phi}{2}Jw$ written without half angles (single-valued in $x$)."""

    mu: Array
    twist: Array
    stick_bound: Array

    def field(self, x, mode):
        x1, x2, w1, w2 = x
        r2 = x1 * x1 + x2 * x2
        f1, f2 = x2 + x1 * (1 - r2), -x1 + x2 * (1 - r2)
        r = jnp.sqrt(r2)
        c, s = x1 / r, -x2 / r
        dphi = (x2 * f1 - x1 * f2) / r2
        a2 = 0.5 * (w1 * w1 + w2 * w2 + c * (w1 * w1 - w2 * w2) + 2 * s * w1 * w2)
        p, q = 0.5 * (self.mu - a2 - 1), 0.5 * (self.mu - a2 + 1)
        m1 = p * w1 + q * (c * w1 + s * w2) - 0.5 * dphi * w2
        m2 = p * w2 + q * (s * w1 - c * w2) + 0.5 * dphi * w1
        o1, o2 = (self.mu - w1 * w1) * w1, -w2
        t, on = self.twist, jnp.abs(mode)
        return (on * f1, on * f2, t * m1 + (1 - t) * o1, t * m2 + (1 - t) * o2)

    def switching_force(self, x):
        return x[0]


def circle(mu, twist):
    f = lambda v: jnp.asarray(v, dtype=float)  # noqa: E731
    return TwistedCircle(mu=f(mu), twist=f(twist), stick_bound=f(0.0))


def _special(twist, kind):
    orbit = jw.periodic_orbit(circle(-0.1, twist), [1.0, 0.01, 0.01])
    branch = jw.continue_cycles(
        orbit, where=_mu, parameter_bounds=(-0.1, 0.05), stop_at=(kind,)
    )
    return branch, branch.special


def _switched(twist, kind):
    """The old branch, its special point, the switched orbit and the new branch
    continued to mu = 0.02."""
    branch, special = _special(twist, kind)
    (point,) = special
    new = jw.switch_branch(point, where=_mu)
    up = jw.continue_cycles(new, where=_mu, parameter_bounds=(0.0, 0.02))
    return branch, point, new, up


@pytest.fixture(scope="module")
def doubling():
    return _switched(1.0, SpecialPoint.PERIOD_DOUBLING)


@pytest.fixture(scope="module")
def breaking():
    return _switched(0.0, SpecialPoint.SYMMETRY_BREAKING)


def _check_doubled(mu, points, period, mult):
    # the two section points w = (+-sqrt(mu), 0) at x1 = 1; P^2 = time-4pi flow
    a = points[..., 1]
    assert np.max(np.abs(np.abs(a) - np.sqrt(mu)[:, None])) < 1e-6
    np.testing.assert_allclose(a[:, 0], -a[:, 1], rtol=0, atol=1e-9)
    np.testing.assert_allclose(points[..., 0], 1.0, rtol=0, atol=1e-9)
    np.testing.assert_allclose(points[..., 2], 0.0, rtol=0, atol=1e-9)
    # event times at rtol = atol = 1e-10 over 4 pi: 5e-9 measured
    np.testing.assert_allclose(period, 2 * TWO_PI, rtol=0, atol=1e-8)
    ref = np.stack(
        [np.exp(-4 * TWO_PI * mu), np.full_like(mu, np.exp(-2 * TWO_PI))], -1
    )
    # the Jacobian comes from the integrator's sensitivities at rtol 1e-10: 3e-8
    # relative measured (the directions decouple, so even exp(-8 pi) = 1.2e-11)
    np.testing.assert_allclose(mult[:, :2], ref, rtol=1e-6, atol=0)
    np.testing.assert_allclose(mult[:, 2], np.exp(-4 * TWO_PI), rtol=1e-6, atol=0)


def test_period_doubling_located(doubling):
    branch, pd, _, _ = doubling
    # det(DP + I) is linear in exp(2 pi mu) - 1 and the arclength tolerance is 1e-7,
    # so mu* is found to ~1e-7; the multipliers on the way are the closed form
    assert abs(float(pd.parameter)) < 1e-6
    mu = np.asarray(branch.parameter)
    ref = np.stack([-np.exp(TWO_PI * mu), np.full_like(mu, -np.exp(-TWO_PI))], -1)
    np.testing.assert_allclose(branch.map_multipliers[:, :2], ref, rtol=1e-7, atol=0)
    mult = np.asarray(pd.orbit.map_multipliers)
    assert abs(mult[0] + 1) < 1e-6
    np.testing.assert_allclose(pd.orbit.points[0], [1.0, 0.0, 0.0], atol=1e-9)


def test_switch_onto_doubled_branch(doubling):
    _, pd, doubled, up = doubling
    assert doubled.k == 2 * pd.orbit.k == 2
    mu = float(doubled.params.mu)
    # the predictor step is 1e-3 |z*| = 1e-3 along a: the pitchfork gives mu = a^2
    assert abs(mu - 1e-6) < 1e-9
    _check_doubled(
        np.array([mu]),
        np.asarray(doubled.points)[None],
        np.array([float(doubled.period)]),
        np.asarray(doubled.map_multipliers)[None],
    )
    assert float(doubled.trivial_error) < 1e-6
    # and the continued branch, up to mu = 0.02
    assert up.stop == jw.ContinuationStop.parameter_bound and up.num_points >= 3
    assert abs(float(up.parameter[-1]) - 0.02) < 1e-12
    _check_doubled(
        np.asarray(up.parameter),
        np.asarray(up.points),
        np.asarray(up.period),
        np.asarray(up.map_multipliers),
    )
    assert np.all(up.stable) and not up.special


def test_doubled_branch_continues_through_the_branch_point(doubling):
    # back towards mu*: the doubled branch mu = a^2 turns at a = 0 (a fold of the
    # branch, at the singular branch point, where the residual fixes mu only to
    # atol / (4 pi |a|)) onto its other half, the same orbit with the section points
    # exchanged
    _, _, doubled, _ = doubling
    down = jw.continue_cycles(doubled, where=_mu, direction=-1, max_points=12)
    folds = [s for s in down.special if s.kind == SpecialPoint.FOLD]
    assert len(folds) == 1 and abs(float(folds[0].parameter)) < 1e-6
    a0 = float(down.points[0, 0, 1])
    after = np.asarray(down.points[folds[0].index + 1 :, 0, 1])
    assert len(after) >= 3 and np.all(np.sign(after) == -np.sign(a0))
    np.testing.assert_allclose(
        np.abs(after), np.sqrt(down.parameter[folds[0].index + 1 :]), atol=1e-6
    )


def test_switch_errors(doubling):
    _, pd, _, _ = doubling
    # a step too small to leave the old cycle: the result repeats after k returns
    with pytest.raises(RuntimeError, match="larger amplitude"):
        jw.switch_branch(pd, where=_mu, amplitude=1e-8)
    fold = jw.CycleSpecialPoint(
        kind=int(SpecialPoint.FOLD),
        parameter=pd.parameter,
        orbit=pd.orbit,
        rotation_number=jnp.asarray(np.nan),
        index=0,
        trustworthy=True,
    )
    with pytest.raises(ValueError, match="period_doubling or symmetry_breaking"):
        jw.switch_branch(fold, where=_mu)


def test_symmetry_breaking_located(breaking):
    branch, sb, _, _ = breaking
    assert abs(float(sb.parameter)) < 1e-6
    assert np.all(branch.symmetric)
    mu = np.asarray(branch.parameter)
    ref = np.stack([-np.exp(np.pi * mu), np.full_like(mu, -np.exp(-np.pi))], -1)
    np.testing.assert_allclose(
        branch.half_map_multipliers[:, :2], ref, rtol=1e-7, atol=0
    )
    nu = np.asarray(sb.orbit.half_map_multipliers)
    assert abs(nu[0] + 1) < 1e-6 and abs(sb.orbit.map_multipliers[0] - 1) < 1e-6
    # the P-multiplier 1 without a turn of the branch: no fold, no period doubling
    assert [s.kind for s in branch.special] == [SpecialPoint.SYMMETRY_BREAKING]


def _check_asymmetric(mu, points, period, mult, sign):
    np.testing.assert_allclose(points[:, 1], sign * np.sqrt(mu), rtol=0, atol=1e-6)
    np.testing.assert_allclose(points[:, 0], 1.0, rtol=0, atol=1e-9)
    np.testing.assert_allclose(points[:, 2], 0.0, rtol=0, atol=1e-9)
    np.testing.assert_allclose(period, TWO_PI, rtol=0, atol=1e-8)
    ref = np.stack([np.exp(-2 * TWO_PI * mu), np.full_like(mu, np.exp(-TWO_PI))], -1)
    np.testing.assert_allclose(mult[:, :2], ref, rtol=1e-6, atol=0)
    np.testing.assert_allclose(mult[:, 2], np.exp(-2 * TWO_PI), rtol=1e-6, atol=0)


def test_switch_onto_asymmetric_branch(breaking):
    _, sb, asym, up = breaking
    assert asym.k == sb.orbit.k == 1
    assert bool(sb.orbit.symmetric) and not bool(asym.symmetric)
    # the mirror image -x_s differs from the arrival from below by 2|x3| / |x3|
    assert abs(float(asym.mirror_distance) - 2) < 1e-6
    mu = float(asym.params.mu)
    assert abs(mu - 1e-6) < 1e-9
    _check_asymmetric(
        np.array([mu]),
        np.asarray(asym.points),
        np.array([float(asym.period)]),
        np.asarray(asym.map_multipliers)[None],
        1.0,
    )
    assert up.stop == jw.ContinuationStop.parameter_bound and up.num_points >= 3
    assert not np.any(up.symmetric) and np.all(up.stable) and not up.special
    _check_asymmetric(
        np.asarray(up.parameter),
        np.asarray(up.points[:, 0]),
        np.asarray(up.period),
        np.asarray(up.map_multipliers),
        1.0,
    )
    # the other sign of the step: the mirror image, x3 = -sqrt(mu)
    mirror = jw.switch_branch(sb, where=_mu, amplitude=-1e-3)
    _check_asymmetric(
        np.array([float(mirror.params.mu)]),
        np.asarray(mirror.points),
        np.array([float(mirror.period)]),
        np.asarray(mirror.map_multipliers)[None],
        -1.0,
    )
    # continued back through the branch point onto the mirror image
    down = jw.continue_cycles(asym, where=_mu, direction=-1, max_points=12)
    (fold,) = [s for s in down.special if s.kind == SpecialPoint.FOLD]
    assert abs(float(fold.parameter)) < 1e-6
    after = np.asarray(down.points[fold.index + 1 :, 0, 1])
    assert len(after) >= 3 and np.all(after < 0)
