r"""First Lyapunov coefficient of a Hopf point (Kuznetsov's invariant formula)."""

import itertools
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Bool, Complex, Float, PyTree

from .._misc.repr import pretty_repr


def _second_derivative(g, x, u, v):
    # B(u, v) = d^2/ds dt g(x + s u + t v) at 0, by nested forward mode.
    return jax.jvp(lambda y: jax.jvp(g, (y,), (v,))[1], (x,), (u,))[1]


def _third_derivative(g, x, u, v, w):
    return jax.jvp(lambda y: _second_derivative(g, y, u, v), (x,), (w,))[1]


def _complex_multilinear(form, x, *vectors):
    # A real k-linear form extended to complex arguments by multilinearity: all 2^k
    # real/imaginary combinations, evaluated in one vmapped trace (one copy of the
    # derivative graph instead of 2^k).
    choices = list(itertools.product((False, True), repeat=len(vectors)))
    args = [
        jnp.stack([v.imag if c[m] else v.real for c in choices])
        for m, v in enumerate(vectors)
    ]
    coeffs = jnp.array([1j ** sum(c) for c in choices])
    values = jax.vmap(lambda *a: form(x, *a))(*args)
    return jnp.tensordot(coeffs, values, axes=1)


@pretty_repr
class LyapunovCoefficient(eqx.Module):
    r"""First Lyapunov coefficient of a Hopf point and the eigenvectors it was
    computed with.

    **Fields:**

    - `l1`: the first Lyapunov coefficient. $l_1 < 0$: supercritical (a stable cycle
      is born on the unstable side); $l_1 > 0$: subcritical (an unstable cycle exists
      on the stable side). Its magnitude depends on the normalisation
      $\langle q, q\rangle = 1$ and hence on the units of the state.
    - `frequency`: $\omega > 0$, the imaginary part of the critical eigenvalue.
    - `eigenvalue`: the critical eigenvalue $\lambda \approx i\omega$ as computed (its
      real part measures how far the point is from an exact Hopf point).
    - `q`: $A q = i\omega q$, $\langle q, q\rangle = 1$.
    - `p`: $A^T p = -i\omega p$, $\langle p, q\rangle = 1$.

    **Example:**

    ```python
    hopf = jw.boundary_hopf(jw.WheelsetParams(), search=(1.0, 1000.0))
    lc = jw.boundary_lyapunov_coefficient(hopf.params)
    lc.l1, lc.frequency, bool(lc.subcritical)
    ```
    """

    l1: Float[Array, ""]
    frequency: Float[Array, ""]
    eigenvalue: Complex[Array, ""]
    q: Complex[Array, " n"]
    p: Complex[Array, " n"]

    @property
    def subcritical(self) -> Bool[Array, ""]:
        """`l1 > 0`."""
        return self.l1 > 0


def criticality(l1: float) -> str:
    """The name of a Hopf point's type from the sign of its first Lyapunov
    coefficient (a concrete value; for the command line and reports).

    **Arguments:**

    - `l1`: a concrete scalar, e.g. `LyapunovCoefficient.l1`.

    **Returns:** `"subcritical"` for $l_1 > 0$, `"supercritical"` for $l_1 < 0$,
    `"degenerate"` for $l_1 = 0$ or NaN.

    **Example:**

    ```python
    jw.criticality(-0.3)  # "supercritical"
    ```
    """
    value = float(l1)
    if value > 0:
        return "subcritical"
    if value < 0:
        return "supercritical"
    return "degenerate"


def _null_vector(matrix, guess):
    # Bordered solve [[M, b], [b^H, 0]] [v; s] = [0; 1]: a differentiable null vector
    # of M, normalised by <guess, v> = 1 (guess only orients it).
    n = matrix.shape[0]
    top = jnp.concatenate([matrix, guess[:, None]], axis=1)
    bottom = jnp.concatenate([jnp.conj(guess), jnp.zeros((1,), matrix.dtype)])[None]
    rhs = jnp.zeros((n + 1,), matrix.dtype).at[n].set(1.0)
    return jnp.linalg.solve(jnp.concatenate([top, bottom], axis=0), rhs)[:n]


