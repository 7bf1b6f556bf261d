"""Wheelset parameters (Table 1 of Zhang, True & Dai 2018, errata of docs/model.md)."""

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._misc.custom_types import Array, ScalarLike
from .._misc.repr import pretty_repr
from .._misc.traced import traced_float


# field name -> (rule, human description); rule is "positive" or "nonnegative".
_RULES: dict[str, str] = {
    "speed": "positive",
    "mass": "positive",
    "yaw_inertia": "positive",
    "half_gauge": "positive",
    "creep_constant": "positive",
    "spring_stiffness": "nonnegative",
    "lateral_contact": "positive",
    "longitudinal_contact": "positive",
    "rolling_radius": "positive",
    "conicity": "nonnegative",
    "adhesion_force": "positive",
    "friction_velocity_scale": "nonnegative",
    "static_friction": "nonnegative",
    "kinetic_friction": "nonnegative",
}


def _concrete(x):
    """The value of ``x`` as numpy, or ``None`` if ``x`` is traced (a tracer of an
    eager ``jax.grad`` or ``jax.jvp`` of a concrete value has that value)."""
    try:
        from jax._src import core

        x = core.to_concrete_value(x)
    except Exception:  # another JAX's internals: tracers count as traced
        pass
    if x is None:
        return None
    try:
        return np.asarray(x)
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        return None


