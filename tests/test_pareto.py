"""The Pareto front by the epsilon-constraint method (`jw.pareto_front`).

Independent references: a quadratic objective under a linear constraint, whose front,
optima and multipliers have a closed form (the projection onto a half-plane); the
envelope theorem (the multiplier is the front's slope) against a difference of the
front's values.
"""

import json

import jax.numpy as jnp
import matplotlib
import numpy as np
import pytest

import jaxwheel as jw
import jaxwheel.plot


matplotlib.use("Agg")


_TRACES = []


class Distance(jw.AbstractObjective):
    # f = (x - 0.5)^2 + (y - 1)^2, x = K_s / 1e6, y = F_k / 1000
    name = "distance"
    unit = "1"

    def evaluate(self, params):
        _TRACES.append(1)  # runs when traced, not when a compiled step runs
        x = params.spring_stiffness / 1e6
        y = params.kinetic_friction / 1000.0
        return (x - 0.5) ** 2 + (y - 1.0) ** 2, jnp.array(True)


class Margin(jw.AbstractObjective):
    # g = x + 0.1 y
    name = "margin"
    unit = "1"

    def evaluate(self, params):
        x = params.spring_stiffness / 1e6
        y = params.kinetic_friction / 1000.0
        return x + 0.1 * y, jnp.array(True)


TARGETS = (0.5, 0.7, 0.9, 1.1)


@pytest.fixture(scope="module")
def front():
    return jw.pareto_front(
        Distance(),
        Margin(),
        jw.WheelsetParams(),
        ["spring_stiffness", "kinetic_friction"],
        TARGETS,
        progress=False,
    )


def test_front_of_a_quadratic_matches_the_closed_form(front):
    # min |z - z0|^2 s.t. n.z >= t, z0 = (0.5, 1), n = (1, 0.1): for t <= n.z0 = 0.6
    # the constraint is idle (z* = z0, f* = 0); above, z* = z0 + (t - 0.6) n / |n|^2,
    # f* = (t - 0.6)^2 / |n|^2 and the multiplier df*/dt = 2 (t - 0.6) / |n|^2.
    # tune stops at a scaled projected gradient of 1e-6 and a constraint violation
    # of 1e-8. Measured: optima within 1.0e-7 (their scale is 1), values 1.6e-9,
    # multipliers 3.1e-8; the tolerances leave a factor 6-30
    n2 = 1.01
    t = np.asarray(TARGETS)
    over = np.maximum(t - 0.6, 0.0)
    z = np.stack([0.5 + over / n2, 1.0 + 0.1 * over / n2], axis=1)
    got = np.asarray(front.optima) / np.array([1e6, 1000.0])
    np.testing.assert_allclose(got, z, atol=1e-6)
    np.testing.assert_allclose(front.values, over**2 / n2, atol=1e-8)
    np.testing.assert_allclose(front.multipliers, 2 * over / n2, atol=1e-6)
    assert np.asarray(front.active).tolist() == [False, True, True, True]
    assert np.all(np.asarray(front.converged))
    np.testing.assert_allclose(front.constraint_values, np.maximum(t, 0.6), atol=1e-7)
    assert front.free == ("spring_stiffness", "kinetic_friction")


def test_multipliers_are_the_slope_of_the_front(front):
    # envelope theorem: df*/dt = mu, checked against the central difference of the
    # front's own values at the middle active targets (exact for this quadratic:
    # f* is a parabola in t, so the central difference is its derivative)
    f = np.asarray(front.values)
    mu = np.asarray(front.multipliers)
    slope = (f[3] - f[1]) / (TARGETS[3] - TARGETS[1])
    np.testing.assert_allclose(mu[2], slope, rtol=1e-4)


def test_front_reports_as_a_table_a_dict_and_a_figure(front, tmp_path):
    text = front.table()
    assert "distance" in text and "margin" in text and "spring_stiffness" in text
    assert len(text.splitlines()) == 1 + len(TARGETS)
    # one "restored" column, "yes" exactly in the rows of the restored solves
    assert text.splitlines()[0].split().count("restored") == 1
    for row, restored in zip(text.splitlines()[1:], np.asarray(front.restored)):
        assert row.split()[6] == ("yes" if restored else "no")
    d = json.loads(json.dumps(front.as_dict()))
    assert d["objective"] == "distance" and len(d["points"]) == len(TARGETS)
    assert d["points"][0]["active"] is False
    assert "ParetoFront" in repr(front)
    fig = jaxwheel.plot.plot_pareto_front(front)
    fig.savefig(tmp_path / "front.png")
    assert (tmp_path / "front.png").stat().st_size > 0


