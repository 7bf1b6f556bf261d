"""Pseudo-arclength continuation: textbook branches with closed-form special points,
and the wheelset's boundary equilibria (docs/model.md)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxwheel as jw  # noqa: F401  (enables x64)
from jaxwheel._continuation.continuation import continuation
from jaxwheel._continuation.special_points import hopf_test_function
from jaxwheel._continuation.types import ContinuationStop, PseudoArclength, SpecialPoint
from jaxwheel._stationary.hopf import boundary_hopf
from jaxwheel._stationary.states import boundary_branch, stationary_set


P = jw.WheelsetParams()
SEARCH = (1.0, 1000.0)  # the speed search of every boundary_hopf call (one compile)


def _specials(branch, kind):
    m = int(branch.num_special)
    sel = np.asarray(branch.special_kind)[:m] == int(kind)
    return (
        np.asarray(branch.special_parameter)[:m][sel],
        np.asarray(branch.special_states)[:m][sel],
    )


def _points(branch):
    n = int(branch.num_points)
    return np.asarray(branch.parameter)[:n], np.asarray(branch.states)[:n]


def _identity(p):
    return p


_TRACES = {"polynomial": 0, "brusselator": 0}


def _polynomial(x, p):
    # x' = mu + c1 x + c2 x^2 + c3 x^3: one compiled continuation for both 1-D tests.
    _TRACES["polynomial"] += 1  # runs only while tracing
    c1, c2, c3 = p["c"]
    return p["mu"] + c1 * x + c2 * x**2 + c3 * x**3


def _mu(p):
    return p["mu"]


def _run_polynomial(coefficients, x0, mu0, bounds):
    return continuation(
        _polynomial,
        jnp.array([x0]),
        {"mu": mu0, "c": jnp.array(coefficients)},
        _mu,
        PseudoArclength(ds=0.05, ds_max=0.1),
        max_points=200,
        parameter_bounds=bounds,
        direction=-1,
    )


def test_fold_of_quadratic():
    # x' = mu - x^2: branches x = +-sqrt(mu) meet in a fold at mu = 0, x = 0. The fold
    # is refined by Newton on its defining system, so 1e-8 is loose (quadratic
    # convergence gives ~1e-13); points on the branch satisfy mu = x^2 to the
    # corrector tolerance.
    branch = _run_polynomial((0.0, -1.0, 0.0), 1.0, 1.0, (-1.0, 2.0))
    mu, x = _specials(branch, SpecialPoint.FOLD)
    assert int(branch.num_special) == 1 and mu.shape == (1,)
    assert abs(mu[0]) < 1e-8 and abs(x[0, 0]) < 1e-8
    p, xs = _points(branch)
    np.testing.assert_allclose(p, xs[:, 0] ** 2, atol=1e-9)
    # upper branch (f_x = -2x < 0) stable, lower branch unstable
    stable = np.asarray(branch.stable)[: int(branch.num_points)]
    np.testing.assert_array_equal(stable, xs[:, 0] > 0)
    assert branch.stop == ContinuationStop.parameter_bound
    assert p[-1] == 2.0  # the last point is corrected onto the bound

    from jaxwheel.plot import plot_branch

    ax = plot_branch(branch, xlabel="mu")
    assert [line.get_label() for line in ax.lines] == ["stable", "unstable", "fold"]


def test_s_curve_two_folds_without_retrace():
    # x' = mu + x - x^3: mu = x^3 - x has folds at x = +-1/sqrt(3),
    # mu = -+2/(3 sqrt 3) (closed form, 1e-8 as above); the middle branch is unstable
    # (f_x = 1 - 3x^2 > 0). Same field object and options as the fold test: the
    # compiled loop is reused for the new coefficients, `_polynomial` not retraced.
    _run_polynomial((0.0, -1.0, 0.0), 1.0, 1.0, (-1.0, 2.0))
    before = _TRACES["polynomial"]
    branch = _run_polynomial((1.0, 0.0, -1.0), 1.5, 1.875, (-2.0, 2.0))
    assert _TRACES["polynomial"] == before, "continuation retraced"
    mu, x = _specials(branch, SpecialPoint.FOLD)
    mu_fold = 2 / (3 * np.sqrt(3))
    np.testing.assert_allclose(mu, [-mu_fold, mu_fold], atol=1e-8)
    np.testing.assert_allclose(x[:, 0], [1 / np.sqrt(3), -1 / np.sqrt(3)], atol=1e-8)
    _, xs = _points(branch)
    stable = np.asarray(branch.stable)[: int(branch.num_points)]
    np.testing.assert_array_equal(stable, np.abs(xs[:, 0]) > 1 / np.sqrt(3))


def _family(x, p):
    # One compiled continuation for both 2-D tests: s = 1 gives the Brusselator
    # x' = a - (b + 1) x + x^2 y, y' = b x - x^2 y; s = 0 the saddle x' = b x, y' = -y.
    _TRACES["brusselator"] += 1  # runs only while tracing
    a, b, s = p["a"], p["b"], p["s"]
    brusselator = jnp.array(
        [a - (b + 1) * x[0] + x[0] ** 2 * x[1], b * x[0] - x[0] ** 2 * x[1]]
    )
    saddle = jnp.array([b * x[0], -x[1]])
    return s * brusselator + (1 - s) * saddle


def _b(p):
    return p["b"]


def _run_family(x0, a, b0, s):
    return continuation(
        _family,
        jnp.asarray(x0),
        {"a": a, "b": b0, "s": s},
        _b,
        PseudoArclength(ds=0.05, ds_max=0.2),
        max_points=100,
        parameter_bounds=(0.0, 6.0),
    )


def test_brusselator_hopf_and_no_retrace():
    # Brusselator equilibrium (a, b/a), Hopf at b = 1 + a^2 with omega = a (closed
    # form). The defining system is solved by Newton, so 1e-8 is loose. A second run
    # with a new `a` must reuse the compiled loop: the field is not retraced.
    for a in (1.5, 2.0):
        before = _TRACES["brusselator"]
        branch = _run_family([a, 1.0 / a], a, 1.0, 1.0)
        if a == 2.0:
            assert _TRACES["brusselator"] == before, "continuation retraced"
        mu, x = _specials(branch, SpecialPoint.HOPF)
        assert mu.shape == (1,)
        np.testing.assert_allclose(mu[0], 1 + a**2, atol=1e-8)
        np.testing.assert_allclose(x[0], [a, (1 + a**2) / a], atol=1e-8)
        m = int(branch.num_special)
        np.testing.assert_allclose(branch.special_frequency[:m], a, atol=1e-8)
        p, xs = _points(branch)
        np.testing.assert_allclose(xs[:, 0], a, atol=1e-9)
        stable = np.asarray(branch.stable)[: int(branch.num_points)]
        np.testing.assert_array_equal(stable, p < 1 + a**2)


def test_neutral_saddle_is_not_a_hopf_point():
    # Saddle x' = b x, y' = -y for b in [0.5, 6]: eigenvalues b and -1 (real) sum to
    # zero at b = 1, so the bialternate test changes sign there, but there is no Hopf
    # point: the refinement must reject it.
    eig_before = jnp.array([0.9 + 0j, -1.0 + 0j])
    eig_after = jnp.array([1.1 + 0j, -1.0 + 0j])
    assert hopf_test_function(eig_before) * hopf_test_function(eig_after) < 0
    branch = _run_family([0.0, 0.0], 1.0, 0.5, 0.0)
    p, _ = _points(branch)
    assert p[0] == 0.5 and p[-1] == 6.0
    assert int(branch.num_special) == 0


def _conicity(p):
    return p.conicity


def test_boundary_equilibria_continued_in_speed_and_conicity():
    # f+'s boundary equilibrium continued in V (35-65 m/s) and f-'s in conicity at
    # V = 50: the states do not move (psi* is V- and lambda-independent), and the
    # Hopf point detected on each branch is the nonsmooth Hopf point B = 0 of
    # boundary_hopf (independent code: test function + Newton in V), to 1e-8. Both
    # runs share one compilation (side, lens and step sizes are data).
    x_plus, x_minus = jw.boundary_equilibria(P)
    branch = boundary_branch(
        P.replace(speed=35.0),
        algorithm=PseudoArclength(ds=0.5, ds_max=1.0),
        side=1,
        max_points=100,
        parameter_bounds=(35.0, 65.0),
    )
    v, xs = _points(branch)
    assert v[0] == 35.0 and v[-1] == 65.0
    np.testing.assert_allclose(xs, np.broadcast_to(x_plus, xs.shape), atol=1e-15)
    mu, _ = _specials(branch, SpecialPoint.HOPF)
    assert mu.shape == (1,)
    np.testing.assert_allclose(mu[0], 44.37880, atol=1e-4)  # docs/model.md
    hopf = boundary_hopf(P, search=SEARCH)
    np.testing.assert_allclose(mu[0], hopf.parameter, atol=1e-8)
    stable = np.asarray(branch.stable)[: int(branch.num_points)]
    np.testing.assert_array_equal(stable, v < mu[0])

    branch = boundary_branch(
        P.replace(conicity=0.05),
        _conicity,
        PseudoArclength(ds=0.005, ds_max=0.02),
        side=-1,
        max_points=100,
        parameter_bounds=(0.05, 0.5),
    )
    lam, xs = _points(branch)
    assert lam[0] == 0.05 and lam[-1] == 0.5
    np.testing.assert_allclose(xs, np.broadcast_to(x_minus, xs.shape), atol=1e-15)
    lam_h, _ = _specials(branch, SpecialPoint.HOPF)
    assert lam_h.shape == (1,)
    hopf = boundary_hopf(P.replace(conicity=float(lam_h[0])), search=SEARCH)
    np.testing.assert_allclose(hopf.parameter, 50.0, atol=1e-8)


def test_stuck_interval_closed_form():
    # psi* solves F_R(psi*/Psi) = F_s/2 with F_R = mu N (1 - (1 - u/3)^3):
    # u* = 3 (1 - (1 - F_s/(2 mu N))^(1/3)), psi* = u* Psi mu N / C (exact algebra,
    # so 1e-12 relative; the foundation's Newton converges to rounding). One vmapped
    # call over (F_s, V, lambda) triples; psi* must not depend on V or lambda.
    fs = np.array([100.0, 1200.0, 1200.0, 1200.0, 1200.0, 2500.0, 5000.0])
    speed = np.array([50.0, 50.0, 40.0, 60.0, 120.0, 50.0, 50.0])
    conicity = np.array([0.15, 0.15, 0.15, 0.15, 0.02, 0.15, 0.15])
    batch = jw.stack_params(
        [
            P.replace(static_friction=f, speed=v, conicity=c)
            for f, v, c in zip(fs, speed, conicity)
        ]
    )
    sets = jax.vmap(stationary_set)(batch)
    mu_n, c, psi_c = 1.0e4, 6.5630e6, 0.54219
    u = 3 * (1 - (1 - fs / (2 * mu_n)) ** (1 / 3))
    psi = u * psi_c * mu_n / c
    np.testing.assert_allclose(sets.yaw_max, psi, rtol=1e-12)
    np.testing.assert_allclose(sets.yaw_min, -psi, rtol=1e-12)
    np.testing.assert_allclose(sets.x_plus[:, 2], psi, rtol=1e-12)
    for k in (2, 3, 4):  # other V, and V = 120 with lambda = 0.02: same state
        np.testing.assert_array_equal(sets.x_plus[k], sets.x_plus[1])
    # docs/model.md psi* at the defaults, 1e-9 absolute
    assert abs(float(sets.yaw_max[1]) - 5.05937e-5) < 1e-9
    # mirror symmetry: both boundary Jacobians have the same spectrum
    np.testing.assert_allclose(sets.eigenvalues_plus, sets.eigenvalues_minus)
    # stable below V_H = 44.38 m/s, unstable above (at F_s = 1200)
    np.testing.assert_array_equal(np.asarray(sets.stable)[1:4], [False, True, False])
    assert bool(sets.stable[4])  # 120 m/s < V_H(0.02) = 123.72 m/s


def test_field_name_is_the_lens():
    # "b" names the same leaf as lambda p: p["b"]: the same compiled run (the lens
    # enters as a mask), so the branches agree exactly; on WheelsetParams the name
    # "conicity" equals the lens p.conicity in boundary_branch and boundary_hopf.
    by_lens = _run_family([1.5, 1.0 / 1.5], 1.5, 1.0, 1.0)
    by_name = continuation(
        _family,
        jnp.asarray([1.5, 1.0 / 1.5]),
        {"a": 1.5, "b": 1.0, "s": 1.0},
        "b",
        PseudoArclength(ds=0.05, ds_max=0.2),
        max_points=100,
        parameter_bounds=(0.0, 6.0),
    )
    assert int(by_name.num_points) == int(by_lens.num_points) > 10
    np.testing.assert_array_equal(by_name.parameter, by_lens.parameter)
    np.testing.assert_array_equal(by_name.special_parameter, by_lens.special_parameter)
    q = P.replace(conicity=0.05)
    hopf_lens = boundary_hopf(q.replace(speed=50.0), _conicity, guess=0.1)
    hopf_name = boundary_hopf(q.replace(speed=50.0), "conicity", guess=0.1)
    assert float(hopf_name.parameter) == float(hopf_lens.parameter)
    assert jw.lens_fields(P, "conicity") == jw.lens_fields(P, _conicity)
    assert jw.lens_fields(P, lambda p: (p.mass, p.speed)) == ("mass", "speed")
    assert jw.as_lens("conicity", P)(P) is _conicity(P)


def test_mistyped_field_name_is_a_value_error_naming_it():
    with pytest.raises(ValueError, match="'conicty' is not a field of WheelsetParams"):
        boundary_branch(P, "conicty")
    with pytest.raises(ValueError, match="'conicty' is not a field of WheelsetParams"):
        boundary_hopf(P, "conicty")
    with pytest.raises(ValueError, match="'c' is not a field of dict"):
        continuation(_family, jnp.zeros(2), {"a": 1.0, "b": 1.0, "s": 0.0}, "c")
    with pytest.raises(ValueError, match="'conicty' is not a field"):
        jw.lens_fields(P, ["mass", "conicty"])
    with pytest.raises(TypeError, match="where must be a lens"):
        jw.as_lens(3, P)


def test_one_special_point_enumeration_and_one_stop():
    # The integer values are stored in Branch.special_kind (equilibria: 1, 2 as
    # before) and compared by CycleSpecialPoint.kind; names come from the enum.
    assert {k.name: int(k) for k in jw.SpecialPoint} == {
        "NONE": 0,
        "FOLD": 1,
        "HOPF": 2,
        "PERIOD_DOUBLING": 3,
        "NEIMARK_SACKER": 4,
        "SYMMETRY_BREAKING": 5,
        "CROSSING_SLIDING": 6,
    }
    assert jw.bifurcation_name(6) == "crossing_sliding"
    assert jw.bifurcation_name(jw.SpecialPoint.HOPF) == "hopf"
    names = [
        "max_points",
        "parameter_bound",
        "step_size_too_small",
        "initial_point_failed",
        "stop_point",
        "period_limit",
        "branch_point",
    ]
    assert list(ContinuationStop._name_to_item) == names
    assert not hasattr(jw, "CycleBifurcation") and not hasattr(jw, "CycleStop")


def test_cycle_continuation_is_a_continuation_algorithm():
    cyc = jw.CycleContinuation(ds=0.02, ds_max=0.1)
    assert isinstance(cyc, jw.AbstractContinuationAlgorithm)
    assert isinstance(PseudoArclength(), jw.AbstractContinuationAlgorithm)
    assert issubclass(jw.CycleBranch, jw.AbstractBranch)
    assert issubclass(jw.Branch, jw.AbstractBranch)
    # the same step-control fields, checked by the same rule
    step = ("ds", "ds_min", "ds_max", "theta", "grow", "shrink")
    for alg in (cyc, PseudoArclength()):
        assert all(jnp.shape(getattr(alg, n)) == () for n in step)
    for cls in (jw.CycleContinuation, PseudoArclength):
        with pytest.raises(ValueError, match=f"{cls.__name__} needs 0 < ds_min"):
            cls(ds=1.0, ds_max=0.5)
        with pytest.raises(ValueError, match="theta must lie in"):
            cls(theta=1.0)
    with pytest.raises(NotImplementedError, match="continue_cycles"):
        continuation(_family, jnp.zeros(2), {"a": 1.0, "b": 1.0, "s": 0.0}, _b, cyc)
