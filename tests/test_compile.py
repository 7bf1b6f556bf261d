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
    expected = (
        dict(jw_compile._CLASSIC) if jw_compile._accepted(jw_compile._CLASSIC) else {}
    )
    try:
        monkeypatch.delenv("JAXWHEEL_FUSION_EMITTERS", raising=False)
        jw_compile.analysis_compiler_options.cache_clear()
        assert jw_compile.analysis_compiler_options() == expected
        monkeypatch.setenv("JAXWHEEL_FUSION_EMITTERS", "1")
        jw_compile.analysis_compiler_options.cache_clear()
        assert jw_compile.analysis_compiler_options() == {}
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
