"""The layout of the arrays the Python driver (:mod:`dem.simulation`) and the compiled kernel
(the template :mod:`dem._kernel`) share: one definition, imported by both.

* :class:`Param`: the slots of the contact-parameter vector ``prm`` (SI units; see the kernel's
  ``_scalars`` for what each law reads);
* :class:`Energy`: the slots of the energy accumulator ``en`` [J];
* :class:`Status`: the codes the kernel's ``run`` leaves in ``info[Info.STATUS]``;
* :class:`Info`: the slots of the integer ``info`` vector.

The kernel turns them into plain module integers (``P_KN = int(Param.KN)``, ...), which Numba
compiles as constants: naming a slot costs nothing at run time.
"""

from __future__ import annotations

from enum import IntEnum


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
