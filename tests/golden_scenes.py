"""The scenes of the golden-trajectory regression files (``tests/data/golden``).

Each scene is a small system (20-60 particles, a few hundred steps) run by a fixed protocol;
together they use every feature of the engine: 2D and 3D; the linear law with its damping
given as ``restitution``, ``damping`` and ``damping_per_mass``; Hertz; Luding with adhesion and
van der Waals attraction; static and dynamic friction, rolling and torsion resistance; a
periodic cell sheared by an imposed velocity gradient (with a Lees-Edwards tilt remap) and
under stress control; fixed, velocity- and force-controlled walls, frictional and
frictionless; gravity; particles with a prescribed velocity; a polydisperse hierarchical grid;
a Morton-sorted particle order; energy tracking; one and two threads.

Written by ``tools/write_golden_trajectories.py``, compared by ``tests/test_dem_golden.py``.

The feature combinations (one compiled kernel each) are those the other DEM tests already
compile where one exists (``dem_helpers.frictional_bed`` in 2D and 3D, the fully periodic
frictional kernel of ``test_dem_threads`` with and without threads, the torsion kernel of
``test_dem_torsion``, the Hertz, Luding + van der Waals and per-mass damping kernels of
``test_dem_collisions`` and the protocol tests); only the constant-gamma linear dashpot
(``damping`` [kg/s]) has a kernel of its own here.
"""

from __future__ import annotations

import math
import platform
import subprocess
from pathlib import Path

import numpy as np
from dem_helpers import RHO, K, R, lattice_packing

from dem.packing import random_gas
from dem.scene import (
    Contact,
    Domain,
    Friction,
    HertzNormal,
    LinearNormal,
    LudingNormal,
    Particles,
    Resistance,
    Scene,
    Wall,
)
from dem.simulation import Simulation

GOLDEN_DIR = Path(__file__).with_name("data") / "golden"
CODEGEN_FLAGS = ("avx", "avx2", "fma", "avx512f")


# --------------------------------------------------------------------------- scene builders
def _walled_bed(dim, rng, lid, floor_friction=True, lid_friction=True, fixed=None):
    """A lattice block between a floor and a lid (periodic across), under gravity, fast and
    spinning; linear law from e_n = 0.5, static/dynamic friction 0.4/0.3 with a tangential
    dashpot, rolling resistance. The kernel of ``dem_helpers.frictional_bed``."""
    speed = 0.2 if dim == 3 else 0.02
    cells = (2, 2, 2) if dim == 3 else (6, 6)
    r, x, v, box = lattice_packing(dim, cells, rng, speed=speed, walled=True)
    w = rng.normal(0.0, 100.0, (len(x), 3 if dim == 3 else 1))
    up = tuple(1.0 if a == dim - 1 else 0.0 for a in range(dim))
    down = tuple(-c for c in up)
    walls = (
        Wall(normal=up, position=0.0, friction=floor_friction),
        Wall(normal=down, position=-float(box[-1]), friction=lid_friction, **lid),
    )
    if fixed is not None:
        v[fixed] = 0.0
        v[fixed, 0] = 0.05  # prescribed: sliding along x at 5 cm/s
        w[fixed] = 0.0
        flags = np.zeros(len(x), bool)
        flags[fixed] = True
        fixed = flags
    return Scene(
        Particles(r, x, density=RHO, velocity=v, angular_velocity=w, fixed=fixed),
        Contact(
            LinearNormal(stiffness=K, restitution=0.5),
            Friction(mu=0.4, mu_dynamic=0.3, damping_ratio=0.3),
            Resistance(mu=0.1, stiffness=K / 10, damping=1e-4),
        ),
        Domain(lo=(0.0,) * dim, hi=tuple(box), periodic=(True,) * (dim - 1) + (False,)),
        walls=walls,
        gravity=(0.0,) * (dim - 1) + (-9.81,),
        skin=0.1 * R,
        track_energy=True,
    )


def walled3d_fixed_velocity():
    """3D bed: frictional fixed floor, frictionless lid moving down at 2 cm/s."""
    lid = {"control": "velocity", "velocity": (0.0, 0.0, -0.02)}
    sim = Simulation(_walled_bed(3, np.random.default_rng(101), lid, lid_friction=False))
    return sim, lambda s: s.run(400)


def walled3d_force_shear():
    """3D bed, Morton-sorted: frictionless floor, frictional force-controlled lid (servo on
    its push, speed-limited), the periodic x-y plane sheared (L_xy) while sigma_xx is held
    by the cell's stress controller."""
    lid = {"control": "force", "target_force": 0.02, "gain": 0.5, "max_velocity": 0.05}
    sim = Simulation(
        _walled_bed(3, np.random.default_rng(102), lid, floor_friction=False), sort=True
    )

    def protocol(s):
        L = np.zeros((3, 3))
        L[0, 1] = 50.0
        s.set_velocity_gradient(L)
        s.set_stress_control(0, 1.0e3, 1e-3, 20.0)
        s.run(400, chunk=100)

    return sim, protocol