@pretty_repr
class WheelsetParams(eqx.Module):
    r"""Physical parameters of the wheelset and its suspension, plus the speed.

    Every field is a floating-point array leaf (scalar, or with leading batch axes for a
    stacked set), so any of them can be replaced with `eqx.tree_at`, differentiated, or
    batched with `jax.vmap`.

    Defaults are Table 1 of Zhang, True & Dai (2018), with the damper forces named by
    meaning (docs/model.md): ``static_friction`` is the friction force at zero sliding
    velocity (the stick bound), ``kinetic_friction`` the force at high velocity. The
    printed variant of the paper is the same model with the two values swapped.

    **Fields** (SI units):

    - `speed`: forward speed $V$ [m/s], default 50.
    - `mass`: wheelset mass $m$ [kg], 1022.
    - `yaw_inertia`: yaw moment of inertia $I$ [kg m^2], 678.
    - `half_gauge`: half the distance between the contact points $a$ [m], 0.75.
    - `creep_constant`: $C = G\pi a_e b_e$ [N], 6.5630e6.
    - `spring_stiffness`: lateral spring stiffness of one side $K_s$ [N/m], 1.0e6.
    - `lateral_contact`: lateral contact parameter $\Psi$ [-], 0.54219.
    - `longitudinal_contact`: longitudinal contact parameter $\Phi$ [-], 0.60252.
    - `rolling_radius`: centred rolling radius $r_0$ [m], 0.4572.
    - `conicity`: wheel conicity $\lambda$ [-], 0.15.
    - `adhesion_force`: adhesion coefficient times normal force $\mu N$ [N], 1.0e4.
    - `friction_velocity_scale`: $\alpha$ of the damper law [s/m], 50.
    - `static_friction`: $F_s$, damper force at zero velocity [N], 1200.
    - `kinetic_friction`: $F_k$, damper force at high velocity [N], 1000.

    Concrete invalid values (non-finite, $V \le 0$, non-positive mass, inertia, half
    gauge, radius, $C$, $\mu N$, $\Psi$, $\Phi$, or negative stiffness, conicity,
    $\alpha$ or friction) raise a `ValueError` naming the field. Traced values are
    checked by [`jaxwheel.check_params`][] at the entry of the solvers.

    **Example:**

    ```python
    import equinox as eqx, jax, jax.numpy as jnp, jaxwheel as jw
    p = jw.WheelsetParams(speed=55.0)
    p2 = eqx.tree_at(lambda p: p.conicity, p, 0.2)
    batch = jw.stack_params([p.replace(speed=v) for v in (40.0, 50.0, 60.0)])
    ```
    """

    speed: Array = eqx.field(default=50.0, converter=traced_float)
    mass: Array = eqx.field(default=1022.0, converter=traced_float)
    yaw_inertia: Array = eqx.field(default=678.0, converter=traced_float)
    half_gauge: Array = eqx.field(default=0.75, converter=traced_float)
    creep_constant: Array = eqx.field(default=6.5630e6, converter=traced_float)
    spring_stiffness: Array = eqx.field(default=1.0e6, converter=traced_float)
    lateral_contact: Array = eqx.field(default=0.54219, converter=traced_float)
    longitudinal_contact: Array = eqx.field(default=0.60252, converter=traced_float)
    rolling_radius: Array = eqx.field(default=0.4572, converter=traced_float)
    conicity: Array = eqx.field(default=0.15, converter=traced_float)
    adhesion_force: Array = eqx.field(default=1.0e4, converter=traced_float)
    friction_velocity_scale: Array = eqx.field(default=50.0, converter=traced_float)
    static_friction: Array = eqx.field(default=1200.0, converter=traced_float)
    kinetic_friction: Array = eqx.field(default=1000.0, converter=traced_float)

    def __check_init__(self):
        for name, rule in _RULES.items():
            value = _concrete(getattr(self, name))
            if value is None:
                continue
            if not np.all(np.isfinite(value)):
                raise ValueError(f"WheelsetParams.{name} must be finite, got {value}.")
            bad = value <= 0 if rule == "positive" else value < 0
            if np.any(bad):
                what = "> 0" if rule == "positive" else ">= 0"
                raise ValueError(f"WheelsetParams.{name} must be {what}, got {value}.")

    def replace(self, **changes: ScalarLike) -> "WheelsetParams":
        """A copy with the named fields replaced (validated like the constructor).

        **Arguments:**

        - `**changes`: `FIELD=value` for any of [`jaxwheel.field_names`][]; an unknown
            name raises a `ValueError` listing the known ones.

        **Returns:** a new [`jaxwheel.WheelsetParams`][].

        **Example:**

        ```python
        p = jw.WheelsetParams().replace(speed=60.0, static_friction=1500.0)
        ```
        """
        unknown = set(changes) - set(field_names())
        if unknown:
            raise ValueError(
                f"Unknown WheelsetParams field(s) {sorted(unknown)}; "
                f"known: {field_names()}."
            )
        values = {name: getattr(self, name) for name in field_names()}
        values.update(changes)
        return WheelsetParams(**values)

    @property
    def batch_shape(self) -> tuple[int, ...]:
        """The broadcast shape of all leaves (``()`` for a single parameter set)."""
        return jnp.broadcast_shapes(*(jnp.shape(getattr(self, n)) for n in _RULES))


def field_names() -> tuple[str, ...]:
    """Names of the `WheelsetParams` fields, in declaration order.

    **Returns:** a tuple of field names, `("speed", "mass", ..., "kinetic_friction")`.

    **Example:**

    ```python
    values = {n: float(getattr(jw.WheelsetParams(), n)) for n in jw.field_names()}
    ```
    """
    return tuple(f.name for f in dataclasses.fields(WheelsetParams))


def stack_params(params: list[WheelsetParams]) -> WheelsetParams:
    """Stack a list of scalar parameter sets into one with a leading batch axis.

    **Arguments:**

    - `params`: a non-empty list of [`jaxwheel.WheelsetParams`][] with equal batch
        shapes (usually scalar).

    **Returns:** one [`jaxwheel.WheelsetParams`][] whose every leaf has shape
    `(len(params), ...)`; passed to a solver it runs one lane per set.

    **Example:**

    ```python
    p = jw.WheelsetParams()
    batch = jw.stack_params([p.replace(speed=v) for v in (40.0, 50.0, 60.0)])
    batch.batch_shape  # (3,)
    ```
    """
    if len(params) == 0:
        raise ValueError("stack_params needs at least one WheelsetParams.")
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *params)


