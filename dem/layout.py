"""The layout of the arrays the Python driver (:mod:`dem.simulation`) and the compiled kernel
(the template :mod:`dem._kernel`) share: one definition, imported by both.

* :class:`Param`: the slots of the contact-parameter vector ``prm`` (SI units; see the kernel's
  ``_scalars`` for what each law reads);
* :class:`Energy`: the slots of the energy accumulator ``en`` [J];
* :class:`Status`: the codes the kernel's ``run`` leaves in ``info[Info.STATUS]``;
* :class:`Info`: the slots of the integer ``info`` vector;
* the records the kernel takes (NamedTuples of arrays, passed by reference and updated in
  place): :class:`Particles`, :class:`Cell`, :class:`Walls`, :class:`Lists` (of
  :class:`ContactList`), :class:`Output`.

The kernel turns them into plain module integers (``P_KN = int(Param.KN)``, ...), which Numba
compiles as constants: naming a slot costs nothing at run time.
"""

from enum import IntEnum
from typing import NamedTuple

import numpy as np


class Param(IntEnum):
    """Slots of the contact-parameter vector ``prm`` (float64, SI units)."""

    KN = 0  #: normal stiffness: linear k [N/m], Hertz 4/3 E* [Pa], Luding k1 [N/m]
    #: normal damping: gamma [kg/s], c of gamma = c sqrt(m_eff), gamma/m_eff [1/s], Hertz alpha
    DAMP = 1
    KT = 2  #: tangential stiffness [N/m]
    GT = 3  #: tangential damping gamma_t [kg/s] (or its coefficient, as DAMP)
    MUS = 4  #: static friction coefficient
    MUD = 5  #: dynamic friction coefficient
    KR = 6  #: rolling stiffness [N m/rad]
    GR = 7  #: rolling damping [N m s/rad]
    MUR = 8  #: rolling friction coefficient
    KO = 9  #: torsion stiffness [N m/rad]
    GO = 10  #: torsion damping [N m s/rad]
    MUO = 11  #: torsion friction coefficient
    K2MAX = 12  #: Luding unloading stiffness at large overlap [N/m]
    KC = 13  #: Luding adhesion stiffness [N/m]
    PHIF = 14  #: Luding plasticity depth, fraction of the reduced radius
    FVDW = 15  #: van der Waals force at contact [N]
    RVDW = 16  #: van der Waals range [m]
    GX = 17  #: gravity x [m/s^2]
    GY = 18  #: gravity y [m/s^2]
    GZ = 19  #: gravity z [m/s^2]
    MAXOVL = 20  #: blow-up threshold: overlap / smaller radius
    DC0 = 21  #: linear dashpot's discrete correction 1 + x^2 (a0 + a1 x + a2 x^2): a0
    DC1 = 22  #: ... a1
    DC2 = 23  #: ... a2
    SQK = 24  #: sqrt(k) of the linear law [sqrt(N/m)], for x = omega_0 dt


#: length of ``prm``
NPRM = len(Param)


class Energy(IntEnum):
    """Slots of the energy accumulator ``en`` (float64) [J]."""

    DISS = 0  #: dissipated energy
    WALL = 1  #: work done by walls on the particles
    CELL = 2  #: work done by the deforming cell
    GRAV = 3  #: work done by gravity
    PRESC = 4  #: work done by particles with prescribed velocity
    ELASTIC = 5  #: elastic energy stored in contacts at the last force evaluation
    XW = 6  #: 9 slots (6-14): sum over wall contacts of f (x) x_c, for the cell's power
    START = 15  #: mechanical energy at the start of the run (set by the driver)
    FLOOR = 16  #: energy too small to call growth (set by the driver)


#: length of ``en``
NEN = 17


class Status(IntEnum):
    """Codes the kernel's ``run`` leaves in ``info[Info.STATUS]``."""

    OK = 0
    NL_OVERFLOW = 1  #: the pair list outgrew its buffer (``info[Info.PAIRS]`` = -needed)
    WALL_OVERFLOW = 2  #: the wall list outgrew its buffer (``info[Info.WALL_PAIRS]`` = -needed)
    BLOWUP_NAN = 3  #: a non-finite value in the state
    BLOWUP_OVERLAP = 4  #: an overlap beyond max_overlap
    BLOWUP_ENERGY = 5  #: the mechanical energy grew beyond the work put in


class Info(IntEnum):
    """Slots of the integer ``info`` vector (int64)."""

    STEPS = 0  #: steps done
    BUFFER = 1  #: which of the double-buffered lists and histories is current (0 or 1)
    BUILDS = 2  #: neighbour-list builds
    PAIRS = 3  #: pair-list entries (negative: needed, after an overflow)
    WALL_PAIRS = 4  #: wall-list entries (negative: needed)
    STATUS = 5  #: a :class:`Status`


#: length of ``info``
NINFO = 8


