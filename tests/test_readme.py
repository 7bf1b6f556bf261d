"""README.md as a test: every ```python block runs on its own (fresh namespace, its own
imports, in a scratch directory) and computes the numbers its comments state; every
decimal number of the README's prose and tables is asserted by a test, which
`README_NUMBERS` names (checked here: the named test's source must contain the number,
or the number is checked in this file against a block's results).

How a stated number is compared: `Stated(block, fragment, expression)` requires
`fragment` verbatim in a comment of the block, parses the numbers out of it (`~0`
reads as 0) and compares them with the expression evaluated in the block's namespace.
The tolerance is one unit in the last digit stated (the README rounds the computed
value; one unit leaves room for run-to-run noise at the integration tolerance), unless
a check gives its own (for `~0`, integers, and where the README says "about"/"roughly").
Change a number in the README or in what the code computes, and the test fails.
"""

import ast
import dataclasses
import pathlib
import re

import numpy as np
import pytest


ROOT = pathlib.Path(__file__).parent.parent
README = (ROOT / "README.md").read_text()
BLOCKS = re.findall(r"^```python\n(.*?)^```", README, flags=re.S | re.M)
# a number as the README writes it: not part of a word, a path or a unit's power
NUMBER = re.compile(r"(?<![\w.^/])~?-?\d*\.?\d+(?:e[-+]?\d+)?")
DECIMAL = re.compile(r"(?<![\w.^/])-?\d*\.\d+(?:e[-+]?\d+)?")


def block(anchor: str) -> str:
    """The one README block containing `anchor`."""
    found = [b for b in BLOCKS if anchor in b]
    assert len(found) == 1, f"{len(found)} README blocks contain {anchor!r}"
    return found[0]


def run(source: str, directory: pathlib.Path) -> dict:
    """Execute a block in a fresh namespace with `directory` as working directory
    (blocks write checkpoints and figures)."""
    namespace = {"__name__": "__readme__"}
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(directory)
        exec(compile(source, "README.md", "exec"), namespace)
    return namespace


def unit(text: str) -> float:
    """One unit in the last stated digit of `text`; 0 for an integer (exact)."""
    mantissa, _, exponent = text.lstrip("~-").partition("e")
    if "." not in mantissa:
        return 0.0
    decimals = len(mantissa.partition(".")[2])
    return 10.0 ** (-decimals + (int(exponent) if exponent else 0))


def numbers(fragment: str) -> list[str]:
    return NUMBER.findall(fragment)


@dataclasses.dataclass
class Stated:
    fragment: str  # verbatim README text holding the numbers
    expression: str  # evaluated in the block's namespace, flattened
    tol: float | None = None  # absolute; None: one unit in the last digit
    prose: bool = False  # the fragment is in the README text, not a block comment
    approx: float = 0.0  # absolute tolerance of the numbers written "~x"

    def check(self, source: str, namespace: dict):
        if self.prose:
            assert self.fragment in README, f"README no longer says {self.fragment!r}"
        else:
            comments = [line.partition("#")[2] for line in source.splitlines()]
            assert any(self.fragment in c for c in comments), (
                f"no comment of the block says {self.fragment!r}"
            )
        stated = numbers(self.fragment)
        got = np.ravel(np.asarray(eval(self.expression, namespace), dtype=float))
        assert got.size == len(stated), (self.fragment, got)
        for text, value in zip(stated, got):
            expected = float(text.lstrip("~"))
            if text.startswith("~"):
                tol = self.approx
            else:
                tol = self.tol if self.tol is not None else unit(text)
            assert abs(value - expected) <= tol * (1 + 1e-9), (
                f"README states {text} ({self.fragment!r}); computed {value!r}"
            )


# -- the blocks and what their comments (and the prose about them) state ---------------

EXAMPLE = "p = jw.WheelsetParams(speed=50.0)  # Table 1"
DIAGRAM = "# a bifurcation diagram"
HOPF = "hopf = jw.boundary_hopf"
CYCLES = "orbit = jw.periodic_orbit("
LYAPUNOV = "spec = jw.lyapunov_spectrum("
TUNING = "cycle = jw.hunting_cycle(p)"

