"""How the analyses are compiled (jaxwheel/_misc/compile.py): XLA:CPU's classic fusion
emitters for the analyses' kernels, XLA's default with `JAXWHEEL_FUSION_EMITTERS=1`.
The two emitters round differently in the last bits; an analysis must give the same
answer either way, to its own tolerance."""

import json
import os
import subprocess
import sys

import numpy as np

import jaxwheel as jw
from jaxwheel._misc import compile as jw_compile


def test_options_follow_the_environment(monkeypatch):
    # an option XLA does not know is refused, and then no options are asked for
    assert not jw_compile._accepted({"xla_no_such_option_in_any_xla": True})
    classic = (
        dict(jw_compile._CLASSIC) if jw_compile._accepted(jw_compile._CLASSIC) else {}
    )
    no_mover = {"xla_disable_hlo_passes": "reshape-mover"}

    def options():
        jw_compile.analysis_compiler_options.cache_clear()
        return jw_compile.analysis_compiler_options()

    try:
        monkeypatch.delenv("JAXWHEEL_FUSION_EMITTERS", raising=False)
        monkeypatch.delenv("JAXWHEEL_RESHAPE_MOVER", raising=False)
        assert options() == classic | no_mover
        monkeypatch.setenv("JAXWHEEL_RESHAPE_MOVER", "1")
        assert options() == classic
        monkeypatch.setenv("JAXWHEEL_FUSION_EMITTERS", "1")
        assert options() == {}
    finally:
        monkeypatch.undo()
        jw_compile.analysis_compiler_options.cache_clear()


_CHILD = """
import json, jax
jax.config.update("jax_enable_x64", True)
import jaxwheel as jw
from jaxwheel._misc.compile import analysis_compiler_options
h = jw.boundary_hopf(jw.WheelsetParams(), search=(1.0, 1000.0))
print(json.dumps({"options": analysis_compiler_options(), "speed": float(h.parameter)}))
"""


def test_both_emitters_give_the_hopf_speed():
    # the Hopf speed is a bracketed root of B(V) to rounding: the emitters' last-bit
    # differences move it by a few ulps; 1e-12 relative leaves three orders of margin
    env = dict(os.environ, JAXWHEEL_FUSION_EMITTERS="1", JAXWHEEL_NO_CACHE="1")
    out = subprocess.run(
        [sys.executable, "-c", _CHILD],
        env=env,
        capture_output=True,
        text=True,
        check=True,
        timeout=600,
    )
    child = json.loads(out.stdout.strip().splitlines()[-1])
    assert child["options"] == {}
    here = jw.boundary_hopf(jw.WheelsetParams(), search=(1.0, 1000.0))
    np.testing.assert_allclose(float(here.parameter), child["speed"], rtol=1e-12)
    # docs/model.md's reference value, at its tolerance
    np.testing.assert_allclose(child["speed"], 44.3788, atol=1e-4)


def test_one_lane_of_the_loop_takes_the_analysis_options(monkeypatch):
    # an eager call of one lane (and its jax.jacfwd, which batches only the
    # tangents) compiles the loop through `_one_lane`, where the classic emitters
    # apply; under a jax.vmap of the start or the parameters it runs as a native
    # batch with XLA's default. The lane is the same either way, to the
    # integration's tolerance: measured 6e-16 in the section points (rtol 1e-12)
    # and 1.9e-9 in the return map's Jacobian (its rtol 1e-10, entries up to 3.3);
    # bounds 1e-10 and 1e-8
    import jax
    import jax.numpy as jnp

    seen = []
    real = jw_compile._AnalysisJit._get

    def spy(self, top):
        seen.append((self._fun.__name__, top))
        return real(self, top)

    monkeypatch.setattr(jw_compile._AnalysisJit, "_get", spy)
    x0 = jnp.array([0.01, 0.0, 0.0, 0.0])
    tol = dict(rtol=1e-12, atol=1e-12)

    def sec(v):
        return jw.poincare(jw.WheelsetParams(speed=v), x0, n_points=4, **tol).points

    one = sec(50.0)
    assert seen == [("_one_lane", True)]
    seen.clear()
    both = jax.vmap(sec)(jnp.array([50.0, 52.0]))
    assert seen == []  # the native batch
    np.testing.assert_allclose(both[0], one, rtol=0, atol=1e-10)
    z = jnp.array([0.0223797, 0.0026445, -0.461615])

    def ret(z, v=50.0):
        return jw.return_map(jw.WheelsetParams(speed=v), z)[0]

    jac = jax.jacfwd(ret)(z)
    assert seen == [("_one_lane", True)]
    seen.clear()
    jacs = jax.vmap(jax.jacfwd(ret), in_axes=(None, 0))(z, jnp.array([50.0, 52.0]))
    assert seen == []
    np.testing.assert_allclose(jacs[0], jac, rtol=0, atol=1e-8)


def test_eager_grad_takes_the_analysis_options(monkeypatch):
    # an eager jax.grad/jax.vjp/jax.linearize of an analysis compiles one top-level
    # kernel with the options (the primal and its linear map's columns), as JAX
    # refuses options on a jit it stages into its own linearization; under an outer
    # jax.jit the outer compile's options apply. The derivative of the Hopf speed
    # (a Newton root with an implicit-function rule) is the same as JAX's own
    # linearization's to a few ulps of its rounding (rtol 1e-10), and a central
    # difference of the located speed agrees to its truncation (step 1e-4
    # relative: ~1e-8; rtol 1e-5)
    import jax
    import jax.numpy as jnp

    seen = []
    real = jw_compile._linearized_call

    def spy(kernel, *args):
        seen.append(kernel._fun.__name__)
        return real(kernel, *args)

    monkeypatch.setattr(jw_compile, "_linearized_call", spy)
    p = jw.WheelsetParams()

    def speed(fs):
        q = p.replace(static_friction=fs)
        return jw.boundary_hopf(q, guess=44.0).parameter

    fs = jnp.asarray(float(p.static_friction))
    eager = jax.grad(speed)(fs)
    assert seen == ["_boundary_hopf_impl"]
    seen.clear()
    jax.jit(jax.grad(speed)).lower(fs)  # traced, not compiled: the staged path
    assert seen == []
    h = 1e-4 * float(fs)
    fd = (speed(fs + h) - speed(fs - h)) / (2 * h)
    np.testing.assert_allclose(eager, fd, rtol=1e-5)
    assert seen == []
    # forward use of an eager linearization: the same kernel, the same columns
    # (jax.vmap of an eager jax.grad is tests/test_tuning.py's, against a loop)
    value, lin = jax.linearize(speed, fs)
    assert seen == ["_boundary_hopf_impl"]
    np.testing.assert_allclose(lin(jnp.asarray(2.0)), 2.0 * eager, rtol=1e-12)
    # (the value is the columns kernel's: another program than the primal's, so
    # equal to the root's rounding, as the emitters' test above)
    np.testing.assert_allclose(value, speed(fs), rtol=1e-12)
    # nothing to differentiate in the analysis: its primal kernel, the eager one
    seen.clear()
    np.testing.assert_array_equal(jax.grad(lambda c: c * speed(fs))(1.0), speed(fs))
    assert seen == ["_boundary_hopf_impl"]
    # more components than columns are worth: JAX's own linearization, which
    # compiles with XLA's defaults
    seen.clear()
    monkeypatch.setattr(jw_compile, "_MAX_COLUMNS", 0)
    np.testing.assert_allclose(jax.grad(speed)(fs), eager, rtol=1e-10)