def test_new_targets_do_not_recompile(front):
    # the fixture compiled the step for these objectives; the bounds are arrays of
    # the problem (not static fields of its constraints), so a front at new
    # targets and a new start runs the same kernels without tracing the objective
    before = len(_TRACES)
    again = jw.pareto_front(
        Distance(),
        Margin(),
        jw.WheelsetParams(spring_stiffness=1.1e6),
        ["spring_stiffness", "kinetic_friction"],
        (0.75, 0.95),
        progress=False,
    )
    assert len(_TRACES) == before
    np.testing.assert_allclose(
        again.values, (np.array([0.15, 0.35]) ** 2) / 1.01, atol=1e-8
    )


def test_bad_input_names_the_parameter():
    p = jw.WheelsetParams()
    with pytest.raises(ValueError, match="targets"):
        jw.pareto_front(Distance(), Margin(), p, ["spring_stiffness"], [])
    with pytest.raises(ValueError, match="targets"):
        jw.pareto_front(Distance(), Margin(), p, ["spring_stiffness"], [np.nan])
    with pytest.raises(TypeError, match="constraint"):
        jw.pareto_front(Distance(), lambda q: q.mass, p, ["spring_stiffness"], [1.0])


def test_tune_restores_an_infeasible_end_onto_the_constraint():
    # one step of the augmented Lagrangian from the defaults ends with g = x + 0.1 y
    # below its bound 1.1; tune moves that end onto the constraint by the least
    # change of the scaled parameters (jaxwheel._tuning.restore). For a linear g one
    # Gauss-Newton step is exact: the step is along the scaled gradient, i.e. in
    # parameter space along (s_K^2 / 1e6, 0.1 s_F^2 / 1000) with s the scales (the
    # start's values, no bounds given), and g lands tol/2 = 5e-7 (scaled by the
    # bound: 5.5e-7) inside
    p0 = jw.WheelsetParams()
    res = _one_step(Margin(), match="restored to the constraints")
    end = np.asarray(res.history_points[0, -1])  # where the solve stopped
    assert _margin(end) < 1.1 - 1e-3  # infeasible: the test means something
    assert bool(res.restored[0]) and not bool(res.converged[0])
    assert "restored to the constraints in 1 evaluations" in res.reason[0]
    got = _check_reported(res)
    assert _margin(got) == pytest.approx(1.1 + 5.5e-7, abs=1e-12)
    s = np.array([p0.spring_stiffness, p0.kinetic_friction])
    direction = np.array([s[0] ** 2 / 1e6, 0.1 * s[1] ** 2 / 1000.0])
    step = got - end
    cos = step @ direction / (np.linalg.norm(step) * np.linalg.norm(direction))
    assert cos == pytest.approx(1.0, abs=1e-12)
    assert res.as_dict()["restored"] is True


def _margin(z):
    return z[0] / 1e6 + 0.1 * z[1] / 1000.0


def _one_step(constraint, match, lower=1.1, max_steps=1):
    # max_steps augmented-Lagrangian steps of Distance s.t. constraint >= lower, from
    # the defaults (K_s = 1e6 N/m, F_k = 1000 N: g = 1.1)
    with pytest.warns(UserWarning, match=match):
        return jw.tune(
            Distance(),
            jw.WheelsetParams(),
            ["spring_stiffness", "kinetic_friction"],
            constraints=[jw.Constraint(constraint, lower=lower)],
            max_steps=max_steps,
            progress=False,
        )


def _check_reported(res):
    # the values reported are the objective's and the constraint's at the point
    got = np.asarray(res.optimum)
    assert float(res.constraint_values[0]) == pytest.approx(_margin(got), abs=1e-14)
    assert float(res.value) == pytest.approx(
        (got[0] / 1e6 - 0.5) ** 2 + (got[1] / 1000.0 - 1.0) ** 2, rel=1e-12
    )
    return got


class FailingMargin(Margin):
    # g = x + 0.1 y, whose evaluation fails (NaN, not differentiable) for y > 1.01
    def evaluate(self, params):
        fails = params.kinetic_friction / 1000.0 > 1.01
        g, _ = super().evaluate(params)
        return jnp.where(fails, jnp.nan, g), ~fails


