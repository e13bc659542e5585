"""Particles, contact networks and the cell of a trajectory (contract 1) as VTK files for ParaView.

One ``.vtu`` file (VTK XML unstructured grid, written by meshio) per frame and per kind, and one
``.pvd`` collection per kind that lists the frames with their times, so that ParaView animates
them (open the ``.pvd``):

``particles.pvd`` -> ``particles_000000.vtu``, ...
    One vertex per particle at its centre. Point data: ``radius`` (m), ``velocity`` (m/s, lab
    frame), ``angular_velocity`` (rad/s; in 2D the vector ``(0, 0, omega_z)``), ``force`` (N, the
    sum of the particle's contact forces, walls included; no gravity), ``mass`` (kg),
    ``particle_id`` (the file's ``particle_id``, else the index) and ``type`` (``species``, else 0).
``contacts.pvd`` -> ``contacts_000000.vtu``, ...
    One line per contact, from the centre of ``i`` to the centre of ``j`` (to the contact point
    for a wall contact). Cell data: ``force`` (N, on ``i`` from ``j``), ``normal`` (unit vector
    ``i -> j``), ``normal_force`` (N, the scalar ``-f . n``: **positive in compression**),
    ``normal_force_vector`` and ``tangential_force`` (N; they add up to ``force``),
    ``tangential_force_magnitude`` (N), ``branch`` (m, centre ``i`` -> centre ``j``, minimum
    image; walls: -> contact point, doubled, as in contract 1), ``overlap`` (m), ``i``, ``j``
    (``j < 0``: wall ``-1 - j``), ``contact`` (the contact's index in its frame) and
    ``crosses_boundary`` (1 for a pair contact through a periodic boundary).
``cell.pvd`` -> ``cell_000000.vtu``, ...
    The periodic cell ``o + H [0, 1)^d`` as one hexahedron (3D) or quad (2D), sheared with it.

A contact across a periodic boundary joins ``i`` to the image of ``j``, which lies outside the
cell: drawn whole it would stick out of the box, and ``i -> j`` (the wrapped centre) would cross
the box. It is drawn as **two half lines**, ``x_i -> x_i + l/2`` and ``x_j -> x_j - l/2``, each
ending at the contact point (``x_i + l/2``, or its periodic image) on its own side of the
boundary and carrying the contact's data (``crosses_boundary = 1``, the same ``contact``
index): the network looks as it does in an infinite periodic packing. A sum over the contacts'
cells counts such a contact twice; select ``crosses_boundary == 0`` or use ``contact`` to count
once.

Points are always 3D (ParaView's filters need three components): a 2D file gets ``z = 0`` and
its vectors a zero third component.

Why meshio: it is a dependency already (the continuum package writes its meshes with it), its
VTU writer is kept and tested upstream, writes compressed binary XML and reads the files back
(the tests do), and it needs no VTK installation. meshio writes no ``.vtp`` (polydata) nor ``.pvd``
collections: the particles and contacts are unstructured grids of vertex and line cells, which
ParaView treats alike, and the ``.pvd`` (a few lines of XML) is written here. A frame without
contacts is written as ASCII XML (empty arrays).
"""

from __future__ import annotations

import contextlib
import io
import os
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np
import xarray as xr

from micromacro.trajectory import Frame, TrajectoryError, iter_frames, read_trajectory

KINDS = ("particles", "contacts", "cell")


def _pad3(a: np.ndarray) -> np.ndarray:
    """(n, d) -> (n, 3), zeros appended (2D vectors and points in ParaView's 3D)."""
    a = np.asarray(a, float)
    out = np.zeros((a.shape[0], 3))
    out[:, : a.shape[1]] = a
    return out


def _spin3(w: np.ndarray) -> np.ndarray:
    """Angular velocity as a 3-vector: 2D (n, 1) -> (0, 0, w_z)."""
    w = np.asarray(w, float)
    if w.shape[1] == 3:
        return w
    out = np.zeros((w.shape[0], 3))
    out[:, 2] = w[:, 0]
    return out


def particle_forces(frame: Frame) -> np.ndarray:
    """Sum of the contact forces on each particle (N), shape (N, d).

    A pair contact adds ``f_ij`` to ``i`` and ``-f_ij`` to ``j`` (Newton's third law); a wall
    contact adds ``f_iw`` to ``i``. Body forces (gravity) are not included.
    """
    d = frame.dim
    out = np.zeros((frame.n_particles, d))
    f = frame.contact_force
    pair = frame.contact_j >= 0
    for a in range(d):
        out[:, a] += np.bincount(frame.contact_i, f[:, a], minlength=frame.n_particles)
        out[:, a] -= np.bincount(frame.contact_j[pair], f[pair, a], minlength=frame.n_particles)
    return out