def walled2d_gravity_prescribed():
    """2D bed on fixed walls under gravity; three bottom disks slide at a prescribed speed."""
    rng = np.random.default_rng(103)
    scene = _walled_bed(2, rng, {}, fixed=[0, 1, 2])
    sim = Simulation(scene)
    return sim, lambda s: s.run(400)


def walled2d_force_servo():
    """2D bed: the lid servoes to a target push, then switches to a prescribed velocity
    (``set_wall``); sigma_xx of the periodic axis held by the cell controller."""
    lid = {"control": "force", "target_force": 0.05, "gain": 0.2, "max_velocity": 0.05}
    sim = Simulation(_walled_bed(2, np.random.default_rng(104), lid))

    def protocol(s):
        s.set_stress_control(0, 20.0, 1e-2, 20.0)  # N/m in 2D
        s.run(250)
        s.set_wall(1, velocity=(0.0, -0.01))
        s.run(150)

    return sim, protocol


def torsion3d_floor():
    """Spheres resting on a frictional floor under gravity, spinning about the vertical and
    colliding sideways: torsion resistance (the kernel of ``test_dem_torsion``: friction +
    torsion, no energy)."""
    rng = np.random.default_rng(105)
    n_side = 5
    g = np.stack(np.meshgrid(np.arange(n_side), np.arange(n_side), indexing="ij"), -1)
    xy = (g.reshape(-1, 2) + 0.5) * 2.01 * R
    n = len(xy)
    m = RHO * 4 / 3 * math.pi * R**3
    z = np.full(n, R - m * 9.81 / K)  # at the static overlap
    x = np.column_stack([xy + rng.normal(0.0, 0.002 * R, (n, 2)), z])
    v = np.column_stack([rng.normal(0.0, 0.1, (n, 2)), np.zeros(n)])
    w = np.zeros((n, 3))
    w[:, 2] = rng.normal(50.0, 30.0, n)  # spinning about the floor's normal
    side = n_side * 2.01 * R
    scene = Scene(
        Particles(np.full(n, R), x, density=RHO, velocity=v, angular_velocity=w),
        Contact(
            LinearNormal(stiffness=K, restitution=0.3),
            Friction(mu=0.5),
            None,
            Resistance(mu=0.1, stiffness=K / 10, damping=2e-4),
        ),
        Domain(lo=(0.0, 0.0, 0.0), hi=(side, side, 10 * R), periodic=(True, True, False)),
        walls=(Wall(normal=(0.0, 0.0, 1.0), position=0.0),),
        gravity=(0.0, 0.0, -9.81),
        skin=0.1 * R,
    )
    return Simulation(scene), lambda s: s.run(400)


def _periodic_lattice(rng, tilt=0.0):
    """fcc block in a fully periodic (optionally tilted) cell: linear law from e_n = 0.5,
    friction 0.3 with a tangential dashpot, energy tracking (the kernel of
    ``test_dem_threads`` and ``test_dem_conservation``)."""
    r, x, v, box = lattice_packing(3, (2, 2, 2), rng, speed=0.1)
    H = np.diag(box)
    H[0, 2] = tilt * box[0]  # tilt 1/2 of two fcc cells: a lattice vector, the same packing
    return Scene(
        Particles(r, x, density=RHO, velocity=v),
        Contact(LinearNormal(stiffness=K, restitution=0.5), Friction(mu=0.3, damping_ratio=0.5)),
        Domain(lo=(0.0,) * 3, cell=H.tolist()),
        skin=0.1 * R,
        track_energy=True,
    )


def periodic3d_shear(threads=1, steps=400):
    """Fully periodic cell at tilt 1/2 under simple shear (so it is remapped to tilt -1/2,
    Lees-Edwards, after the first chunk) with the y axis under stress control."""
    sim = Simulation(_periodic_lattice(np.random.default_rng(106), tilt=0.5), threads=threads)

    def protocol(s):
        L = np.zeros((3, 3))
        L[0, 2] = 200.0  # simple shear: the tilt passes 1/2 and the cell is remapped
        s.set_velocity_gradient(L)
        s.set_stress_control(1, 5.0e3, 2e-3, 50.0)
        s.run(steps, chunk=100)

    return sim, protocol


THREADED_STEPS = 150  # a parallel region per step is slow where the cores are busy


