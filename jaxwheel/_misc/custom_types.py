"""Type aliases shared across jaxwheel (jaxtyping)."""

from jaxtyping import Array, ArrayLike, Bool, Float, Int


State = Float[Array, "4"]
"""Wheelset state ``[y, ydot, psi, psidot]`` in m, m/s, rad, rad/s."""

StateLike = Float[ArrayLike, "4"]
Scalar = Float[Array, ""]
ScalarLike = Float[ArrayLike, ""]
BoolScalar = Bool[Array, ""]
IntScalar = Int[Array, ""]

__all__ = [
    "Array",
    "ArrayLike",
    "Bool",
    "BoolScalar",
    "Float",
    "Int",
    "IntScalar",
    "Scalar",
    "ScalarLike",
    "State",
    "StateLike",
]
