r"""Stationary states of the wheelset: the stuck set and the boundary equilibria, and
their continuation in a parameter.

At low speed every point $y = \dot y = \dot\psi = 0$ with $|2F_y(-\psi)| \le F_s$ is a
stuck stationary state: the segment $|\psi| \le \psi^*$. Its ends are the boundary
equilibria $x_\pm = (0, 0, \pm\psi^*, 0)$ of the side fields $f_\pm$. Since
$\xi_x = 0$ and $\xi_y = \mp\psi^*$ there, $\psi^*$ solves
$F_R(\psi^*/\Psi) = F_s/2$ and does not depend on the speed $V$, the conicity
$\lambda$, the spring, the masses or $F_k$: continued in $V$ or $\lambda$ the branch
stays at one state, and only its eigenvalues change.
"""

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Bool, Complex, Float

from .._continuation.continuation import continuation
from .._continuation.lens import _speed, as_lens, Where
from .._continuation.special_points import _sorted_eigenvalues
from .._continuation.types import Branch, PseudoArclength
from .._misc.repr import pretty_repr
from .._wheelset.params import WheelsetParams
from .equilibria import boundary_equilibria
from .hopf import _jacobians_at, side_field


@pretty_repr
class StationarySet(eqx.Module):
    r"""The stuck stationary set and its two boundary equilibria.

    **Fields:**

    - `yaw_min`, `yaw_max`: the stuck yaw interval $[-\psi^*, \psi^*]$ [rad].
    - `x_plus`, `x_minus`: $(0, 0, \pm\psi^*, 0)$, equilibria of $f_+$ and $f_-$.
    - `eigenvalues_plus`, `eigenvalues_minus`: of $\partial f_\pm/\partial x$ there,
      by decreasing real part (equal, by the mirror symmetry $f_-(x) = -f_+(-x)$).
    - `stable`: the boundary equilibria are linearly stable for their side field.

    **Example:**

    ```python
    s = jw.stationary_set(jw.WheelsetParams(speed=40.0))
    s.yaw_max, s.eigenvalues_plus[0], bool(s.stable)  # stable below V_H = 44.38 m/s
    ```
    """

    yaw_min: Float[Array, ""]
    yaw_max: Float[Array, ""]
    x_plus: Float[Array, " 4"]
    x_minus: Float[Array, " 4"]
    eigenvalues_plus: Complex[Array, " 4"]
    eigenvalues_minus: Complex[Array, " 4"]
    stable: Bool[Array, ""]


@eqx.filter_jit
def stationary_set(params: WheelsetParams) -> StationarySet:
    r"""The stuck interval $|\psi| \le \psi^*$ and the boundary equilibria, with the
    eigenvalues of each side field there. Batch over parameter sets with `jax.vmap`
    (e.g. $\psi^*(F_s)$).

    $$x_\pm = (0, 0, \pm\psi^*, 0),\qquad
      \operatorname{eig}\frac{\partial f_\pm}{\partial x}(x_\pm)$$

    **Arguments:**

    - `params`: a scalar [`jaxwheel.WheelsetParams`][].

    **Returns:** a [`jaxwheel.StationarySet`][].

    **Example:**

    ```python
    fs = jnp.linspace(200.0, 2000.0, 10)
    p = jw.WheelsetParams()
    sets = jax.vmap(lambda f: jw.stationary_set(p.replace(static_friction=f)))(fs)
    sets.yaw_max  # psi*(F_s)
    ```
    """
    x_plus, x_minus = boundary_equilibria(params)
    # = jaxwheel.stuck_set(params), without solving for psi* a second time
    lo, hi = x_minus[2], x_plus[2]
    jac_plus, jac_minus = _jacobians_at(x_plus, x_minus, params)
    eig_plus = _sorted_eigenvalues(jac_plus)
    return StationarySet(
        yaw_min=lo,
        yaw_max=hi,
        x_plus=x_plus,
        x_minus=x_minus,
        eigenvalues_plus=eig_plus,
        eigenvalues_minus=_sorted_eigenvalues(jac_minus),
        stable=jnp.all(eig_plus.real < 0),
    )


def boundary_branch(
    params: WheelsetParams,
    where: Where = _speed,
    algorithm: PseudoArclength = PseudoArclength(ds=0.05, ds_max=0.5),
    *,
    side: int = 1,
    **options,
) -> Branch:
    r"""Continue the boundary equilibrium $x_\pm$ of the side field $f_\pm$
    (`side=+1` or `-1`) in the parameter `where` (speed by default) with
    [`jaxwheel.continuation`][].

    The states stay at $x_\pm$ (module docstring) while the eigenvalues move; the Hopf
    point detected on the branch is the nonsmooth Hopf point $B = 0$ (the two
    Jacobians coincide by symmetry). `options` are the run options of
    [`jaxwheel.continuation`][] (`max_points`, `parameter_bounds`, `direction`, ...);
    choose `algorithm.ds` for the parameter's scale ($\Delta\mu \approx
    \Delta s/\sqrt{1-\theta}$ along these branches). One compilation serves both
    sides, every lens and every step size.

    The continued problem is $f_\pm(x, \mu) = 0$, $\mu$ = `where(params)`.

    **Arguments:**

    - `params`: a scalar [`jaxwheel.WheelsetParams`][], the start of the branch.
    - `where`: lens (or field name) of the continued parameter (default: the speed).
    - `algorithm`: a [`jaxwheel.PseudoArclength`][].
    - `side`: +1 ($f_+$ at $x_+$) or -1 ($f_-$ at $x_-$).
    - `**options`: run options of [`jaxwheel.continuation`][].

    **Returns:** a [`jaxwheel.Branch`][] (its `parameter` is `where(params)` along
    the branch, its `special` points include the Hopf point).

    **Example:**

    ```python
    branch = jw.boundary_branch(jw.WheelsetParams(speed=30.0),
                                parameter_bounds=(30.0, 60.0))
    branch.special_kind[0], branch.special_parameter[0]  # HOPF at 44.3788 m/s
    ```
    """
    if side not in (1, -1):
        raise ValueError(f"side must be +1 or -1, got {side}.")
    where = as_lens(where, params)
    x_plus, x_minus = boundary_equilibria(params)
    x0 = x_plus if side == 1 else x_minus
    args = (params, jnp.asarray(float(side)))
    return continuation(
        side_field, x0, args, lambda a: where(a[0]), algorithm, **options
    )
