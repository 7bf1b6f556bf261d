r"""Special points of a branch of equilibria: their detection by the Hopf test
function (the bialternate product through the eigenvalues) and the eigenvalues it is
computed from, and their refinement by one defining system for Hopf points and folds,
solved by Newton's method in `jaxwheel._continuation.continuation`."""

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Complex, Float


def hopf_test_function(eigenvalues: Complex[Array, " n"]) -> Float[Array, ""]:
    r"""Hopf test function: the determinant of the bialternate product $2A\odot I$,
    written through the eigenvalues and scaled,

    $$\tau_H = \prod_{i<j}\frac{\lambda_i + \lambda_j}{|\lambda_i| + |\lambda_j|},$$

    evaluated as $\cos(\sum\arg)\,\exp(\mathrm{mean}\log|\cdot|)$ so that it neither
    under- nor overflows for large $n$. It changes sign where a complex pair crosses
    the imaginary axis (a Hopf point) and also at neutral saddles
    ($\lambda_i = -\lambda_j$ real), which the refinement rejects. It is 1 for $n < 2$.

    Reference: Govaerts, *Numerical Methods for Bifurcations of Dynamical Equilibria*
    (SIAM 2000), ch. 4; Kuznetsov, *Elements of Applied Bifurcation Theory*, 10.2.

    **Arguments:**

    - `eigenvalues`: eigenvalues of a Jacobian, complex array of shape `(..., n)`.

    **Returns:** $\tau_H$, real array of shape `(...)`, in $[-1, 1]$.

    **Example:**

    ```python
    jac_plus, _ = jw.boundary_jacobians(jw.WheelsetParams(speed=40.0))
    jw.hopf_test_function(jnp.linalg.eigvals(jac_plus))  # > 0: stable focus
    ```
    """
    n = eigenvalues.shape[-1]
    if n < 2:
        return jnp.ones(eigenvalues.shape[:-1], dtype=eigenvalues.real.dtype)
    i, j = np.triu_indices(n, 1)
    pair = eigenvalues[..., i] + eigenvalues[..., j]
    scale = jnp.abs(eigenvalues[..., i]) + jnp.abs(eigenvalues[..., j])
    ratio = pair / jnp.where(scale > 0, scale, 1.0)
    phase = jnp.sum(jnp.angle(ratio), axis=-1)
    modulus = jnp.exp(jnp.mean(jnp.log(jnp.abs(ratio)), axis=-1))
    return jnp.cos(phase) * modulus


def _near_axis_pair(eigenvalues: Complex[Array, " n"]) -> Complex[Array, ""]:
    # The eigenvalue with Im > 0 nearest the imaginary axis; 0 if all are real.
    complex_ = eigenvalues.imag > 0
    key = jnp.where(complex_, jnp.abs(eigenvalues.real), jnp.inf)
    k = jnp.argmin(key)
    return jnp.where(jnp.any(complex_), eigenvalues[k], 0.0)


def _sorted_eigenvalues(jac: Float[Array, "n n"]) -> Complex[Array, " n"]:
    eig = jnp.linalg.eigvals(jac)
    return eig[jnp.argsort(-eig.real)]


def _defining_residual(z, args):
    # f = 0, f_x q = i omega q with q = qr + i qi, c^H q = 1 (real form), unknowns
    # z = (x, mu, qr, qi, omega). At a Hopf point this is the standard Hopf system; at
    # a fold, started from qi = 0, omega = 0, c = v0 real, it reduces to Moore-Spence
    # (f = 0, f_x v = 0, <v0, v> = 1) plus a regular bordered system that forces
    # qi = 0, omega = 0. One system, one compiled Newton, refines both.
    problem, cr, ci = args
    n = cr.shape[0]
    x, mu = z[:n], z[n]
    qr, qi, omega = z[n + 1 : 2 * n + 1], z[2 * n + 1 : 3 * n + 1], z[3 * n + 1]

    def lin(v):
        return jax.jvp(lambda y: problem(y, mu), (x,), (v,))

    fxs, aq = jax.vmap(lin)(jnp.stack([qr, qi]))
    return jnp.concatenate(
        [
            fxs[0],
            aq[0] + omega * qi,
            aq[1] - omega * qr,
            (jnp.dot(cr, qr) + jnp.dot(ci, qi) - 1)[None],
            (jnp.dot(cr, qi) - jnp.dot(ci, qr))[None],
        ]
    )
