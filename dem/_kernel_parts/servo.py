"""Kernel part: the servos. The stress control of the periodic cell's axes and the force
control of walls, applied after each step from the forces of that step."""

# <imports>
import numpy as np
from numba import njit

from dem._kernel import (
    DIM,
)

# </imports>


@njit(cache=True)
def _volume(H):
    return abs(np.linalg.det(H))


@njit(cache=True, inline="always")
def _cell_servo(cell, kin):
    """Stress-controlled axes (``cell.mask[a] != 0``) of the :class:`~dem.layout.Cell` get
    ``L[a, a] = -gain (target - sigma_aa)`` [1/s], clipped to ``+-max_rate``, from the virial
    stress (contact sum ``cell.sig`` plus the kinetic ``kin[a] = sum m v_a^2``, over the
    volume; compression positive) that is also written out."""
    vol = _volume(cell.H)
    for a in range(DIM):
        if cell.mask[a] != 0:
            saa = (cell.sig[a, a] + kin[a]) / vol
            rate = -cell.gain[a] * (cell.target[a] - saa)
            rate = min(max(rate, -cell.max_rate[a]), cell.max_rate[a])
            cell.L[a, a] = rate


@njit(cache=True, inline="always")
def _wall_servo(walls):
    """Walls in mode 2 of the :class:`~dem.layout.Walls` move along their normal with
    ``gain (target - F)`` [m/s], clipped to ``max_velocity``, F the particles' push on the
    wall [N]."""
    wall_n, wall_v, wall_f = walls.normal, walls.velocity, walls.force
    for wv in range(wall_n.shape[0]):
        if walls.mode[wv] == 2:
            fnw = 0.0
            for a in range(DIM):
                fnw -= wall_f[wv, a] * wall_n[wv, a]
            vel = walls.gain[wv] * (walls.target[wv] - fnw)
            vel = min(max(vel, -walls.max_velocity[wv]), walls.max_velocity[wv])
            for a in range(DIM):
                wall_v[wv, a] = vel * wall_n[wv, a]