def periodic3d_shear_threads2():
    """:func:`periodic3d_shear` with the forces on two threads (the threaded kernel), over
    ``THREADED_STEPS`` steps (still past the remap)."""
    return periodic3d_shear(threads=2, steps=THREADED_STEPS)


def periodic3d_servo_bidisperse():
    """A bidisperse gas (radius ratio 2.1: two levels of the hierarchical grid) compressed
    isotropically by the cell's stress controller on all three axes."""
    rng = np.random.default_rng(107)
    n = 60
    r = np.where(np.arange(n) < 3, 2.1 * R, R) * rng.uniform(0.99, 1.01, n)
    vol = np.sum(4 / 3 * np.pi * r**3)
    box = np.full(3, (vol / 0.3) ** (1 / 3))
    x = random_gas(r, box, rng)
    scene = Scene(
        Particles(r, x, density=RHO, velocity=rng.normal(0.0, 0.3, (n, 3))),
        Contact(LinearNormal(stiffness=K, restitution=0.5), Friction(mu=0.3, damping_ratio=0.5)),
        Domain(lo=(0.0,) * 3, hi=tuple(box)),
        skin=0.2 * R,
        track_energy=True,
    )
    sim = Simulation(scene)

    def protocol(s):
        for a in range(3):
            s.set_stress_control(a, 2.0e3, 5e-3, 200.0)
        s.run(500, chunk=250)

    return sim, protocol


def hertz3d_cluster():
    """Hertz spheres (e_n = 0.6) converging on the centre of an open, non-periodic box."""
    rng = np.random.default_rng(108)
    n = 27
    g = np.stack(np.meshgrid(*[np.arange(3)] * 3, indexing="ij"), -1).reshape(-1, 3) - 1.0
    x = g * 2.1 * R + rng.normal(0.0, 0.03 * R, (n, 3))
    v = -0.05 * g + rng.normal(0.0, 0.02, (n, 3))
    scene = Scene(
        Particles(R * rng.uniform(0.9, 1.1, n), x, density=RHO, velocity=v),
        Contact(HertzNormal(youngs_modulus=1e7, poisson_ratio=0.3, restitution=0.6)),
        Domain(lo=(-0.05,) * 3, hi=(0.05,) * 3, periodic=(False,) * 3),
        skin=0.1 * R,
    )
    return Simulation(scene), lambda s: s.run(400)


def luding3d_vdw_cluster():
    """Luding's law (k2 growing with the plastic overlap, tensile branch kc) with van der
    Waals attraction of finite range, e_n = 0.7 on the un/re-loading branch, in an open box."""
    rng = np.random.default_rng(109)
    r, x, v, box = lattice_packing(3, (2, 2, 2), rng, overlap=1e-2, speed=0.1)
    law = LudingNormal(
        k1=K, k2max=5 * K, kc=0.5 * K, phi_f=0.05, restitution=0.7, vdw_force=2e-3, vdw_range=2e-5
    )
    dom = Domain(lo=(-0.05,) * 3, hi=(0.05,) * 3, periodic=(False,) * 3)
    scene = Scene(
        Particles(r, x - box / 2, density=RHO, velocity=v), Contact(law), dom, skin=0.1 * R
    )
    return Simulation(scene), lambda s: s.run(400)


def luding2d_shear():
    """2D Luding disks with friction in a periodic cell, compressed and sheared (energy on)."""
    rng = np.random.default_rng(110)
    r, x, v, box = lattice_packing(2, (6, 6), rng, overlap=1e-2, speed=0.02)
    law = LudingNormal(k1=K, k2max=5 * K, kc=0.5 * K, phi_f=0.05)
    scene = Scene(
        Particles(r, x, density=RHO, velocity=v),
        Contact(law, Friction(mu=0.4, mu_dynamic=0.35)),
        Domain(lo=(0.0, 0.0), hi=tuple(box)),
        skin=0.1 * R,
        track_energy=True,
    )
    sim = Simulation(scene)

    def protocol(s):
        s.set_velocity_gradient(np.array([[-1.0, 5.0], [0.0, -1.0]]))
        s.run(400)

    return sim, protocol


def damping_per_mass3d():
    """Linear law with LAMMPS' ``damping_per_mass`` gamma_n [1/s], friction with a
    tangential dashpot, a fully periodic cell compressed at a constant rate."""
    rng = np.random.default_rng(111)
    r, x, v, box = lattice_packing(3, (2, 2, 2), rng, speed=0.1)
    scene = Scene(
        Particles(r, x, density=RHO, velocity=v),
        Contact(
            LinearNormal(stiffness=K, damping_per_mass=2e4), Friction(mu=0.5, damping_ratio=0.5)
        ),
        Domain(lo=(0.0,) * 3, hi=tuple(box)),
        skin=0.1 * R,
    )
    sim = Simulation(scene)

    def protocol(s):
        s.set_velocity_gradient(-20.0 * np.eye(3))
        s.run(300)

    return sim, protocol


