"""Lyapunov exponents: QR method and two nearby orbits, smooth and nonsmooth.

References: published Lorenz exponents and its exact divergence; the closed-form
spectrum of a piecewise-linear Filippov system through its saltation matrices; the
Floquet multipliers of the wheelset's return map at V = 50 m/s; the stick-phase
linearisation at V = 40 m/s.

Compilation dominates the run time (one integrator per system and configuration), so
each system is used with one configuration throughout.
"""

import argparse
import json

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxwheel as jw
from jaxwheel._analysis.lyapunov import lyapunov_spectrum
from jaxwheel._analysis.lyapunov_qr import flow_lyapunov_spectrum
from jaxwheel._analysis.lyapunov_results import _generic_frame
from jaxwheel._analysis.lyapunov_two_orbit import flow_largest_exponent
from jaxwheel.cli._lyapunov import register
from jaxwheel.plot._lyapunov import plot_lyapunov


# --- Lorenz (sigma 10, rho 28, beta 8/3) ---------------------------------------------
SIGMA, RHO, BETA = 10.0, 28.0, 8.0 / 3.0
# Sprott, "Chaos and Time-Series Analysis" (2003), table of Lyapunov exponents
LORENZ_SPECTRUM = np.array([0.9056, 0.0, -14.5723])
LORENZ_X0 = np.array([1.0, 1.0, 20.0])


def lorenz(t, x, args):
    return jnp.stack(
        [
            SIGMA * (x[1] - x[0]),
            x[0] * (RHO - x[2]) - x[1],
            x[0] * x[1] - BETA * x[2],
        ]
    )


class LorenzFlow(eqx.Module):
    """The Lorenz flow map through diffrax (forward-mode differentiable)."""

    def __call__(self, x, dt):
        sol = diffrax.diffeqsolve(
            diffrax.ODETerm(lorenz),
            diffrax.Tsit5(),
            0.0,
            dt,
            0.01,
            x,
            stepsize_controller=diffrax.PIDController(rtol=1e-8, atol=1e-8),
            adjoint=diffrax.ForwardMode(),
            max_steps=100_000,
        )
        return sol.ys[-1]


def test_lorenz_spectrum():
    # 1000 time units after 10: the finite-time error of lambda_1 is ~0.01 here (the
    # standard error says the same); 0.03 needs no more. The sum of the exponents is
    # the divergence -(sigma + 1 + beta) at every instant, so it is exact to the
    # integration tolerance whatever the length.
    spec = flow_lyapunov_spectrum(
        LorenzFlow(), LORENZ_X0, time=1000.0, transient=10.0, interval=0.5
    )
    np.testing.assert_allclose(spec.exponents, LORENZ_SPECTRUM, atol=0.03)
    assert float(jnp.sum(spec.exponents)) == pytest.approx(
        -(SIGMA + 1 + BETA), abs=1e-5
    )
    assert np.all(spec.stderr < 0.02)
    assert spec.running.shape == (2000, 3)
    np.testing.assert_allclose(spec.running[-1], spec.exponents)
    np.testing.assert_allclose(np.asarray(spec.times)[[0, -1]], [0.5, 1000.0])


def test_lorenz_two_orbits_and_noise_warning():
    pair_flow = jax.vmap(LorenzFlow(), in_axes=(0, None))
    big = flow_largest_exponent(
        pair_flow,
        LORENZ_X0,
        time=500.0,
        transient=10.0,
        separation=1e-6,
        noise=1e-10,
    )
    assert float(big.exponent) == pytest.approx(LORENZ_SPECTRUM[0], abs=0.06)
    assert not bool(big.noise_limited)
    assert big.running.shape == (1000,)
    # the same separation with a noise estimate near it: flagged and warned
    with pytest.warns(RuntimeWarning, match="integration noise"):
        noisy = flow_largest_exponent(
            pair_flow, LORENZ_X0, time=1.0, separation=1e-6, noise=1e-7
        )
    assert bool(noisy.noise_limited)
    assert float(noisy.noise_bound) == pytest.approx(1e-7 / (1e-6 * 0.5))


