"""Kernel part: the tangential laws. The spring-dashpot-slider of sliding friction and rolling
resistance (a spring in the tangent plane, rotated with the contact), and the scalar one of
torsion resistance."""

# <imports>
import numpy as np
from numba import njit

from dem._kernel import (
    _FM,
    DIM,
    ENERGY,
)

# </imports>


@njit(cache=True, fastmath=_FM, inline="always")
def _spring_slider(hist, c, nx, ny, nz, ux, uy, uz, k, g, lim_static, lim_dynamic, dt):
    """A tangential spring-dashpot-slider (sliding friction, rolling resistance) whose spring
    is ``hist[c]`` [m], updated in place, driven by the relative velocity ``u`` [m/s] in the
    plane normal to ``n``.

    The spring is first rotated into the current tangent plane, keeping its length
    (objective), then incremented by ``u dt``. The trial force is ``-k s - g u`` [N]; beyond the
    Coulomb limit ``lim_static`` [N] the contact slides: the force is scaled to
    ``lim_dynamic`` and the spring reset to be consistent with it. Returns the force (3
    components), the energy dissipated over the step [J] and the energy left in the spring [J]
    (both 0 without ``ENERGY``)."""
    sx = hist[c, 0]
    sy = hist[c, 1]
    sz = hist[c, 2] if DIM == 3 else 0.0
    s2 = sx * sx + sy * sy + sz * sz
    sn = sx * nx + sy * ny + sz * nz
    sx -= sn * nx
    sy -= sn * ny
    sz -= sn * nz
    p2 = sx * sx + sy * sy + sz * sz
    if p2 > 0.0:
        scale = np.sqrt(s2 / p2)
        sx *= scale
        sy *= scale
        sz *= scale
    e_old = 0.0
    if ENERGY:
        e_old = 0.5 * k * (sx * sx + sy * sy + sz * sz)
    sx += ux * dt
    sy += uy * dt
    sz += uz * dt
    fx = -k * sx - g * ux
    fy = -k * sy - g * uy
    fz = -k * sz - g * uz
    f2 = fx * fx + fy * fy + fz * fz
    slide = f2 > lim_static * lim_static
    if slide:
        r = lim_dynamic / np.sqrt(f2)
        fx *= r
        fy *= r
        fz *= r
        sx = -(fx + g * ux) / k
        sy = -(fy + g * uy) / k
        sz = -(fz + g * uz) / k
    hist[c, 0] = sx
    hist[c, 1] = sy
    if DIM == 3:
        hist[c, 2] = sz
    e_diss = 0.0
    e_new = 0.0
    if ENERGY:
        e_new = 0.5 * k * (sx * sx + sy * sy + sz * sz)
        if slide:
            # work of the force on the slip minus the change of the stored energy
            e_diss = -(fx * ux + fy * uy + fz * uz) * dt - (e_new - e_old)
        else:
            # sticking: the spring's work over the step is exactly its energy change (the
            # increment is the exact relative displacement); the dashpot dissipates
            e_diss = g * (ux * ux + uy * uy + uz * uz) * dt
    return fx, fy, fz, e_diss, e_new


@njit(cache=True, fastmath=_FM, inline="always")
def _torsion_slider(ho, c, u, k, g, lim, dt):
    """The torsion spring-dashpot-slider: the spring ``ho[c]`` [m], updated in place, driven by
    the relative twist rate ``u = a (w_i - w_j) . n`` [m/s]; the force ``-k s - g u`` [N] is
    limited to ``lim`` [N] (sliding: the spring reset to be consistent with the force). Returns
    the force, the energy dissipated over the step [J] and the energy left in the spring [J]
    (both 0 without ``ENERGY``)."""
    so = ho[c]
    e_old = 0.5 * k * so * so
    so += u * dt
    fo = -k * so - g * u
    slide = abs(fo) > lim
    if slide:
        fo = lim if fo > 0.0 else -lim
        so = -(fo + g * u) / k
    ho[c] = so
    e_diss = 0.0
    e_new = 0.0
    if ENERGY:
        e_new = 0.5 * k * so * so
        if slide:
            e_diss = -fo * u * dt - (e_new - e_old)
        else:
            e_diss = g * u * u * dt
    return fo, e_diss, e_new
