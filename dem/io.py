"""Trajectories (contract 1 of DESIGN.md) written frame by frame with netCDF4.

The file is written under a temporary name and renamed when the writer closes, so a reader
never sees a half-written file; a run that fails still closes (and so keeps) what it wrote.
Contacts of all frames are one CF contiguous ragged array: ``contact_count(frame)`` carries
``sample_dimension = "contact"``. Every variable's dims, ``units`` (for the run's dimension) and
``long_name`` come from the one table of the contract, :data:`contracts.TRAJECTORY`.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import netCDF4
import numpy as np

from contracts import TRAJECTORY
from contracts.atomic import commit_temporary, temporary_path
from dem import __version__

# contract-1 energy variables and their keys in Simulation.energies()
#: contacts per HDF5 chunk of the contact variables (16384 contacts: 384 kB of 3D forces)
CONTACT_CHUNK = 16384

_ENERGIES = (
    ("elastic_energy", "elastic"),
    ("dissipated_energy", "dissipated"),
    ("work_walls", "work_walls"),
    ("work_cell", "work_cell"),
    ("work_gravity", "work_gravity"),
    ("work_prescribed", "work_prescribed"),
)


class TrajectoryWriter:
    """Append frames of a :class:`~dem.simulation.Simulation` to a contract-1 netCDF file.

    Parameters
    ----------
    path : str or path
        Final file name; frames go to a temporary file beside it
        (:func:`contracts.atomic.temporary_path`) until :meth:`close` renames it.
    sim : Simulation
        Supplies the static data (radius, mass, inertia, walls) and provenance.
    scene : str, optional
        JSON of the scene for the ``scene`` attribute (default ``sim``'s; a simulation
        restored from a checkpoint passes that of the run it continues).
    """

    def __init__(self, path, sim, scene: str | None = None):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = temporary_path(self.path)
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
        nc.scene = json.dumps(sim.scene.to_dict()) if scene is None else scene
        nc.seed = -1 if sim.scene.seed is None else int(sim.scene.seed)
        nc.dt = sim.dt
        nc.created = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
        nc.stress_sign = "compression positive"
        nc.volume_note = (
            "in 2D volumes are areas (m2), densities kg m-2, masses kg, forces N, "
            "stresses N m-1, energies J"
        )
        nc.createDimension("frame", None)
        nc.createDimension("particle", sim.N)
        nc.createDimension("spatial", d)
        nc.createDimension("rotational", 3 if d == 3 else 1)
        nc.createDimension("contact", None)
        nc.createDimension("wall", sim.n_walls)
        nc.createDimension("i", d)
        nc.createDimension("j", d)

        def label(name, long_name):
            v = nc.createVariable(name, "S1", (name,), zlib=False)
            v.units = "1"
            v.long_name = long_name
            v[:] = np.array(list("xyz"[:d]), "S1")

        def var(name, dtype, **attrs):
            # dims, units and long name from the one table of contract 1
            spec = TRAJECTORY[name]
            dims = spec.dims_for(d)
            chunks = None
            if dims and dims[0] == "contact":
                # netCDF's default chunk of an unlimited dim with a fixed trailing one is one
                # row: a contact per chunk made reads of a long run's contacts crawl
                chunks = (CONTACT_CHUNK, *(len(nc.dimensions[n]) for n in dims[1:]))
            v = nc.createVariable(name, dtype, dims, zlib=False, chunksizes=chunks)
            v.setncatts({**spec.attrs(d), **attrs})
            return v

        label("spatial", "spatial axis")
        label("i", "tensor index i")
        label("j", "tensor index j")
        var("time", "f8", axis="T")
        var("particle_id", "i8")[:] = sim.ids
        var("radius", "f8")[:] = sim.radius
        var("mass", "f8")[:] = sim.mass
        var("inertia", "f8")[:] = sim.inertia
        var("position", "f8")
        var("velocity", "f8", reference="peculiar")
        var("angular_velocity", "f8")
        var("cell", "f8")
        var("cell_origin", "f8")[:] = sim.origin
        var("velocity_gradient", "f8")
        var("periodic", "i1")[:] = np.array(sim.scene.domain.periodic_flags, np.int8)
        var("stress", "f8")
        var("contact_count", "i8", sample_dimension="contact")
        for name in ("contact_i", "contact_j"):
            var(name, "i8")
        for name in ("contact_force", "contact_branch", "contact_overlap"):
            var(name, "f8")
        feats = sim.features
        self.history = _history(feats)
        for name in self.history:
            var("contact_" + name, "f8")
        if sim.n_walls:
            var("wall_normal", "f8")[:] = sim.wall_n
            var("wall_position", "f8")
            var("wall_force", "f8")
        var("kinetic_energy", "f8")
        var("rotational_energy", "f8")
        if feats.ENERGY:
            for name, _ in _ENERGIES:
                var(name, "f8")
        nc.sync()  # the header on disk: a killed run's file holds it even before a frame

    @classmethod
    def resumed(cls, path, tmp, frames: int, contacts: int, sim) -> TrajectoryWriter:
        """The writer of a killed run, continued: its temporary file ``tmp`` (which holds
        at least ``frames`` frames and ``contacts`` contacts, the counts of the checkpoint
        resumed from) opened for appending after them; frames the killed run wrote later
        are written over (a resumed run writes them again). ``sim``: the restored
        simulation (its features name the contact history variables)."""
        self = cls.__new__(cls)
        self.path, self.tmp = Path(path), Path(tmp)
        nc = netCDF4.Dataset(self.tmp, "a")
        have = (nc.dimensions["frame"].size, nc.dimensions["contact"].size)
        if have[0] < frames or have[1] < contacts:
            nc.close()
            raise ValueError(
                f"{str(self.tmp)!r} holds {have[0]} frames and {have[1]} contacts, fewer than "
                f"the checkpoint's {frames} and {contacts}: it is not that run's trajectory"
            )
        self.nc = nc
        self.frames, self.ncontacts = int(frames), int(contacts)
        self.history = _history(sim.features)
        return self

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
            for name, key in _ENERGIES:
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
            commit_temporary(self.tmp, self.path)
        return self.path

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _history(feats) -> list[str]:
    """The contact history variables (``contact_<name>``) of a kernel's features."""
    flags = {
        "tangential_spring": feats.FRICTION,
        "rolling_spring": feats.ROLLING,
        "torsion_spring": feats.TORSION,
        "max_overlap": feats.NORMAL == 2,
    }
    return [name for name, on in flags.items() if on]