def broadcast_params(params: WheelsetParams) -> WheelsetParams:
    """Broadcast every leaf to the common batch shape (needed before `jax.vmap`,
    which maps every leaf along the same axis).

    **Arguments:**

    - `params`: a [`jaxwheel.WheelsetParams`][] whose leaves may have different,
        broadcast-compatible shapes.

    **Returns:** the same parameters with every leaf of shape `params.batch_shape`.

    **Example:**

    ```python
    p = jw.WheelsetParams(speed=jnp.linspace(40.0, 60.0, 5))  # other leaves scalar
    full = jw.broadcast_params(p)
    full.mass.shape  # (5,)
    ```
    """
    shape = params.batch_shape
    return jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, shape), params)


def check_params(params: WheelsetParams) -> WheelsetParams:
    """Runtime check of possibly traced parameters.

    Concrete values (also those carried by an eager `jax.grad` or `jax.jvp`) are
    checked at once, raising a `ValueError`; for traced values this adds an
    `eqx.branched_error_if` that fires inside `jit` when a value is invalid (for
    example a speed computed inside a sweep), naming the first offending field. It is
    called once at the entry of each solver, never in inner loops.

    **Arguments:**

    - `params`: a [`jaxwheel.WheelsetParams`][], concrete or traced.

    **Returns:** `params` unchanged in value, with the check attached to its `speed`
    leaf (use the returned parameters, or the check is dead code under `jit`).

    **Example:**

    ```python
    @jax.jit
    def hopf_function(v):
        p = jw.check_params(jw.WheelsetParams(speed=v))  # errors at run time if v <= 0
        return jw.boundary_hopf_function(p)
    ```
    """
    names = tuple(_RULES)
    values = [_concrete(getattr(params, name)) for name in names]
    if all(v is not None for v in values):
        # concrete (or the eager jax.grad of concrete values): a plain error now,
        # and no host callback in the caller's kernel (JAX does not write a kernel
        # holding one to the compilation cache)
        for name, v in zip(names, values):
            bad = ~np.isfinite(v) | (
                (v <= 0) if _RULES[name] == "positive" else (v < 0)
            )
            if np.any(bad):
                relation = "> 0" if _RULES[name] == "positive" else ">= 0"
                raise ValueError(
                    f"invalid WheelsetParams.{name}: must be finite and {relation}, "
                    f"got {v}."
                )
        return params
    flags = []
    for name in names:
        v = getattr(params, name)
        rule = _RULES[name]
        flags.append(
            jnp.any(~jnp.isfinite(v) | ((v <= 0) if rule == "positive" else (v < 0)))
        )
    flags = jnp.stack(flags)
    msgs = tuple(
        f"invalid WheelsetParams.{n}: must be finite and "
        f"{'> 0' if _RULES[n] == 'positive' else '>= 0'}"
        for n in names
    )
    speed = jnp.asarray(params.speed)  # tree_at may have put a Python float here
    speed = eqx.branched_error_if(speed, jnp.any(flags), jnp.argmax(flags), msgs)
    return eqx.tree_at(lambda p: p.speed, params, speed)


def parse_sets(items: list[str] | None) -> dict[str, float]:
    """Parse `--set NAME=VALUE` items into `WheelsetParams.replace` keyword arguments.

    Raises `ValueError` with the list of known names for an unknown `NAME`, and for a
    malformed item or a non-numeric `VALUE`.
    """
    known = field_names()
    out: dict[str, float] = {}
    for item in items or []:
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep or not name:
            raise ValueError(f"--set expects NAME=VALUE, got {item!r}.")
        if name not in known:
            raise ValueError(
                f"unknown parameter {name!r} in --set {item}; "
                f"known: {', '.join(known)}."
            )
        try:
            out[name] = float(value)
        except ValueError:
            raise ValueError(
                f"--set {item}: value {value!r} is not a number."
            ) from None
    return out