def test_linear_flow_batched_and_validated():
    rates = jnp.array([0.3, -0.2, -1.0])

    def flow(x, dt):
        return x * jnp.exp(rates * dt)

    x0 = jnp.ones((2, 3))
    spec = flow_lyapunov_spectrum(flow, x0, time=5.0, transient=20.0, interval=0.25)
    assert spec.exponents.shape == (2, 3)
    assert spec.running.shape == (2, 20, 3)
    np.testing.assert_allclose(
        spec.exponents, np.broadcast_to(rates, (2, 3)), atol=1e-9
    )
    two = flow_lyapunov_spectrum(
        flow, x0[0], time=5.0, transient=20.0, interval=0.25, num_exponents=2
    )
    np.testing.assert_allclose(two.exponents, rates[:2], atol=1e-9)
    with pytest.raises(ValueError, match="interval"):
        flow_lyapunov_spectrum(flow, x0, time=1.0, interval=0.0)
    with pytest.raises(ValueError, match="num_exponents"):
        flow_lyapunov_spectrum(flow, x0, time=1.0, num_exponents=4)
    with pytest.warns(RuntimeWarning, match="multiple"):
        flow_lyapunov_spectrum(flow, x0, time=1.1, interval=0.25)
    # a failing orbit is marked, not silently averaged
    bad = flow_lyapunov_spectrum(
        lambda x, dt: x / 0.0 * 0.0, x0[0], time=1.0, throw=False
    )
    assert np.all(np.isnan(bad.exponents))
    assert int(bad.result._value) == int(jw.RESULTS.nonfinite_state._value)


# --- a piecewise-linear Filippov system with a closed-form spectrum ------------------
class Relay(jw.AbstractFilippovSystem):
    r"""$\ddot q + 2c\dot q + q = F\operatorname{sign}\dot q$ (a relay-feedback
    oscillator: the switched force feeds energy in, the viscous damping takes it out)
    padded with $\dot a = -a$, $\dot b = -2b$. In the dry-friction form of the engine
    the "friction" is $-F\operatorname{sign}\dot q$ with a negative bound $-F$, so
    every arrival on $\Sigma$ crosses and nothing sticks.

    Each half-turn is a half-period $\pi/\omega$ ($\omega^2 = 1 - c^2$) of a linear
    spiral about $q = \mp F$, whose flow map there is exactly $-e^{-\rho}I$,
    $\rho = c\pi/\omega$; the half-map of the turning amplitude is
    $A \mapsto F + (A + F)e^{-\rho}$, with the stable fixed point
    $A^* = F\coth(\rho/2)$ and derivative $e^{-\rho}$. So the exponents of the cycle
    are $\{0, -c\}$ (period $2\pi/\omega$, multiplier $e^{-2\rho}$), and $-1, -2$.
    The saltation matrix of each crossing has determinant
    $(A^* + F)/(A^* - F) = e^{\rho}$, which turns the smooth flow's $\{-c, -c\}$
    (what a Jacobian without the switch-time sensitivity gives) into $\{0, -c\}$.
    """

    damping: float
    relay: float

    @property
    def stick_bound(self):
        return -self.relay

    def field(self, x, mode):
        q, v, a, b = x
        s = jnp.abs(mode)
        return (s * v, s * (-q - 2 * self.damping * v + mode * self.relay), -a, -2 * b)

    def switching_force(self, x):
        return x[0]


C_RELAY, F_RELAY = 0.2, 1.0
OMEGA = np.sqrt(1 - C_RELAY**2)
RHO_RELAY = C_RELAY * np.pi / OMEGA
A_STAR = F_RELAY / np.tanh(RHO_RELAY / 2)
RELAY_SPECTRUM = np.array([0.0, -C_RELAY, -1.0, -2.0])
RELAY_WITHOUT_SALTATION = np.array([-C_RELAY, -C_RELAY, -1.0, -2.0])


