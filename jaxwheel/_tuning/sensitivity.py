r"""Sensitivity of an objective to every physical parameter.

For an objective $J(p)$ the gradient $\partial J/\partial p_i$ and the elasticities

$$\varepsilon_i = \frac{\partial \ln J}{\partial \ln p_i}
              = \frac{p_i}{J}\frac{\partial J}{\partial p_i}$$

(the relative change of $J$ per relative change of $p_i$, comparable across
parameters of different units), from one gradient evaluation.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.tree_util as jtu
import numpy as np

from .._misc.compile import analysis_jit
from .._misc.custom_types import Array, Bool, Float
from .._misc.repr import pretty_repr
from .._wheelset.params import check_params, field_names, WheelsetParams
from .objectives import AbstractObjective


@pretty_repr
class Sensitivity(eqx.Module):
    r"""Result of [`jaxwheel.sensitivity`][] (leading `*batch` axes for a batch of
    parameter sets).

    **Fields:**

    - `objective`, `unit`: the objective's name and unit.
    - `fields`: the `WheelsetParams` field names, in the order of the arrays.
    - `value`: $J$; `parameters`: $p_i$.
    - `gradient`: $\partial J/\partial p_i$; `elasticity`: $\varepsilon_i$ (module
        docstring; 0 where $J = 0$).
    - `differentiable`: whether the derivative exists at $p$ (False at a
        bifurcation or a failed solve: the numbers are then not meaningful).

    **Example:**

    ```python
    s = jw.sensitivity(jw.HopfSpeed())
    s.as_dict()["elasticity"]["conicity"]
    print(s.table())
    ```
    """

    objective: str = eqx.field(static=True)
    unit: str = eqx.field(static=True)
    fields: tuple[str, ...] = eqx.field(static=True)
    value: Float[Array, "*batch"]
    parameters: Float[Array, "*batch n"]
    gradient: Float[Array, "*batch n"]
    elasticity: Float[Array, "*batch n"]
    differentiable: Bool[Array, "*batch"]

    def as_dict(self) -> dict:
        """A JSON-ready dictionary (one parameter set).

        **Returns:** `{"objective", "value", "unit", "differentiable", "gradient":
        {FIELD: float}, "elasticity": {FIELD: float}}`.
        """
        grad = np.asarray(self.gradient)
        ela = np.asarray(self.elasticity)
        return {
            "objective": self.objective,
            "value": float(self.value),
            "unit": self.unit,
            "differentiable": bool(self.differentiable),
            "gradient": {n: float(g) for n, g in zip(self.fields, grad)},
            "elasticity": {n: float(e) for n, e in zip(self.fields, ela)},
        }

    def table(self) -> str:
        r"""A text table sorted by |elasticity| (one parameter set).

        **Returns:** a string: a header with $J$, then one row per field with its
        value, $\partial J/\partial p_i$ and $\varepsilon_i$.
        """
        order = np.argsort(-np.abs(np.asarray(self.elasticity)), kind="stable")
        lines = [
            f"{self.objective} = {float(self.value):.8g} {self.unit}"
            + ("" if bool(self.differentiable) else "  (NOT differentiable here)"),
            f"{'parameter':<26}{'value':>14}{'dJ/dp':>16}{'dlnJ/dlnp':>14}",
        ]
        for i in order:
            lines.append(
                f"{self.fields[i]:<26}{float(self.parameters[i]):>14.6g}"
                f"{float(self.gradient[i]):>16.6g}{float(self.elasticity[i]):>14.6g}"
            )
        return "\n".join(lines)


def _value_and_grad(objective: AbstractObjective):
    return jax.value_and_grad(objective.evaluate, has_aux=True)


@analysis_jit
def _jitted(objective, params):
    return _value_and_grad(objective)(params)


@analysis_jit
def _jitted_batch(objective, params):
    return jax.vmap(_value_and_grad(objective))(params)


def sensitivity(
    objective: AbstractObjective, params: WheelsetParams = WheelsetParams()
) -> Sensitivity:
    r"""Gradient and elasticities (module docstring) of `objective` at `params`,
    for every field of [`jaxwheel.WheelsetParams`][].

    A batch of parameter sets ([`jaxwheel.stack_params`][]) is evaluated with
    `jax.vmap`.

    $$\varepsilon_i = \frac{p_i}{J}\frac{\partial J}{\partial p_i}$$

    **Arguments:**

    - `objective`: an [`jaxwheel.AbstractObjective`][].
    - `params`: a [`jaxwheel.WheelsetParams`][], possibly with batch axes (default:
        the Table 1 values).

    **Returns:** a [`jaxwheel.Sensitivity`][]; `.table()` prints it,
    [`jaxwheel.plot.plot_sensitivity`][] draws it, `.as_dict()` serialises it.

    **Example:**

    ```python
    s = jw.sensitivity(jw.HopfSpeed(), jw.WheelsetParams())
    print(s.table())  # conicity has the largest elasticity of V_H
    ```
    """
    params = check_params(jtu.tree_map(lambda a: jnp.asarray(a, float), params))
    batch = params.batch_shape
    if batch == ():
        (value, ok), grad = _jitted(objective, params)
    else:
        flat = jtu.tree_map(lambda a: jnp.broadcast_to(a, batch).reshape(-1), params)
        (value, ok), grad = _jitted_batch(objective, flat)
        shape = lambda a: a.reshape(batch + a.shape[1:])  # noqa: E731
        value, ok, grad = shape(value), shape(ok), jtu.tree_map(shape, grad)
        params = jtu.tree_map(lambda a: jnp.broadcast_to(a, batch), params)
    names = field_names()
    p = jnp.stack(
        [jnp.broadcast_to(getattr(params, n), jnp.shape(value)) for n in names], -1
    )
    g = jnp.stack([getattr(grad, n) for n in names], -1)
    safe = jnp.where(value != 0, value, 1.0)[..., None]
    elasticity = jnp.where(value[..., None] != 0, g * p / safe, 0.0)
    return Sensitivity(
        objective=objective.name,
        unit=objective.unit,
        fields=names,
        value=value,
        parameters=p,
        gradient=g,
        elasticity=elasticity,
        differentiable=ok,
    )