def particles_mesh(frame: Frame, particle_id=None, species=None):
    """The particles of ``frame`` as a :class:`meshio.Mesh` of vertex cells (see module doc).

    Parameters
    ----------
    frame : Frame
        One frame (:func:`micromacro.trajectory.get_frame`).
    particle_id, species : array (N,) of int, optional
        Written as ``particle_id`` (default ``0 .. N-1``) and ``type`` (default 0).
    """
    import meshio

    n = frame.n_particles
    pid = np.arange(n) if particle_id is None else np.asarray(particle_id, np.int64)
    typ = np.zeros(n, np.int64) if species is None else np.asarray(species, np.int64)
    point_data = {
        "radius": np.asarray(frame.radius, float),
        "velocity": _pad3(frame.velocity),
        "angular_velocity": _spin3(frame.angular_velocity),
        "force": _pad3(particle_forces(frame)),
        "mass": np.asarray(frame.mass, float),
        "particle_id": pid.astype(np.int64),
        "type": typ.astype(np.int64),
    }
    cells = [("vertex", np.arange(n, dtype=np.int64)[:, None])]
    return meshio.Mesh(_pad3(frame.position), cells, point_data=point_data)


def contacts_mesh(frame: Frame, tol: float = 1e-9):
    """The contacts of ``frame`` as a :class:`meshio.Mesh` of line cells (see module doc).

    A pair contact whose branch vector does not end at ``x_j`` (farther than ``tol`` times the
    largest radius) crosses a periodic boundary and is drawn as two half lines.

    Returns
    -------
    meshio.Mesh
        Each line has its own two points (``Cell Data to Point Data`` in ParaView is then
        exact, which the Tube filter's radius needs).
    """
    import meshio

    x = frame.position
    i, j = frame.contact_i, frame.contact_j
    branch = frame.contact_branch
    f = frame.contact_force
    c = frame.n_contacts
    pair = j >= 0
    wall = ~pair
    end = x[i] + branch
    end[wall] = x[i[wall]] + 0.5 * branch[wall]
    jj = np.where(pair, j, 0)
    mismatch = np.linalg.norm(end - x[jj], axis=1) if c else np.zeros(0)
    scale = tol * (float(np.max(frame.radius)) if frame.n_particles else 1.0)
    crosses = pair & (mismatch > scale)

    length = np.linalg.norm(branch, axis=1)
    if np.any(length <= 0):
        k = int(np.flatnonzero(length <= 0)[0])
        raise TrajectoryError(f"contact_branch: contact {k} of the frame has a zero branch")
    normal = branch / length[:, None]
    fn = np.sum(f * normal, axis=1)
    fn_vec = fn[:, None] * normal
    ft = f - fn_vec
    data = {
        "force": f,
        "normal": normal,
        "normal_force": -fn,
        "normal_force_vector": fn_vec,
        "tangential_force": ft,
        "tangential_force_magnitude": np.linalg.norm(ft, axis=1),
        "branch": branch,
        "overlap": np.asarray(frame.contact_overlap, float),
        "i": i.astype(np.int64),
        "j": j.astype(np.int64),
        "contact": np.arange(c, dtype=np.int64),
        "crosses_boundary": crosses.astype(np.int64),
    }
    # whole lines, then the second halves of the crossing contacts
    start = x[i].copy()
    stop = end.copy()
    stop[crosses] = x[i[crosses]] + 0.5 * branch[crosses]
    half = np.flatnonzero(crosses)
    start = np.concatenate([start, x[j[half]]])
    stop = np.concatenate([stop, x[j[half]] - 0.5 * branch[half]])
    rows = np.concatenate([np.arange(c), half])
    m = rows.size
    points = np.empty((2 * m, frame.dim))
    points[0::2], points[1::2] = start, stop
    cell_data = {}
    for name, v in data.items():
        v = np.asarray(v)[rows]
        cell_data[name] = [_pad3(v) if v.ndim == 2 else v]
    cells = [("line", np.arange(2 * m, dtype=np.int64).reshape(m, 2))]
    return meshio.Mesh(_pad3(points), cells, cell_data=cell_data)


