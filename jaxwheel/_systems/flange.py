r"""The wheel flange's contact with the rail: a stiff spring with a dead band."""

import equinox as eqx
import jax
from jaxtyping import Array, ArrayLike, Float

from .._misc.repr import pretty_repr
from .converters import _positive


@pretty_repr
class Flange(eqx.Module):
    r"""The flange force on a wheelset displaced by $u$ from the track's centre line:
    nothing while the flanges are clear of the rails, a stiff linear spring once one
    touches. The dead-band spring

    $$F_0(u) = \begin{cases} k_0\,(u - \delta), & u > \delta,\\
      0, & |u| \le \delta,\\ k_0\,(u + \delta), & u < -\delta,\end{cases}$$

    is the flange model of Cooperrider's bogie (N. K. Cooperrider, "The hunting
    behavior of conventional railway trucks", ASME J. Eng. Industry 94, 1972), as
    the bifurcation studies of True's group use it (e.g. C. Knudsen, R. Feldberg
    and H. True, Phil. Trans. R. Soc. A 338, 1992; P. Isaksen and H. True, 1997),
    and the defaults are the values they quote (docs/model.md). Its kinks at
    $|u| = \delta$ make the integrator's error, and so the return map, rough at
    the tolerance there (Newton's method on the map then stalls at 1e-9), so the
    force used is its smooth version over a width $\varepsilon$:

    $$F_T(u) = k_0\,\varepsilon\Bigl[\ln\bigl(1 + e^{(u - \delta)/\varepsilon}\bigr)
      - \ln\bigl(1 + e^{(-u - \delta)/\varepsilon}\bigr)\Bigr],$$

    odd, increasing, $|F_T - F_0| \le k_0\varepsilon\ln 2$ (reached at
    $|u| = \delta$) and $|F_T - F_0| \le k_0\varepsilon e^{-d/\varepsilon}$ at a
    distance $d$ from the kinks. It acts against $u$:
    $m\ddot y = \dots - F_T(y - y_t)$.

    **Arguments:**

    - `clearance`: $\delta$ [m], the lateral play before a flange touches
        (default 9.1 mm).
    - `stiffness`: $k_0$ [N/m], the rail's lateral stiffness under flange contact
        (default 14.6 MN/m).
    - `smoothing`: $\varepsilon$ [m] (default 0.1 mm: at the hunting cycle of the
        vehicle at 80 m/s the amplitude is then 2.5 um below the dead band's,
        11.7429 against 11.7454 mm).
    """

    clearance: Float[Array, ""] = eqx.field(
        converter=_positive("clearance"), default=0.0091
    )
    stiffness: Float[Array, ""] = eqx.field(
        converter=_positive("stiffness"), default=1.46e7
    )
    smoothing: Float[Array, ""] = eqx.field(
        converter=_positive("smoothing"), default=1e-4
    )

    def __call__(self, u: Float[ArrayLike, "*shape"]) -> Float[Array, "*shape"]:
        """$F_T(u)$ [N]."""
        eps, delta = self.smoothing, self.clearance
        ramp = lambda x: eps * jax.nn.softplus(x / eps)  # noqa: E731
        return self.stiffness * (ramp(u - delta) - ramp(-u - delta))