def test_restoration_that_cannot_reach_the_constraint_says_so():
    # as above (the solve ends at x = 0.75, y = 1), but g cannot be evaluated
    # beyond y = 1.01, and the correction moves y by 0.1 per unit of x: the bound
    # needs x + 0.1 y to grow by 0.35, y by 0.035. The full Gauss-Newton step lands
    # where the evaluation fails, the shorter ones stop short. The start is
    # reported unrestored, where its solve stopped, with the values evaluated there
    # (not the failed trial's zeros)
    res = _one_step(FailingMargin(), match="restoring feasibility failed")
    assert not bool(res.restored[0]) and not bool(res.converged[0])
    got = _check_reported(res)
    np.testing.assert_array_equal(got, np.asarray(res.history_points[0, -1]))
    assert _margin(got) < 1.1


def test_zero_steps_evaluates_the_start_and_restores_it():
    # max_steps=0: no quasi-Newton step; a feasible start is reported as it is,
    # an infeasible one is moved onto the constraint (the closed form: the same
    # least-norm step along the scaled gradient as above, here from the start)
    # (a start evaluated and not stepped is "not converged": step limit, a warning)
    at = _one_step(Margin(), match="step limit", lower=1.0, max_steps=0)
    np.testing.assert_array_equal(np.asarray(at.optimum), [1e6, 1000.0])
    assert float(at.value) == pytest.approx(0.25, rel=1e-14)  # (1 - 0.5)^2 + 0
    assert not bool(at.restored[0]) and int(at.num_steps[0]) == 0
    moved = _one_step(Margin(), match="restored", lower=1.2, max_steps=0)
    got = _check_reported(moved)
    assert _margin(got) == pytest.approx(1.2 + 0.5e-6 * 1.2, abs=1e-12)
    # along (s_K^2 / 1e6, 0.1 s_F^2 / 1000) = (1e6, 100) from (1e6, 1000)
    step = got - np.array([1e6, 1000.0])
    assert step[1] / step[0] == pytest.approx(1e-4, rel=1e-10)


def test_checkpoint_keeps_finished_solves_and_resumes(front, tmp_path, monkeypatch):
    # an interrupted front (its first two targets) resumed to all four: the two
    # read back are not solved again, and every point equals the uninterrupted
    # front's exactly (the solves chain only through the stored results)
    import jaxwheel._tuning.pareto as pareto

    calls = []
    real = pareto.tune

    def counting(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(pareto, "tune", counting)
    args = (Distance(), Margin(), jw.WheelsetParams())
    where = ["spring_stiffness", "kinetic_friction"]
    store = tmp_path / "front"
    first = jw.pareto_front(*args, where, TARGETS[:2], progress=False, checkpoint=store)
    assert len(calls) == 2
    assert sorted(p.name for p in store.iterdir()) == [
        "config.json",
        "point_00000.pkl",
        "point_00001.pkl",
    ]
    resumed = jw.pareto_front(*args, where, TARGETS, progress=False, checkpoint=store)
    assert len(calls) == 4  # the last two only
    for got in (resumed, first):
        n = len(got.targets)
        np.testing.assert_array_equal(got.values, front.values[:n])
        np.testing.assert_array_equal(got.optima, front.optima[:n])
        np.testing.assert_array_equal(got.multipliers, front.multipliers[:n])
    assert resumed.results[0].free == front.results[0].free
    assert resumed.table() == front.table()
    # all four finished: nothing is solved again
    jw.pareto_front(*args, where, TARGETS, progress=False, checkpoint=store)
    assert len(calls) == 4
    # other arguments, or another target in a finished place, are refused
    with pytest.raises(ValueError, match="bounds"):
        jw.pareto_front(
            *args,
            where,
            TARGETS,
            bounds={"kinetic_friction": (0.0, 2000.0)},
            progress=False,
            checkpoint=store,
        )
    with pytest.raises(ValueError, match="target 0.7, not 0.75"):
        jw.pareto_front(*args, where, (0.5, 0.75), progress=False, checkpoint=store)
    # a damaged point is named and solved again
    (store / "point_00003.pkl").write_bytes(b"truncated")
    with pytest.warns(UserWarning, match="point_00003.pkl is damaged"):
        again = jw.pareto_front(*args, where, TARGETS, progress=False, checkpoint=store)
    assert len(calls) == 5
    np.testing.assert_array_equal(again.values, front.values)
