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
        if self.prose:  # across line breaks
            said = " ".join(self.fragment.split()) in " ".join(README.split())
            assert said, f"README no longer says {self.fragment!r}"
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

SYSTEMS = "belt = jw.systems.BeltOscillator("
VEHICLE = "car = jw.systems.Vehicle(p, track=track)"
COMFORT = "c = jw.ride_comfort(a, dt)"
TRACK = 'spectrum = jw.ERRISpectrum(level="high")'

CHECKS = {
    # the belt's closed form (tests/test_friction_systems.py): stick 2(F_s - F_k)/(k
    # v_b) = 1 s, slip (pi + 2 atan(v_b/(omega delta)))/omega = 2.35619 s
    SYSTEMS: [
        Stated("1.00000, 3.35619, 4.35619 s", "traj.event_times[:3]"),
        Stated("stick entry to stick entry: 2.95619 s", "T"),
        Stated("[0, 0]: both masses stuck", "chain.contact_modes(end.mode_final)"),
    ],
    # the pathwise derivative is checked against central differences in
    # tests/test_vehicle.py (2e-7 relative for F_s)
    VEHICLE: [
        Stated(
            "0.418 m/s^2, Wz = 3.03", "[r.comfort.weighted_rms, r.comfort.sperling]"
        ),
        Stated("4.1 % of the time", "100 * r.stick_fraction"),
        Stated("-1.37e-4 per N", "dwz"),
    ],
    COMFORT: [
        Stated(
            "0.0707 m/s^2, 0.0715 m/s^2 and Wz = 1.72",
            "[c.rms, c.weighted_rms, c.sperling]",
        ),
    ],
    TRACK: [
        Stated("RMS of this realisation: 2.37e-3 m", "rms"),
        Stated("2.37e-3 m", "rms_band"),
        Stated("~0", "slope_error", approx=1e-15),
    ],
    EXAMPLE: [
        # the run's own section point (rtol 1e-7, 100 s transient), rounded; at this
        # tolerance it is 4e-7 from the docs/model.md reference [0.0223797, 0,
        # 0.00264452, -0.461615] in psidot (test_simulate.py checks the reference to
        # 1e-6 at a tighter tolerance). Its last digits follow the run's rounding: one
        # lane compiled with the classic emitters (`jaxwheel._misc.compile`) moved
        # them from [0.0223796, ..., -0.461613], 1.6e-6 from the reference
        Stated(
            "[0.0223797, 0, 0.0026445, -0.461615], 0.194144 s",
            "[*sec.points[0], sec.return_times[0]]",
        ),
        Stated("50: every lane", "sweep.num_points.min()"),
    ],
    DIAGRAM: [],
    HOPF: [
        Stated("44.3788 m/s", "hopf.parameter"),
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
        Stated("0.0923, 0.0057, -0.0137 m/s", "band.speed - band.hopf_speed"),
        Stated("period doubling at 60.12797 m/s", "pd.parameter"),
        Stated("k = 4, at 60.1303 m/s", "[four.k, four.params.speed]"),
        Stated("at 60.7896 m/s", "more.special[0].parameter"),
        # the prose under the block
        Stated(
            "crossing-sliding bifurcation at 44.514706 m/s",
            "crit.crossing_sliding_speed",
            prose=True,
        ),
        Stated(
            "critical speed) at 44.445005 m/s, 0.066 m/s",
            "[crit.speed, crit.speed - crit.hopf_speed]",
            prose=True,
        ),
        Stated(
            "56.96658 m/s that period-double at 60.12797 m/s",
            "[asym_fold, pd.parameter]",
            prose=True,
        ),
        Stated(
            "(dV*/dF_s = -1.566e-4, dV_H/dF_s = +2.308e-4 (m/s)/N)",
            "[g.static_friction, dvh]",
            prose=True,
        ),
    ],
    LYAPUNOV: [
        Stated("~0, -10.30, -66.2, -227.2", "spec.exponents", approx=0.02),
        Stated(
            "there is 0.039 +- 0.065",
            "[attractor.largest_exponent, attractor.exponent_stderr]",
            prose=True,
        ),
    ],
    TUNING: [
        Stated(
            "0.0223797 m, 0.194144 s, 0 s",
            "[cycle.amplitude, cycle.period, cycle.stick_time]",
        ),
        Stated("0.19283 m", "dA.conicity"),
        Stated("16.6 m/s^2", "jw.rms_response(p).rms"),
        # the tuning: exactly the corner (integers: exact), V_H there
        Stated("[2000, 2e6]", "res.optimum"),
        Stated("63.5683 m/s", "res.value"),
        Stated("conicity 0.118339", "lam50.optimum"),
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
fine = jw.hopf_sweep(p, jnp.linspace(0.07, 0.09, 201))
i = int(np.argmin(np.asarray(fine.l1)))
l1_min, lam_min = float(fine.l1[i]), 0.07 + 1e-4 * i
flat = jw.hopf_sweep(
    p.replace(friction_velocity_scale=0.0), jnp.linspace(0.03, 0.06, 301)
)
s = np.sign(np.asarray(flat.l1))
(changes,) = np.nonzero(s[1:] != s[:-1])
assert changes.size == 1
flat_change = 0.03 + 1e-4 * (changes[0] + 0.5)
paper_fs = 1200.0  # Newton on V_H(F_s) = 44.4571 m/s, the paper's Hopf speed
hopf_speed = jax.value_and_grad(lambda q: jw.boundary_hopf(q, guess=44.0).parameter)
for _ in range(4):
    value, grad = hopf_speed(p.replace(static_friction=paper_fs))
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
    stop_at=(jw.SpecialPoint.FOLD,),
)
asym_fold = [s.parameter for s in down.special if s.kind == jw.SpecialPoint.FOLD][0]
""",
    TUNING: """
elasticity = dict(zip(s.fields, map(float, s.elasticity)))
# the block's "[True]" and "both upper bounds"
assert res.converged.tolist() == [True] and bool(lam50.converged[0])
assert res.active_bounds == (
    ("static_friction", "upper"), ("spring_stiffness", "upper")
)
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


def test_reproduction_table_cheap_values():
    import jaxwheel as jw

    p = jw.WheelsetParams()
    for fragment, value in (
        ("| 5.0593666e-5 rad |", jw.boundary_yaw(p)),
        ("| 44.378799 m/s |", jw.boundary_hopf(p, search=(1.0, 1000.0)).parameter),
        ("| -0.078 m/s;", jw.boundary_hopf(p, guess=44.0).parameter - 44.4571),
        (
            "| 44.332934 m/s |",
            jw.boundary_hopf(
                p.replace(static_friction=1000.0, kinetic_friction=1200.0), guess=44.0
            ).parameter,
        ),
    ):
        Stated(fragment, "v", prose=True).check("", {"v": value})


@pytest.mark.slow
def test_main_job_numbers():
    # the main job exactly as `jaxwheel diagram` runs it (defaults); the README's
    # statements about the figure and the cascade row of the reproduction table
    import jaxwheel as jw

    values = np.linspace(35.0, 65.0, 241)
    diag = jw.diagram(jw.WheelsetParams(), values, progress=False)
    up = diag.segments(diag.directions.index("up"))
    down = diag.segments(diag.directions.index("down"))
    leave = next(a for a, _, w in up if a > 44.0 and w != "stationary")
    lowest = next(a for a, _, w in down if w == "symmetric period-1")
    # the torus: the first verdict after the (first) symmetric period-1 range
    words = [w for _, _, w in up]
    ns = up[words.index("symmetric period-1") + 1][0]
    periods = {}
    for a, b, w in up:
        for k in (4, 8, 16):
            if w == f"asymmetric period-{k}" and a < 62.0:
                periods.setdefault(k, []).append((a, b))
    last16 = max(b for _, b in periods[16])
    aperiodic = next(a for a, _, w in up if a > last16 and w == "undecided")
    ns_ = {
        "leave": leave,
        "lowest": lowest,
        "ns": ns,
        "p4": periods[4][0][0],
        "p8": periods[8][0][0],
        "p16": periods[16][0][0],
        "aperiodic": aperiodic,
    }
    for stated in MAIN_JOB:
        stated.check("", ns_)


# the README's statements about the main job's figure (test_main_job_numbers)
MAIN_JOB = [
    Stated(
        "the up sweep leaves the stationary state only at 52.5 m/s",
        "leave",
        prose=True,
    ),
    Stated("the down sweep keeps the cycle down to 44.75 m/s", "lowest", prose=True),
    Stated("torus from 56.25 m/s", "ns", prose=True),
    Stated("period-4 from 60.125", "[4, p4]", prose=True),
    Stated("period-8 from 60.75", "[8, p8]", prose=True),
    Stated("period-16 at 61.5", "[16, p16]", prose=True),
    Stated("aperiodic from 61.625", "aperiodic", prose=True),
]

# Every decimal number in the README's prose and tables (outside the blocks, whose
# comments CHECKS covers) and where it is asserted: "here" (a Stated check of this
# file), "tests/FILE::TEST" (that test's source contains the number), or why it is not
# a computed result of the library.
HERE = "here"
INPUT = "an input (initial state, grid, speed or conicity range), not a result"
PAPER = "the paper's value, quoted"
MEASURED = "a performance measurement (benchmarks/README.md), not a library result"
STUDY = (
    "the up-sweep study (README: why the hysteresis is as wide as it is), measured "
    "once at rounding level; docs/upsweep_study.py reproduces it (minutes)"
)
BAND = (
    "the band study (docs/band_study.py: the cycle branch continued past its fold to "
    "its small end, with brute force), measured once; minutes"
)
VERSION = "a software version, not a number"
README_NUMBERS = {
    "66.940644": "tests/test_cycles_general.py::"
    "test_vehicle_hunting_branch_down_to_its_fold_at_the_critical_speed",
    "64.935978": "tests/test_critical_general.py::"
    "test_default_vehicle_critical_speed_separates_hunting_from_decay",
    **{
        v: "tests/test_critical_general.py::test_vehicle_hunts_below_its_first_fold"
        for v in ("61.1747", "62.2362", "67.3454", "66.3220")
    },
    **{
        v: "tests/test_critical_general.py::"
        "test_flange_makes_the_vehicle_critical_speed_one_branch"
        for v in ("66.8934", "64.97862", "8.63", "0.2")
    },
    **{
        v: "tests/test_critical_general.py::"
        "test_floor_search_steps_across_a_grazing_crossing_sliding_point"
        for v in ("62.1072", "61.9958", "57.32")
    },
    **{
        v: "tests/test_critical_general.py::"
        "test_notebook_08_front_reproduces_from_the_current_code"
        for v in ("0.2210", "0.2729", "0.3385", "0.4776")
    },
    **{
        v: "tests/test_vehicle.py::test_flange_force_is_the_dead_band_spring_smoothed"
        for v in ("9.1", "14.6", "0.1")
    },
    "0.10": VERSION,  # jaxlib 0.10.2 (Running on GPUs and clusters: known problem)
    "1.125": INPUT,
    "0.12": INPUT,
    "0.30": INPUT,
    "0.40": INPUT,
    "0.03": INPUT,
    "0.342": PAPER,
    "0.418": PAPER,
    "0.3256": "tests/test_critical.py::test_band_closes_once_at_an_ordinary_fold",
    "1.75": "tests/test_critical.py::test_band_closes_once_at_an_ordinary_fold",
    "0.044": BAND,
    "0.80": BAND,
    "44.5535": BAND,
    "0.01": INPUT,
    "0.001": INPUT,
    "0.6": INPUT,
    "0.02": INPUT,
    "0.125": INPUT,
    "56.9": INPUT,
    "56.90": INPUT,
    "60.3": INPUT,
    "3.20": "an equation number (Kuznetsov eq. 3.20)",
    "-3.3": "Dopri5's stability region on the real axis (Hairer & Wanner II, IV.2)",
    "2.4e6": MEASURED,
    "44.4571": PAPER,
    "0.5": PAPER,  # its renormalisation interval [s]
    "1.3738e10": PAPER,
    "56.2": PAPER,
    "0.72": MEASURED,
    "0.91": MEASURED,
    "4.5": MEASURED,
    "5.05937e-5": "tests/test_model.py::test_boundary_yaw_reference",
    "44.3329": "tests/test_hopf.py::test_boundary_hopf_reference_values",
    "123.72": "tests/test_hopf.py::REFERENCE_SPEED",  # test_conicity_sweep
    "0.00264452": "tests/test_simulate.py::test_model_reference_cycle_at_50",
    "0.194144": "tests/test_simulate.py::test_model_reference_cycle_at_50",
    "-0.461615": "tests/test_simulate.py::test_model_reference_cycle_at_50",
    "0.0223797": "tests/test_simulate.py::test_model_reference_cycle_at_50",
    "44.5": STUDY,
    "2.81e-8": STUDY,
    "5.26e-8": STUDY,
    "5.42e-8": STUDY,
    "5.21e-8": STUDY,
    "49.875": STUDY,
    "44.125": STUDY,
    "47.5": STUDY,
    "49.5": STUDY,
    "52.75": STUDY,
    "49.75": STUDY,
    "6.8e-8": STUDY,
    "9.6e-8": STUDY,
    "1.15e-7": STUDY,
    "2.1e-7": STUDY,
    "5.0e-7": STUDY,
    "1.75e-6": STUDY,
    "2.8e-8": STUDY,
    "4.1e-8": STUDY,
    "52.5": STUDY,
    "48.25": STUDY,
    "47.375": STUDY,
    "45.625": STUDY,
    "1.8e-5": STUDY,
    "3.2e-6": STUDY,
    "1.8e-6": STUDY,
    "5.6e-7": STUDY,
    "56.235735": "tests/test_periodic.py::test_neimark_sacker_against_brute_force",
    "0.44821": "tests/test_periodic.py::test_neimark_sacker_against_brute_force",
}


def _covered_here() -> set[str]:
    stated = [s for checks in CHECKS.values() for s in checks] + MAIN_JOB
    out = {n.lstrip("~") for s in stated for n in numbers(s.fragment)}
    return out | {"5.0593666e-5", "44.378799", "-0.078", "44.332934"}


def _test_source(reference: str) -> str:
    file, _, name = reference.partition("::")
    tree = ast.parse((ROOT / file).read_text())
    for node in tree.body:  # a test function, or a module constant tests use
        targets = [getattr(t, "id", None) for t in getattr(node, "targets", [])]
        if getattr(node, "name", None) == name or name in targets:
            return ast.get_source_segment((ROOT / file).read_text(), node)
    raise AssertionError(f"{reference} does not exist")


def test_every_readme_number_is_asserted():
    prose = re.sub(r"^```.*?^```", "", README, flags=re.S | re.M)
    here = _covered_here()
    missing = []
    for text in dict.fromkeys(DECIMAL.findall(prose)):
        where = README_NUMBERS.get(text, HERE if text in here else None)
        if where is None:
            missing.append(text)
        elif where.startswith("tests/"):
            assert text in _test_source(where), f"{text}: not in {where}"
    assert not missing, f"README numbers no test asserts: {missing}"


def test_lyapunov_block_describes_the_torus(namespaces):
    # the block's `# "asymmetric quasi-periodic (invariant closed curve); ..."`
    text = namespaces(LYAPUNOV)["attractor"].describe()
    assert text.startswith("asymmetric quasi-periodic (invariant closed curve)")
    assert '"asymmetric quasi-periodic (invariant closed curve); ..."' in block(
        LYAPUNOV
    )