def test_relay_spectrum_matches_saltation_closed_form():
    system = Relay(C_RELAY, F_RELAY)
    # on the cycle, and off it (it converges: the cycle attracts at rate c)
    x0 = jnp.array([[A_STAR, 0.0, 0.0, 0.0], [0.5 * A_STAR, 0.3, 1.0, -1.0]])
    spec = lyapunov_spectrum(
        system, x0, time=100.0, transient=20.0, interval=0.5, rtol=1e-10, atol=1e-10
    )
    # the zero exponent converges as 1/time (the flow speed varies along the cycle)
    np.testing.assert_allclose(
        spec.exponents, np.stack([RELAY_SPECTRUM] * 2), atol=5e-3
    )
    # log|det| over the averaging window is exact: the divergence -2c - 3 and
    # log det S = rho at each of the N crossings (on the cycle: every pi/omega)
    half = np.pi / OMEGA
    crossings = np.floor(120.0 / half) - np.floor(20.0 / half)
    exact_sum = -2 * C_RELAY - 3 + RHO_RELAY * crossings / 100.0
    assert float(jnp.sum(spec.exponents[0])) == pytest.approx(exact_sum, abs=1e-7)
    # dropping the switch-time sensitivity would give -c twice: the engine does not
    assert np.all(np.abs(spec.exponents[:, 0] - RELAY_WITHOUT_SALTATION[0]) > 0.15)
    # and the cycle is where the closed form says, after one period
    period = 2 * np.pi / OMEGA
    back = jw.simulate(system, x0[0], period, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(back.x_final[0], A_STAR, rtol=1e-8)


# --- the wheelset ---------------------------------------------------------------------
P = jw.WheelsetParams()
# docs/model.md: symmetric period-1 cycle at V = 50 m/s, its section point and period
CYCLE_POINT = np.array([0.0223797, 0.0, 0.00264452, -0.461615])
CYCLE_PERIOD = 0.194144
# eigenvalues of jax.jacfwd of jw.return_map at that point, rtol = atol = 1e-10
# (the third multiplier, ~1e-34, is below rounding there and is not compared)
CYCLE_MULTIPLIERS = np.array([1.35430478e-01, 2.62378847e-06])
# one configuration for every wheelset run below (and the CLI test): one compilation;
# 0.05 s intervals resolve the fast creep modes (about -230 /s)
WHEELSET_RUN = dict(interval=0.05, rtol=1e-9, atol=1e-9)


def test_wheelset_cycle_exponents_are_log_multipliers_over_period():
    spec = lyapunov_spectrum(
        P.replace(speed=50.0), CYCLE_POINT, time=40.0, transient=5.0, **WHEELSET_RUN
    )
    lam = np.asarray(spec.exponents)
    assert abs(lam[0]) < 5e-3
    expected = np.log(CYCLE_MULTIPLIERS) / CYCLE_PERIOD  # -10.298, -66.19 /s
    np.testing.assert_allclose(lam[1:3], expected, rtol=2e-3)
    # the fast creep mode: resolved at this interval, far below the others
    assert spec.resolution < lam[3] < 3 * lam[2]
    assert np.all(np.asarray(spec.resolved))
    assert int(spec.result._value) == 0


def test_wheelset_stuck_state_collapses_the_sliding_direction():
    # V = 40, stuck from the start at |psi| < psi*: y is frozen, psi sits on the
    # segment of stuck equilibria, psidot relaxes to -lambda V y / (a r0) at the rate
    # of the yaw creep damping, and ydot is collapsed onto Sigma (the flow map is
    # singular: exponent -inf). The stick phase is linear in the tangent, so the
    # engine's QR must equal the same QR iteration on the exact interval map
    # expm(A dt) P, with A the stick field's Jacobian and P the collapse of ydot.
    params = P.replace(speed=40.0)
    x0 = jnp.array([0.0, 0.0, 3e-5, 0.0])
    spec = lyapunov_spectrum(params, x0, time=1.0, **WHEELSET_RUN)
    a = jax.jacfwd(lambda x: jw.stick_field(0.0, x, params))(x0)
    dt = WHEELSET_RUN["interval"]
    step = jax.scipy.linalg.expm(a * dt) @ jnp.diag(jnp.array([1.0, 0.0, 1.0, 1.0]))
    q, logs = _generic_frame(4, 4, a.dtype), 0.0
    for _ in range(20):
        q, r = jnp.linalg.qr(step @ q)
        logs = logs + jnp.log(jnp.abs(jnp.diag(r)))
    expected = np.sort(np.asarray(logs))[::-1]  # per unit time: T = 1 s
    lam = np.asarray(spec.exponents)
    # y and psi: neutral, but psi drifts at -lambda V y / (a r0), so their finite-time
    # exponents are of order +-log(c T)/T, not 0
    np.testing.assert_allclose(lam[:2], expected[:2], rtol=1e-6, atol=1e-6)
    # psidot, the creep damping (-448 /s): nothing moves, so only the step cap
    # (EventDrivenSolver.dtmax, 2 ms: h lambda = -0.9) sets the accuracy of the
    # discrete decay: Dopri5's R(z) - exp(z) ~ z^6/3600 gives 4e-4 relative
    assert lam[2] == pytest.approx(expected[2], rel=1e-3)
    assert lam[3] < 0.5 * spec.resolution  # collapsed, not a spurious neutral one
    assert np.asarray(spec.resolved).tolist() == [True, True, True, False]


def test_cli_lyapunov_json(capsys):
    parser = argparse.ArgumentParser(prog="jaxwheel")
    register(parser.add_subparsers(dest="command", required=True))
    argv = "lyapunov --speed 40 --x0 0,0,3e-5,0 --time 1 --transient 0 --json"
    argv += " --interval 0.05 --rtol 1e-9 --atol 1e-9"
    args = parser.parse_args(argv.split())
    assert args.func(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert len(out["exponents"]) == 4
    assert out["exponents"][2] < -400
    # the collapsed direction (-inf) is not resolved: null and flagged, no bound
    assert out["exponents"][3] is None and out["stderr"][3] is None
    assert out["resolved"] == [True, True, True, False]
    assert out["sum"] is None and "resolution" not in out
    assert out["interval"] == 0.05


def test_cli_lyapunov_default_resolves_the_spectrum(capsys):
    # `jaxwheel lyapunov --speed 50` with the default interval: every exponent is
    # resolved, the slow ones are the log Floquet multipliers over the period
    # (-10.298, -66.19 /s, the test above) and the fast creep mode is far below them
    # (-227 /s in the README's run). At the paper's 0.5 s (the old default) the last
    # two came out -64.8 and -69.1: both are flagged here.
    parser = argparse.ArgumentParser(prog="jaxwheel")
    register(parser.add_subparsers(dest="command", required=True))
    argv = "lyapunov --speed 50 --time 5 --transient 5 --json".split()
    args = parser.parse_args(argv)
    assert args.func(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["resolved"] == [True] * 4
    lam = out["exponents"]
    # the cycle's neutral direction: a finite-time estimate of 0 is O(1/T)
    assert abs(lam[0]) < 1.0 / 5.0, lam
    expected = np.log(CYCLE_MULTIPLIERS) / CYCLE_PERIOD
    # 5 s of averaging at rtol 1e-7: 3 % (the long run above agrees to 2e-3)
    np.testing.assert_allclose(lam[1:3], expected, rtol=3e-2, err_msg=str(lam))
    assert lam[3] < 2 * lam[2], lam
    assert out["interval"] <= 0.0625
    args = parser.parse_args(argv + ["--interval", "0.5"])
    assert args.func(args) == 0
    coarse = json.loads(capsys.readouterr().out)
    assert coarse["resolved"][:2] == [True, True]
    assert coarse["resolved"][3] is False and coarse["exponents"][3] is None


def test_plot_running_estimates(tmp_path):
    def flow(x, dt):
        return x * jnp.exp(jnp.array([0.3, -1.0]) * dt)

    spec = flow_lyapunov_spectrum(flow, jnp.ones(2), time=5.0)
    ax = plot_lyapunov(spec)
    assert len(ax.lines) >= 2
    ax.figure.savefig(tmp_path / "lyapunov.png")
    assert (tmp_path / "lyapunov.png").stat().st_size > 0
    big = flow_largest_exponent(
        flow, jnp.ones(2), time=5.0, transient=10.0, separation=1e-3
    )
    assert float(big.exponent) == pytest.approx(0.3, abs=1e-9)
    ax = plot_lyapunov(big, bands=False)
    assert ax.get_legend() is not None


def test_default_interval_resolves_a_wide_spectrum():
    # closed form: a linear flow with exponents 0.3, -1 and -200 (a fast mode like
    # the wheelset's creep modes). At the paper's 0.5 s the fast tangent shrinks by
    # e^-100 against the leading one per interval, far below rounding (e^-36): its
    # estimate is only a bound and must be flagged; the default chooses an interval
    # short enough to resolve it.
    # in a skewed basis: with orthogonal eigenvectors the aligned frame would keep
    # the fast direction exactly (no rounding mixes into it), which a nonlinear flow
    # never does
    rates = jnp.array([0.3, -1.0, -200.0])
    basis = jnp.array([[1.0, 0.5, 0.3], [0.0, 1.0, 0.4], [0.2, 0.0, 1.0]])

    def flow(x, dt):
        return basis @ (jnp.exp(rates * dt) * jnp.linalg.solve(basis, x))

    spec = flow_lyapunov_spectrum(flow, jnp.ones(3), time=5.0, transient=20.0)
    # the ladder 0.5 / 2^j: spread 200.3 x dt <= 18 at dt = 0.0625
    assert spec.interval == 0.0625
    assert np.all(np.asarray(spec.resolved))
    np.testing.assert_allclose(spec.exponents, rates, rtol=1e-9, atol=1e-9)
    coarse = flow_lyapunov_spectrum(
        flow, jnp.ones(3), time=5.0, transient=20.0, interval=0.5
    )
    assert np.asarray(coarse.resolved).tolist() == [True, True, False]
    # what the flag guards against: the resolved ones are exact (1e-9), the
    # unresolved one is rounding residue (-211 here)
    np.testing.assert_allclose(coarse.exponents[:2], rates[:2], rtol=1e-9)
    assert abs(float(coarse.exponents[2]) + 200.0) > 1.0
    with pytest.raises(ValueError, match="interval"):
        jax.jit(lambda x: flow_lyapunov_spectrum(flow, x, time=1.0).exponents)(
            jnp.ones(3)
        )