# ---------------------------------------------------------------------------------- records
# The kernel's inputs: a few records of arrays, built by the driver (dem.simulation) and read
# and written in place by the kernel (Numba passes a NamedTuple of arrays by reference). Shapes
# use N particles, d = 2 or 3 dimensions, r = 1 (2D) or 3 (3D) rotational components, W walls
# and C the capacity of a contact list.


class Particles(NamedTuple):
    """The particles: state, forces and constant properties (internal particle order)."""

    s: np.ndarray  #: (N, d) reduced (cell) coordinates, x = H s
    v: np.ndarray  #: (N, d) peculiar velocities [m/s] (relative to the cell's affine flow)
    w: np.ndarray  #: (N, r) angular velocities [rad/s]
    f: np.ndarray  #: (N, d) forces [N]
    tq: np.ndarray  #: (N, r) torques [N m]
    f_prev: np.ndarray  #: (N, d) forces of the step before [N] (the dashpots' predictor)
    dv: np.ndarray  #: (N, d) scratch: predicted velocity change of the coming half kick [m/s]
    radius: np.ndarray  #: (N,) [m]
    mass: np.ndarray  #: (N,) [kg]
    inertia: np.ndarray  #: (N,) [kg m^2]
    fixed: np.ndarray  #: (N,) int64: 1 for a particle with prescribed velocity


class Cell(NamedTuple):
    """The periodic cell, its velocity gradient and the stress servo of its axes."""

    H: np.ndarray  #: (d, d) cell matrix [m] (columns are the cell vectors)
    L: np.ndarray  #: (d, d) velocity gradient [1/s], dH/dt = L H
    sig: np.ndarray  #: (d, d) contact virial sum -sum_c f_ij (x) l_ij [N m] (compression > 0)
    mask: np.ndarray  #: (d,) int64: 1 for a stress-controlled axis
    target: np.ndarray  #: (d,) target stress [Pa; N/m in 2D] (compression positive)
    gain: np.ndarray  #: (d,) servo gain [1/(Pa s)]
    max_rate: np.ndarray  #: (d,) largest |L_aa| [1/s]


class Walls(NamedTuple):
    """Planar walls ``n . x = p`` (particles on the side ``n`` points to), in the kernel frame."""

    normal: np.ndarray  #: (W, d) unit normals
    position: np.ndarray  #: (W,) p [m]
    velocity: np.ndarray  #: (W, d) [m/s]
    mode: np.ndarray  #: (W,) int64: 0 fixed, 1 prescribed velocity, 2 force servo
    target: np.ndarray  #: (W,) target push of the particles on the wall [N]
    gain: np.ndarray  #: (W,) servo gain [m/(N s)]
    max_velocity: np.ndarray  #: (W,) [m/s]
    force: np.ndarray  #: (W, d) force of the particles on the wall [N]
    friction: np.ndarray  #: (W,) 1.0 for a frictional wall, 0.0 for a frictionless one


class ContactList(NamedTuple):
    """One buffer of a contact list in compressed rows, with the contact history per entry.

    Pairs: row i lists the partners j; walls: row w lists the particles i. Entries beyond
    ``start[-1]`` are free capacity."""

    start: np.ndarray  #: (rows + 1,) int64 row offsets
    index: np.ndarray  #: (C,) int64 partner j (pairs) or particle i (walls)
    tangential: np.ndarray  #: (C, d) tangential spring [m]
    rolling: np.ndarray  #: (C, d) rolling spring [m]
    torsion: np.ndarray  #: (C,) torsion spring [m]
    max_overlap: np.ndarray  #: (C,) largest overlap so far [m] (Luding)


class Lists(NamedTuple):
    """The double-buffered pair and wall lists (``Info.BUFFER`` says which is current), the
    hierarchical grid and the references of the Verlet criterion."""

    pairs: tuple  #: two :class:`ContactList` of pairs
    walls: tuple  #: two :class:`ContactList` of wall contacts
    level: np.ndarray  #: (N,) int64 grid level of each particle
    level_cut: np.ndarray  #: (levels,) cell width of each level [m]
    skin: float  #: Verlet skin [m]
    s_ref: np.ndarray  #: (N, d) reduced coordinates at the last build
    H_ref: np.ndarray  #: (d, d) cell at the last build [m]
    wall_ref: np.ndarray  #: (W,) wall positions at the last build [m]


class Output(NamedTuple):
    """What the kernel reports besides the state: energies, counters and status, the recorded
    contact forces and overlaps, and the per-thread scratch buffers."""

    en: np.ndarray  #: (NEN,) :class:`Energy` slots [J]
    info: np.ndarray  #: (NINFO,) int64 :class:`Info` slots
    pair_force: np.ndarray  #: (C, d) force on i of each pair entry [N], when recorded
    pair_overlap: np.ndarray  #: (C,) overlap of each pair entry [m] (negative: a gap)
    wall_force: np.ndarray  #: (C_w, d) force on i of each wall entry [N]
    wall_overlap: np.ndarray  #: (C_w,) overlap of each wall entry [m]
    threads: tuple  #: per-thread buffers (forces, torques, virials, energies, overlaps)
