r"""Elementary functions for the integrator's inner loop, written in vectorisable
arithmetic.

XLA's CPU backend evaluates `x ** p` (float `p`) and `exp` of float64 arrays through
scalar library calls (~40 ns and ~4.5 ns per element measured here, against ~1 ns for a
multiply-add), and its simplifier turns `exp(a) * exp(a)` into a second `exp(2a)`. In
the event-driven loop these were ~20 % of a step. The functions below are exact to
about one unit in the last place and are built from multiplies, adds and bit
operations that XLA vectorises and does not rewrite.
"""

import math

import jax
import jax.lax as lax
import jax.numpy as jnp

from .custom_types import Array, ArrayLike


_LOG2E = 1.4426950408889634
# ln 2 split so that k * _LN2_HI is exact for |k| < 2^11 (Cody & Waite)
_LN2_HI = 6.93147180369123816490e-01
_LN2_LO = 1.90821492927058770002e-10
_EXP_MIN = -708.0  # exp(-708) = 3.3e-308 is still a normal number
# Taylor coefficients of exp on |r| <= ln(2)/2: the degree-14 remainder is < 1.1e-16
_INV_FACTORIALS = tuple(1.0 / math.factorial(i) for i in range(14))


@jax.custom_jvp
def exp_nonpositive(x: ArrayLike) -> Array:
    r"""$e^x$ for float64 $x \le 0$ (0 below $-708$), to 1 ulp.

    $$e^x = 2^k e^r,\qquad k = \operatorname{round}(x\log_2 e),\quad
      r = x - k\ln 2,\ |r| \le \tfrac12\ln 2,$$

    $e^r$ by its Taylor polynomial of degree 13 (Horner), $2^k$ assembled in the
    exponent bits. Derivatives of every order are $e^x$ times the tangent.
    """
    x = jnp.asarray(x)
    xc = jnp.maximum(x, _EXP_MIN)
    k = jnp.round(xc * _LOG2E)
    r = (xc - k * _LN2_HI) - k * _LN2_LO
    p = _INV_FACTORIALS[13]
    for c in _INV_FACTORIALS[12::-1]:
        p = p * r + c
    # 2^k without a float-to-int conversion (not vectorised without AVX-512DQ):
    # k + 2^52 + 1023 holds the biased exponent k + 1023 in its low mantissa bits.
    biased = lax.bitcast_convert_type(k + (2.0**52 + 1023.0), jnp.int64)
    scale = lax.bitcast_convert_type(biased << 52, jnp.float64)
    return jnp.where(x < _EXP_MIN, 0.0, p * scale)


@exp_nonpositive.defjvp
def _exp_nonpositive_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    y = exp_nonpositive(x)
    return y, y * dx


def inverse_root(x: ArrayLike, q: int, iterations: int = 5) -> Array:
    r"""$x^{-1/q}$ for float64 $x > 0$ and an integer $q \ge 1$, to a few ulp for
    $x \in [10^{-36}, 10^{36}]$ (`x` is clipped to that range).

    A first guess from the float32 bit pattern (the exponent bits are a piecewise
    linear $\log_2$: relative error < 10 %), then Newton's iteration for
    $y^{-q} = x$,

    $$y_{n+1} = y_n\,\frac{q + 1 - x y_n^q}{q},$$

    whose relative error squares (times $(q+1)/2$) each time: 5 iterations reach
    rounding for $q \le 9$. Not differentiable through the guess; used only for
    step-size factors.
    """
    x = jnp.clip(jnp.asarray(x), 1e-36, 1e36)
    bits = lax.bitcast_convert_type(x.astype(jnp.float32), jnp.int32)
    one = float(0x3F800000)  # the bit pattern of 1.0f
    guess = (one - (bits.astype(jnp.float32) - one) / q).astype(jnp.int32)
    y = lax.bitcast_convert_type(guess, jnp.float32).astype(x.dtype)
    for _ in range(iterations):
        y = y * ((q + 1) - x * lax.integer_pow(y, q)) * (1.0 / q)
    return y