def damping3d():
    """Linear law with a constant dashpot ``damping`` gamma [kg/s], static/dynamic friction
    with a tangential dashpot, a fully periodic cell under stress control (energy on)."""
    rng = np.random.default_rng(112)
    r, x, v, box = lattice_packing(3, (2, 2, 2), rng, speed=0.1)
    m = RHO * 4 / 3 * math.pi * R**3
    gamma = 0.3 * 2 * math.sqrt(K * m / 2)  # 0.3 of critical for the mean pair
    scene = Scene(
        Particles(r, x, density=RHO, velocity=v),
        Contact(
            LinearNormal(stiffness=K, damping=gamma),
            Friction(mu=0.4, mu_dynamic=0.3, damping_ratio=0.5),
        ),
        Domain(lo=(0.0,) * 3, hi=tuple(box)),
        skin=0.1 * R,
        track_energy=True,
    )
    sim = Simulation(scene)

    def protocol(s):
        s.set_stress_control(2, 5.0e3, 2e-3, 50.0)
        L = np.zeros((3, 3))
        L[0, 1] = 100.0
        s.set_velocity_gradient(L)
        s.run(400)

    return sim, protocol


SCENES = {
    f.__name__: f
    for f in (
        walled3d_fixed_velocity,
        walled3d_force_shear,
        walled2d_gravity_prescribed,
        walled2d_force_servo,
        torsion3d_floor,
        periodic3d_shear,
        periodic3d_shear_threads2,
        periodic3d_servo_bidisperse,
        hertz3d_cluster,
        luding3d_vdw_cluster,
        luding2d_shear,
        damping_per_mass3d,
        damping3d,
    )
}


# --------------------------------------------------------------------------- records
def record(sim) -> dict[str, np.ndarray]:
    """What a golden file holds, in the scene's particle order: state, forces, stress,
    cell, walls, energies, step count and the contact list (sorted by scene indices)."""
    o = sim.to_scene_order
    out = {
        "position": o(sim.positions),
        "velocity": o(sim.v),
        "angular_velocity": o(sim.w),
        "force": o(sim.f),
        "torque": o(sim.tq),
        "stress": sim.stress(),
        "cell": sim.H.copy(),
        "velocity_gradient": sim.L.copy(),
        "step_count": np.array(sim.step_count),
        "time": np.array(sim.time),
    }
    if sim.n_walls:
        out["wall_position"] = sim.wall_p.copy()
        out["wall_force"] = sim.wall_f.copy()
    if sim.features.ENERGY:
        e = sim.energies()
        out["energy_names"] = np.array(sorted(e))
        out["energy"] = np.array([e[k] for k in sorted(e)])
    c = sim.contacts()
    i = sim.ids[c["i"]]
    j = np.where(c["j"] >= 0, sim.ids[np.maximum(c["j"], 0)], c["j"])
    order = np.lexsort((j, i))
    out["contact_i"] = i[order]
    out["contact_j"] = j[order]
    out["contact_force"] = c["force"][order]
    out["contact_overlap"] = c["overlap"][order]
    return out


def run_scene(name: str, build=None) -> dict[str, np.ndarray]:
    """Build scene ``name``, run its protocol, return its :func:`record`. ``build`` replaces
    the builder (a test's perturbed copy of it)."""
    sim, protocol = (build or SCENES[name])()
    protocol(sim)
    return record(sim)


# --------------------------------------------------------------------------- machine
def cpu_signature() -> dict:
    """The CPU model and the codegen-relevant flags of this machine (Numba compiles for the
    host: another model or flag set may round differently)."""
    model, flags = None, set()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, val = line.partition(":")
            if key.strip() == "model name" and model is None:
                model = val.strip()
            elif key.strip() in ("flags", "Features") and not flags:
                flags = set(val.split())
    except OSError:
        pass
    return {
        "cpu_model": model or platform.processor() or platform.machine(),
        "cpu_flags": {f: f in flags for f in CODEGEN_FLAGS},
    }


def machine() -> dict:
    """What decides the rounding of a run: CPU model and codegen flags, the LLVM target Numba
    compiles for, and the numpy/numba versions (numpy does the driver's sums and solves)."""
    import llvmlite.binding as llvm
    import numba

    return {
        **cpu_signature(),
        "llvm_cpu": llvm.get_host_cpu_name(),
        "numpy": np.__version__,
        "numba": numba.__version__,
    }


def git_commit(repo: Path) -> str | None:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=repo, capture_output=True, text=True, timeout=10
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None if out.returncode == 0 else None