def cell_mesh(frame: Frame):
    """The periodic cell ``o + H [0, 1)^d`` of ``frame`` as one hexahedron or quad."""
    import meshio

    d = frame.dim
    if d == 3:
        s = np.array(
            [
                [0, 0, 0],
                [1, 0, 0],
                [1, 1, 0],
                [0, 1, 0],
                [0, 0, 1],
                [1, 0, 1],
                [1, 1, 1],
                [0, 1, 1],
            ],
            float,
        )
        kind = "hexahedron"
    else:
        s = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
        kind = "quad"
    corners = frame.origin + s @ frame.cell.T
    cells = [(kind, np.arange(len(s), dtype=np.int64)[None, :])]
    return meshio.Mesh(_pad3(corners), cells)


def write_pvd(path: str | os.PathLike, files, times) -> Path:
    """Write the ParaView collection ``path`` (.pvd): ``files`` (relative to its folder) at
    ``times`` (s), in order; returns ``path``."""
    path = Path(path)
    rows = "".join(
        f'    <DataSet timestep="{float(t)!r}" group="" part="0" file={quoteattr(str(f))}/>\n'
        for f, t in zip(files, times, strict=True)
    )
    path.write_text(
        '<?xml version="1.0"?>\n'
        '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">\n'
        f"  <Collection>\n{rows}  </Collection>\n</VTKFile>\n"
    )
    return path


def _write_mesh(path: Path, mesh, binary: bool) -> None:
    import meshio

    binary = binary and not all(len(block.data) == 0 for block in mesh.cells)
    # meshio warns on stderr that ASCII is for debugging: chosen here, so not shown
    with contextlib.redirect_stderr(io.StringIO()) if not binary else contextlib.nullcontext():
        meshio.write(path, mesh, file_format="vtu", binary=binary)


def write_vtk(
    trajectory, out_dir: str | os.PathLike, *, frames=None, binary: bool = True
) -> list[Path]:
    """Write the particles, contacts and cell of a trajectory as VTK files for ParaView.

    Parameters
    ----------
    trajectory : path or xarray.Dataset
        A contract-1 trajectory: a netCDF file (read lazily, one frame in memory at a time) or
        a dataset (e.g. from :class:`micromacro.trajectory.TrajectoryBuilder` or a LAMMPS dump
        read by :func:`micromacro.readers.read_lammps_dump`).
    out_dir : path
        Folder of the files (created if needed).
    frames : slice or sequence of int, optional
        The frames to write (default all).
    binary : bool
        Compressed binary XML (default) or ASCII XML (larger; for reading by eye).

    Returns
    -------
    list of Path
        The three collections ``particles.pvd``, ``contacts.pvd``, ``cell.pvd``, then the
        ``.vtu`` files of every frame (``particles_000000.vtu`` ... numbered by frame index).

    Examples
    --------
    >>> write_vtk("trajectory.nc", "vtk")  # doctest: +SKIP
    >>> # in ParaView: File > Open > vtk/particles.pvd and vtk/contacts.pvd
    """
    if isinstance(trajectory, xr.Dataset):
        from micromacro.trajectory import validate_trajectory

        validate_trajectory(trajectory)
        ds, close = trajectory, False
    else:
        ds, close = read_trajectory(trajectory), True
    try:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        idx = range(ds.sizes["frame"])
        if isinstance(frames, slice):
            idx = idx[frames]
        elif frames is not None:
            idx = [int(k) % ds.sizes["frame"] for k in np.atleast_1d(frames)]
        idx = list(idx)
        if not idx:
            raise TrajectoryError(f"frames: {frames!r} selects none of {ds.sizes['frame']} frames")
        pid = ds["particle_id"].values if "particle_id" in ds else None
        species = ds["species"].values if "species" in ds else None
        written: dict[str, list[str]] = {k: [] for k in KINDS}
        times = []
        for k, frame in zip(idx, iter_frames(ds, idx), strict=True):
            meshes = {
                "particles": particles_mesh(frame, pid, species),
                "contacts": contacts_mesh(frame),
                "cell": cell_mesh(frame),
            }
            for kind, mesh in meshes.items():
                name = f"{kind}_{k:06d}.vtu"
                _write_mesh(out / name, mesh, binary)
                written[kind].append(name)
            times.append(frame.time)
        pvds = [write_pvd(out / f"{kind}.pvd", written[kind], times) for kind in KINDS]
        return pvds + [out / name for kind in KINDS for name in written[kind]]
    finally:
        if close:
            ds.close()