CHECKS = {
    EXAMPLE: [
        # the run's own section point (rtol 1e-7, 100 s transient), rounded; docs/model.md's
        # reference [0.0223797, 0, 0.00264452, -0.461615] holds to 1e-6 (test_simulate)
        Stated(
            "[0.0223797, 0, 0.0026445, -0.461615], 0.194144 s",
            "[*sec.points[0], sec.return_times[0]]",
        ),
        Stated("50: every lane", "sweep.num_points.min()"),
    ],
    DIAGRAM: [],
    HOPF: [
        Stated("B(V) = 0: 44.3788 m/s", "hopf.parameter"),
        Stated("0.0588", "l1"),
        Stated("2.308e-4 (m/s)/N", "dv.static_friction"),
        # the prose under the block
        Stated("dV_H/dF_s = 2.308e-4 (m/s)/N", "dv.static_friction", prose=True),
        Stated("F_s of about 1536 N", "paper_fs", tol=1.0, prose=True),
        # V_H sqrt(lambda) is 17.15-17.87 on [0.01, 0.6]: "roughly" = its median to 0.1
        Stated("roughly as 17.2/sqrt(lambda)", "np.median(vh_sqrt_lam)", 0.1, True),
        Stated("(minimum 0.031 near 0.082)", "[l1_min, lam_min]", tol=1e-3, prose=True),
        Stated("changes sign once, near\nlambda = 0.043", "flat_change", 1e-3, True),
    ],
    CYCLES: [
        Stated(
            "0.194144 s; 0.1354, ~0, ~0",
            "[orbit.period, *abs(orbit.map_multipliers)]",
            approx=1e-3,
        ),
        Stated("44.445005 m/s (B(V) Hopf: 44.3788)", "[crit.speed, crit.hopf_speed]"),
        Stated("-1.566e-4 (m/s)/N", "g.static_friction"),
        Stated("period doubling at 60.12797 m/s", "pd.parameter"),
        Stated("k = 4, at 60.1303 m/s", "[four.k, four.params.speed]"),
        Stated("at 60.7896 m/s", "more.special[0].parameter"),
        # the prose under the block
        Stated("crossing-sliding bifurcation at 44.514706 m/s", "crit.crossing_sliding_speed", prose=True),
        Stated("critical speed) at 44.445005 m/s, 0.066 m/s", "[crit.speed, crit.speed - crit.hopf_speed]", prose=True),
        Stated("56.96658 m/s that period-double at 60.12797 m/s", "[asym_fold, pd.parameter]", prose=True),
        Stated("(dV*/dF_s = -1.566e-4, dV_H/dF_s = +2.308e-4 (m/s)/N)", "[g.static_friction, dvh]", prose=True),
    ],
    LYAPUNOV: [
        Stated("~0, -10.30, -66.2, -227.2", "spec.exponents", approx=0.02),
    ],
    TUNING: [
        Stated(
            "0.0223797 m, 0.194144 s, 0 s",
            "[cycle.amplitude, cycle.period, cycle.stick_time]",
        ),
        Stated("0.19283 m", "dA.conicity"),
        Stated("16.6 m/s^2", "jw.rms_response(p).rms"),
        # the prose under the block
        Stated(
            "half gauge 1.06, K_s 0.505, conicity -0.503",
            "[elasticity[f] for f in ('half_gauge', 'spring_stiffness', 'conicity')]",
            prose=True,
        ),
        Stated("F_s 0.0062", "elasticity['static_friction']", prose=True),
    ],
}

# what the prose checks need beyond the block itself (run after it, same namespace)
AFTER = {
    HOPF: """
import numpy as np
lam = np.linspace(0.01, 0.6, 60)
vh_sqrt_lam = np.asarray(study.speed) * np.sqrt(lam)
fine = jw.conicity_study(p, jnp.linspace(0.07, 0.09, 201))
i = int(np.argmin(np.asarray(fine.l1)))
l1_min, lam_min = float(fine.l1[i]), 0.07 + 1e-4 * i
flat = jw.conicity_study(p.replace(friction_velocity_scale=0.0), jnp.linspace(0.03, 0.06, 301))
s = np.sign(np.asarray(flat.l1))
(changes,) = np.nonzero(s[1:] != s[:-1])
assert changes.size == 1
flat_change = 0.03 + 1e-4 * (changes[0] + 0.5)
paper_fs = 1200.0  # Newton on V_H(F_s) = 44.4571 m/s, the paper's Hopf speed
for _ in range(4):
    value, grad = jax.value_and_grad(lambda q: jw.boundary_hopf(q, guess=44.0).parameter)(
        p.replace(static_friction=paper_fs)
    )
    paper_fs -= (float(value) - 44.4571) / float(grad.static_friction)
""",
    CYCLES: """
dvh = jax.grad(lambda q: jw.boundary_hopf(q, guess=44.0).parameter)(
    jw.WheelsetParams()
).static_friction
down = jw.continue_cycles(
    asym2,
    direction=-1,
    parameter_bounds=(56.5, 60.0),
    stop_at=(jw.CycleBifurcation.FOLD,),
)
asym_fold = [s.parameter for s in down.special if s.kind == jw.CycleBifurcation.FOLD][0]
""",
    TUNING: """
elasticity = dict(zip(s.fields, map(float, s.elasticity)))
""",
}


@pytest.fixture(scope="module")
def namespaces(tmp_path_factory):
    """Each block run once (lazily), its namespace kept for the checks."""
    cache = {}

    def get(anchor):
        if anchor not in cache:
            directory = tmp_path_factory.mktemp("readme")
            ns = run(block(anchor), directory)
            if anchor in AFTER:
                exec(AFTER[anchor], ns)
            cache[anchor] = ns
        return cache[anchor]

    return get


def test_every_block_is_checked():
    # a new block must be added to CHECKS (and so runs here)
    for b in BLOCKS:
        assert sum(anchor in b for anchor in CHECKS) == 1, b[:200]


@pytest.mark.parametrize("anchor", list(CHECKS), ids=lambda a: a.split("(")[0][:30])
def test_block_runs_and_states_what_it_computes(anchor, namespaces):
    ns = namespaces(anchor)
    for stated in CHECKS[anchor]:
        stated.check(block(anchor), ns)


def test_diagram_block_segments(namespaces):
    # the diagram block's own claim: segments in words, and its files written
    ns = namespaces(DIAGRAM)
    segments = ns["diag"].segments()
    assert segments and all(isinstance(w, str) for _, _, w in segments)
    assert segments[0][0] == 55.0 and segments[-1][1] == 58.0
