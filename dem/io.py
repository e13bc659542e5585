"""Trajectories (contract 1 of DESIGN.md) written frame by frame with netCDF4.

The file is written under a temporary name and renamed when the writer closes, so a reader
never sees a half-written file; a run that fails still closes (and so keeps) what it wrote.
Contacts of all frames are one CF contiguous ragged array: ``contact_count(frame)`` carries
``sample_dimension = "contact"``.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import netCDF4
import numpy as np

from dem import __version__

_HISTORY_UNITS = {
    "tangential_spring": ("m", "tangential spring elongation", True),
    "rolling_spring": ("m", "rolling spring elongation", True),
    "torsion_spring": ("m", "torsion spring elongation", False),
    "max_overlap": ("m", "maximum overlap reached (Luding law)", False),
}


class TrajectoryWriter:
    """Append frames of a :class:`~dem.simulation.Simulation` to a contract-1 netCDF file.

    Parameters
    ----------
    path : str or path
        Final file name; frames go to ``path + ".part"`` until :meth:`close`.
    sim : Simulation
        Supplies the static data (radius, mass, inertia, walls) and provenance.
    """

    def __init__(self, path, sim):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = self.path.with_name(self.path.name + ".part")
        self.frames = 0
        self.ncontacts = 0
        d = sim.dim
        nc = netCDF4.Dataset(self.tmp, "w", format="NETCDF4")
        self.nc = nc
        nc.Conventions = "CF-1.10"
        nc.title = "micromacro DEM trajectory"
        nc.source = f"micromacro dem {__version__}"
        nc.package_version = __version__
        nc.dimension = d
        nc.scene = json.dumps(sim.scene.to_dict())
        nc.seed = -1 if sim.scene.seed is None else int(sim.scene.seed)
        nc.dt = sim.dt
        nc.created = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
        nc.stress_sign = "compression positive"
        nc.volume_note = "in 2D volumes are areas (m2) and stresses are N/m"
        nc.createDimension("frame", None)
        nc.createDimension("particle", sim.N)
        nc.createDimension("spatial", d)
        nc.createDimension("rotational", 3 if d == 3 else 1)
        nc.createDimension("contact", None)
        nc.createDimension("wall", sim.n_walls)
        nc.createDimension("i", d)
        nc.createDimension("j", d)

        def var(name, dtype, dims, units, long_name, **attrs):
            v = nc.createVariable(name, dtype, dims, zlib=False)
            v.units = units
            v.long_name = long_name
            for k, val in attrs.items():
                setattr(v, k, val)
            return v

        var("time", "f8", ("frame",), "s", "time", axis="T")
        var("spatial", "S1", ("spatial",), "1", "spatial axis")
        nc["spatial"][:] = np.array(list("xyz"[:d]), "S1")
        for name in ("i", "j"):
            var(name, "S1", (name,), "1", f"tensor index {name}")
            nc[name][:] = np.array(list("xyz"[:d]), "S1")
        var("particle_id", "i8", ("particle",), "1", "index of the particle in the scene")[:] = (
            sim.ids
        )
        var("radius", "f8", ("particle",), "m", "particle radius")[:] = sim.radius
        var("mass", "f8", ("particle",), "kg", "particle mass")[:] = sim.mass
        var("inertia", "f8", ("particle",), "kg m2", "moment of inertia")[:] = sim.inertia
        var("position", "f8", ("frame", "particle", "spatial"), "m", "particle position")
        var(
            "velocity",
            "f8",
            ("frame", "particle", "spatial"),
            "m s-1",
            "particle velocity (peculiar: relative to the affine cell flow)",
            reference="peculiar",
        )
        var(
            "angular_velocity",
            "f8",
            ("frame", "particle", "rotational"),
            "rad s-1",
            "particle angular velocity",
        )
        var("cell", "f8", ("frame", "i", "j"), "m", "periodic cell matrix (columns = cell vectors)")
        var("cell_origin", "f8", ("spatial",), "m", "origin of the cell")[:] = sim.origin
        var(
            "velocity_gradient",
            "f8",
            ("frame", "i", "j"),
            "s-1",
            "imposed velocity gradient of the cell",
        )
        var("periodic", "i1", ("spatial",), "1", "periodic flags")[:] = np.array(
            sim.scene.domain.periodic_flags, np.int8
        )
        var(
            "stress",
            "f8",
            ("frame", "i", "j"),
            "Pa" if d == 3 else "N m-1",
            "virial stress of the cell, kinetic + contact (compression positive)",
        )
        cnt = var("contact_count", "i8", ("frame",), "1", "number of contacts in the frame")
        cnt.sample_dimension = "contact"
        var("contact_i", "i8", ("contact",), "1", "particle i of the contact")
        var("contact_j", "i8", ("contact",), "1", "particle j of the contact (j < 0: wall -1-j)")
        var("contact_force", "f8", ("contact", "spatial"), "N", "contact force on i from j")
        var(
            "contact_branch",
            "f8",
            ("contact", "spatial"),
            "m",
            "branch vector centre i -> centre j (minimum image); "
            "walls: twice centre -> contact point",
        )
        var("contact_overlap", "f8", ("contact",), "m", "contact overlap")
        self.history = []
        feats = sim.features
        flags = {
            "tangential_spring": feats.FRICTION,
            "rolling_spring": feats.ROLLING,
            "torsion_spring": feats.TORSION,
            "max_overlap": feats.NORMAL == 2,
        }
        for name, on in flags.items():
            if on:
                units, ln, vec = _HISTORY_UNITS[name]
                dims = ("contact", "spatial") if vec else ("contact",)
                var("contact_" + name, "f8", dims, units, ln)
                self.history.append(name)
        if sim.n_walls:
            var(
                "wall_normal", "f8", ("wall", "spatial"), "1", "wall unit normal (into the domain)"
            )[:] = sim.wall_n
            var("wall_position", "f8", ("frame", "wall", "spatial"), "m", "a point on the wall")
            var(
                "wall_force",
                "f8",
                ("frame", "wall", "spatial"),
                "N",
                "force of the particles on the wall",
            )
        for name, units, ln in (
            ("kinetic_energy", "J", "translational kinetic energy (peculiar)"),
            ("rotational_energy", "J", "rotational kinetic energy"),
        ):
            var(name, "f8", ("frame",), units, ln)
        if feats.ENERGY:
            for name, ln in (
                ("elastic_energy", "elastic energy stored in contacts"),
                ("dissipated_energy", "energy dissipated since the start"),
                ("work_walls", "work done by the walls on the particles"),
                ("work_cell", "work done by the cell deformation"),
                ("work_gravity", "work done by gravity"),
                ("work_prescribed", "work done by particles with prescribed velocity"),
            ):
                var(name, "f8", ("frame",), "J", ln)

    def write(self, sim) -> None:
        """Append the current state of ``sim`` as a frame."""
        nc = self.nc
        k = self.frames
        nc["time"][k] = sim.time
        nc["position"][k] = sim.positions
        nc["velocity"][k] = sim.v
        nc["angular_velocity"][k] = sim.w
        nc["cell"][k] = sim.H
        nc["velocity_gradient"][k] = sim.L
        nc["stress"][k] = sim.stress()
        nc["kinetic_energy"][k] = sim.kinetic_energy()
        nc["rotational_energy"][k] = sim.rotational_energy()
        if sim.features.ENERGY:
            e = sim.energies()
            for name, key in (
                ("elastic_energy", "elastic"),
                ("dissipated_energy", "dissipated"),
                ("work_walls", "work_walls"),
                ("work_cell", "work_cell"),
                ("work_gravity", "work_gravity"),
                ("work_prescribed", "work_prescribed"),
            ):
                nc[name][k] = e[key]
        c = sim.contacts()
        m = len(c["i"])
        a, b = self.ncontacts, self.ncontacts + m
        nc["contact_count"][k] = m
        if m:
            nc["contact_i"][a:b] = c["i"]
            nc["contact_j"][a:b] = c["j"]
            nc["contact_force"][a:b] = c["force"]
            nc["contact_branch"][a:b] = c["branch"]
            nc["contact_overlap"][a:b] = c["overlap"]
            for name in self.history:
                nc["contact_" + name][a:b] = c[name]
        if sim.n_walls:
            # the plane n.(x - origin) = p: its point closest to the origin of the cell
            pts = sim.origin + sim.wall_p[:, None] * sim.wall_n
            nc["wall_position"][k] = pts
            nc["wall_force"][k] = sim.wall_f
        self.ncontacts = b
        self.frames += 1
        nc.sync()

    def close(self) -> Path:
        """Close and move the file to its final name (atomic rename)."""
        if self.nc is not None:
            self.nc.close()
            self.nc = None
            os.replace(self.tmp, self.path)
        return self.path

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