@eqx.filter_jit
def first_lyapunov_coefficient(
    f: Callable[[Float[Array, " n"], PyTree], Float[Array, " n"]],
    x: ArrayLike,
    params: PyTree = None,
) -> LyapunovCoefficient:
    r"""First Lyapunov coefficient $l_1$ of the field `f(x, params)` at a Hopf point
    $x$ (an equilibrium with a simple critical pair $\pm i\omega$).

    Kuznetsov, *Elements of Applied Bifurcation Theory*, 3rd ed., eq. (3.20):

    $$l_1 = \frac{1}{2\omega}\operatorname{Re}\Big[\langle p, C(q,q,\bar q)\rangle
      - 2\langle p, B(q, A^{-1}B(q,\bar q))\rangle
      + \langle p, B(\bar q, (2i\omega I - A)^{-1}B(q,q))\rangle\Big]$$

    with $A = f_x(x)$, $Aq = i\omega q$, $A^T p = -i\omega p$,
    $\langle q, q\rangle = 1$, $\langle p, q\rangle = 1$,
    $\langle u, v\rangle = \bar u^T v$, and $B$, $C$ the second and third derivatives
    of $f$ at $x$ as symmetric multilinear forms. $B$ and $C$ come from nested
    `jax.jvp` (exact, no finite differences) on real directions, extended to complex
    arguments by multilinearity. The critical pair $\lambda$ is the eigenvalue with
    $\operatorname{Im} > 0$ nearest the imaginary axis and $\omega = \operatorname{Im}
    \lambda$; $q$ and $p$ are null vectors of $A - \lambda I$ and
    $A^T - \bar\lambda I$ from a bordered linear solve (so $l_1$ is differentiable in
    `params`).

    In the normalisation used here the normal form on the centre manifold,
    $x = x_0 + wq + \bar w\bar q + \dots$, reads
    $\dot w = i\omega w + c_1 w|w|^2 + \dots$ with $l_1 = \operatorname{Re}c_1/\omega$.
    Under a linear change of coordinates $x = Ty$ the value scales as
    $l_1 \mapsto l_1/|T^{-1}q|^2$ (sign unchanged).

    **Arguments:**

    - `f`: the field `f(x, params)`; it must be $C^3$ at `x`.
    - `x`: the Hopf point (an equilibrium).
    - `params`: passed to `f`.

    **Returns:** a [`jaxwheel.LyapunovCoefficient`][].

    Compiled with `equinox.filter_jit` (once per `f`; pass the same function object).

    **Example:**

    ```python
    # Hopf normal form with l1 = 2 sigma / omega in this normalisation
    f = lambda x, s: jnp.array([-x[1] + s * x[0] * (x @ x), x[0] + s * x[1] * (x @ x)])
    jw.first_lyapunov_coefficient(f, jnp.zeros(2), -0.5).l1  # -1.0
    ```
    """
    x = jnp.asarray(x, dtype=float)

    def g(y):
        return f(y, params)

    a = jax.jacfwd(g)(x)
    n = x.shape[0]
    eig, vec = jnp.linalg.eig(a)
    complex_ = eig.imag > 0
    k = jnp.argmin(jnp.where(complex_, jnp.abs(eig.real), jnp.inf))
    lam = jnp.where(jnp.any(complex_), eig[k], jnp.nan)
    omega = lam.imag
    eye = jnp.eye(n, dtype=eig.dtype)
    ac = a.astype(eig.dtype)

    # Null vectors of A - lambda I and A^T - conj(lambda) I (lambda = i omega at an
    # exact Hopf point). Bordering with q's own direction is regular for both: <p, q>
    # does not vanish at a simple eigenvalue.
    q = _null_vector(ac - lam * eye, jax.lax.stop_gradient(vec[:, k]))
    q = q / jnp.linalg.norm(q)
    p = _null_vector(ac.T - jnp.conj(lam) * eye, jax.lax.stop_gradient(q))
    p = p / jnp.conj(jnp.vdot(p, q))

    def b(x_, u, v):
        return _second_derivative(g, x_, u, v)

    def c(x_, u, v, w):
        return _third_derivative(g, x_, u, v, w)

    qb = jnp.conj(q)
    b_qq = _complex_multilinear(b, x, q, q)
    b_qqb = _complex_multilinear(b, x, q, qb).real
    c_qqqb = _complex_multilinear(c, x, q, q, qb)
    h11 = jnp.linalg.solve(a, b_qqb)
    h20 = jnp.linalg.solve(2j * omega * eye - ac, b_qq)
    value = (
        jnp.vdot(p, c_qqqb)
        - 2 * jnp.vdot(p, _complex_multilinear(b, x, q, h11.astype(eig.dtype)))
        + jnp.vdot(p, _complex_multilinear(b, x, qb, h20))
    )
    return LyapunovCoefficient(
        l1=value.real / (2 * omega), frequency=omega, eigenvalue=lam, q=q, p=p
    )
