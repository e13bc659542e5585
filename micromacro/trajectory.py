"""Contract 1: the trajectory file (any DEM -> micromacro).

One netCDF file per run, written and read with xarray. Dimensions ``frame``, ``particle``,
``spatial`` (2 or 3), ``rotational`` (1 in 2D, 3 in 3D), ``contact`` (the contacts of all
frames, concatenated: a CF *contiguous ragged array* whose per-frame counts are
``contact_count`` with ``sample_dimension = "contact"``) and ``wall``.

The variables (dims, units in 2D and 3D, long names, which are required) are the one table
:data:`contracts.TRAJECTORY`, which the writers and :func:`validate_trajectory` share.

Conventions (see DESIGN.md): SI units; ``contact_force`` is the force on particle ``i``
from ``j``; ``contact_branch`` points from the centre of ``i`` to the centre of ``j``
(minimum image), and for a wall contact (``j = -1 - wall_index``) to the contact point,
doubled, so that a wall looks like a mirror particle. Particle ``i`` therefore owns the
segment ``[x_i, x_i + l/2]`` of every contact, and a pair contact is the segment
``[x_i, x_i + l]`` shared by both particles.

This module holds

* :class:`Frame` -- one frame as plain NumPy arrays (documented shapes), the input of
  :mod:`micromacro.averages` and :mod:`micromacro.cg`;
* :class:`TrajectoryBuilder` -- build a contract-1 dataset in memory, frame by frame
  (tests and readers use it; so can any DEM);
* :func:`write_trajectory`, :func:`read_trajectory`, :func:`validate_trajectory`,
  :func:`get_frame`, :func:`iter_frames`;
* :func:`check_netcdf`, :func:`open_netcdf` and :func:`check_kind` -- the input checks of
  any netCDF file a command reads (missing, empty, text, truncated, corrupted; the wrong
  contract).
"""

from __future__ import annotations

import itertools
import json
import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import xarray as xr

from contracts import HISTORY, TRAJECTORY, ContractError, validate
from contracts.atomic import write_atomic
from micromacro import __version__

# the variables of contract 1 (dims, units in 2D and 3D, long names) are the one table
# contracts.TRAJECTORY; the contact history variables a scene may carry:
HISTORY_VARIABLES = HISTORY


class TrajectoryError(ContractError):
    """A trajectory does not follow contract 1 (the message names the variable)."""


class NetCDFFileError(ContractError):
    """An input file is no readable netCDF file: missing, empty, text, truncated or corrupted."""


_HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"
_NETCDF3_SIGNATURES = (b"CDF\x01", b"CDF\x02", b"CDF\x05")


def _hdf5_declared_size(head: bytes) -> int | None:
    """The end-of-file address an HDF5 superblock at offset 0 declares (bytes), or None."""
    if len(head) < 9:
        return None
    version = head[8]
    if version in (0, 1):
        size_off = head[13] if len(head) > 13 else 0
        # signature 8, versions and sizes 8, leaf/internal K 4, flags 4 (v1: + K 2, reserved 2)
        start = 24 + (4 if version == 1 else 0) + 2 * size_off
    elif version in (2, 3):
        size_off = head[9]
        start = 12 + 2 * size_off  # signature 8, version/sizes/flags 4, base and extension
    else:
        return None
    if size_off not in (4, 8) or len(head) < start + size_off:
        return None
    return int.from_bytes(head[start : start + size_off], "little")


def check_netcdf(path: str | os.PathLike, *, what: str = "input") -> Path:
    """Refuse a file that cannot be a readable netCDF file, before any work, naming it.

    Checks, reading at most the file's first 4 kB and then opening it with the netCDF
    library: the file exists and is a file, is not empty, starts with the netCDF-3 or HDF5
    (netCDF-4) signature (a text file is named as such), is not shorter than the size its
    HDF5 superblock declares (a truncated copy), and opens (a corrupted HDF5 structure).

    Parameters
    ----------
    path : path
        The file.
    what : str
        What the file is for, used in the message (e.g. ``"trajectory"``).

    Returns
    -------
    Path
        ``path`` as a :class:`~pathlib.Path`.

    Raises
    ------
    NetCDFFileError
        One line naming the file, what is wrong with it and what a valid file is.
    """
    path = Path(path)
    name = f"{what} {str(path)!r}"
    if not path.exists():
        raise NetCDFFileError(f"{name}: no such file")
    if not path.is_file():
        raise NetCDFFileError(f"{name}: is a folder, not a netCDF file")
    size = path.stat().st_size
    if size == 0:
        raise NetCDFFileError(f"{name}: the file is empty (0 bytes), not a netCDF file")
    with open(path, "rb") as f:
        head = f.read(4096)
    # an HDF5 superblock may follow a user block of 512, 1024, 2048 bytes
    user_block = any(head[k : k + 8] == _HDF5_SIGNATURE for k in (512, 1024, 2048))
    if not head.startswith((_HDF5_SIGNATURE, *_NETCDF3_SIGNATURES)) and not user_block:
        try:
            text = head.decode("utf-8")
            kind = "a text file" if text.isprintable() or "\n" in text else "not netCDF"
        except UnicodeDecodeError:
            kind = "not netCDF"
        raise NetCDFFileError(
            f"{name}: {kind}, not a netCDF file (no netCDF-3 or HDF5 signature at its start)"
        )
    declared = _hdf5_declared_size(head) if head.startswith(_HDF5_SIGNATURE) else None
    if declared is not None and size < declared:
        raise NetCDFFileError(
            f"{name}: truncated: {size} bytes of the {declared} its HDF5 header declares "
            "(an interrupted copy or write?)"
        )
    try:
        import netCDF4

        netCDF4.Dataset(path).close()
    except OSError as e:
        raise NetCDFFileError(
            f"{name}: corrupted (or truncated): the netCDF library cannot open it "
            f"({e.strerror or e})"
        ) from None
    return path


def open_netcdf(path: str | os.PathLike, *, what: str = "input", chunks=None) -> xr.Dataset:
    """:func:`check_netcdf`, then :func:`xarray.open_dataset` (lazy), corruption named.

    An HDF5 error while xarray decodes the file's coordinates (a corrupted object the header
    check did not reach) is a :class:`NetCDFFileError` naming the file, not a traceback.
    Damage inside a data variable's chunks shows only when the chunk is read.
    """
    path = check_netcdf(path, what=what)
    try:
        return xr.open_dataset(path, chunks=chunks)
    except (OSError, RuntimeError) as e:  # the netCDF library's HDF errors
        raise NetCDFFileError(
            f"{what} {str(path)!r}: corrupted: decoding it failed ({e})"
        ) from None


def check_kind(ds: xr.Dataset, path, *, needs: str) -> None:
    """Refuse a time series given where a trajectory is needed, and the reverse.

    Parameters
    ----------
    ds : xarray.Dataset
        The opened file.
    path : path
        Its file name, for the message.
    needs : {"trajectory", "time series"}
        What the command reads: contract 1 (dims ``frame`` and ``particle``) or contract 2
        (dim ``time``, no ``particle``).

    Raises
    ------
    TrajectoryError
        Naming the file, what it is and what is needed.
    """
    is_trajectory = "frame" in ds.dims and "particle" in ds.dims
    is_series = "time" in ds.dims and "particle" not in ds.dims
    if needs == "trajectory" and not is_trajectory and is_series:
        raise TrajectoryError(
            f"{str(path)!r} is an element-test time series (contract 2: dim 'time', no "
            "'frame'/'particle'); a trajectory (contract 1, e.g. trajectory.nc of micromacro "
            "run on a scene) is needed"
        )
    if needs == "time series" and is_trajectory:
        raise TrajectoryError(
            f"{str(path)!r} is a trajectory (contract 1: dims 'frame', 'particle'); an "
            "element-test time series (contract 2, e.g. timeseries.nc of micromacro run on "
            "a protocol) or a campaign dataset is needed"
        )


@dataclass
class Frame:
    """One frame of a trajectory as NumPy arrays (N particles, C contacts, W walls, d dims).

    Attributes
    ----------
    time : float
        Time, s.
    position, velocity : ndarray (N, d)
        Centres (m, wrapped into the cell where periodic) and velocities (m/s).
    angular_velocity : ndarray (N, 1 in 2D or 3 in 3D)
        rad/s.
    radius, mass, inertia : ndarray (N,)
        m, kg, kg m2.
    cell : ndarray (d, d)
        Cell matrix, m; columns are the cell vectors, the origin is 0.
    periodic : ndarray (d,) of bool
        Periodicity of each cell vector.
    contact_i, contact_j : ndarray (C,) of int
        Contact pairs; ``j < 0`` is wall ``-1 - j``.
    contact_force : ndarray (C, d)
        Force on ``i`` from ``j``, N.
    contact_branch : ndarray (C, d)
        Centre ``i`` -> centre ``j`` (walls: -> contact point, doubled), m.
    contact_overlap : ndarray (C,)
        m.
    wall_normal : ndarray (W, d)
        Unit normals of the planar walls.
    wall_position : ndarray (W, d) or (W,)
        A point on each wall (or its offset along the normal), m.
    wall_force : ndarray (W, d)
        Force on each wall, N.
    history : dict
        Contact history arrays (``contact_tangential_spring`` ...), only those present.
    origin : ndarray (d,)
        Origin o of the cell, m (default 0): the cell is ``o + cell [0, 1)^d``.
    cell_velocity_gradient : ndarray (d, d)
        Imposed velocity gradient L of a deforming cell, 1/s (``dH/dt = L H``; default 0).
        A periodic image ``x + H n`` of a particle moves with ``v + L H n``: across a sheared
        (Lees-Edwards) boundary the velocity jumps by the imposed gradient times the cell
        vector. ``velocity`` always holds the full (lab-frame) velocities; a file that stores
        peculiar velocities (relative to ``L (x - o)``, as our DEM does) is converted by
        :func:`get_frame`.
    """

    time: float
    position: np.ndarray
    velocity: np.ndarray
    angular_velocity: np.ndarray
    radius: np.ndarray
    mass: np.ndarray
    inertia: np.ndarray
    cell: np.ndarray
    periodic: np.ndarray
    contact_i: np.ndarray
    contact_j: np.ndarray
    contact_force: np.ndarray
    contact_branch: np.ndarray
    contact_overlap: np.ndarray
    wall_normal: np.ndarray
    wall_position: np.ndarray
    wall_force: np.ndarray
    history: dict = field(default_factory=dict)
    origin: np.ndarray | None = None
    cell_velocity_gradient: np.ndarray | None = None

    def __post_init__(self):
        d = self.position.shape[1]
        self.origin = np.zeros(d) if self.origin is None else np.asarray(self.origin, float)
        if self.cell_velocity_gradient is None:
            self.cell_velocity_gradient = np.zeros((d, d))
        else:
            self.cell_velocity_gradient = np.asarray(self.cell_velocity_gradient, float)
        if self.origin.shape != (d,):
            raise TrajectoryError(f"origin: expected shape ({d},), got {self.origin.shape}")
        if self.cell_velocity_gradient.shape != (d, d):
            raise TrajectoryError(
                f"cell_velocity_gradient: expected shape ({d}, {d}), "
                f"got {self.cell_velocity_gradient.shape}"
            )

    def wrapped(self) -> tuple[np.ndarray, np.ndarray]:
        """Positions wrapped into the cell along its periodic vectors, and matching velocities.

        A centre that lies outside (a dump written between re-neighbourings) is moved by a
        lattice vector ``H n`` into ``o + H [0, 1)``; its velocity changes by ``L H n`` (the
        image's velocity in a deforming cell). Returns ``(position (N, d), velocity (N, d))``.
        """
        s = (self.position - self.origin) @ np.linalg.inv(self.cell).T
        n = np.where(self.periodic, -np.floor(s), 0.0)
        if not np.any(n):
            return self.position, self.velocity
        shift = n @ self.cell.T
        return self.position + shift, self.velocity + shift @ self.cell_velocity_gradient.T

    def wrapped_to_box(self) -> tuple[np.ndarray, np.ndarray]:
        """Positions wrapped into the box ``[o, o + diag(T)]`` of the cell's triangular basis
        T (:func:`triangular_basis`), and the images' velocities (``v + L T n``).

        For a sheared cell that box differs from the tilted cell; it is the fundamental
        domain on which :meth:`micromacro.cg.Grid.for_cell` lays its grid and in which
        axis-aligned regions are meant.
        """
        tri = triangular_basis(self.cell, self.periodic)
        x = self.position.copy()
        v = self.velocity.copy()
        for a in range(self.dim - 1, -1, -1):  # last axis first: h_a has no later components
            if not self.periodic[a]:
                continue
            n = -np.floor((x[:, a] - self.origin[a]) / tri[a, a])
            shift = n[:, None] * tri[:, a]
            x += shift
            v += shift @ self.cell_velocity_gradient.T
        return x, v

    @property
    def dim(self) -> int:
        """Spatial dimension d (2 or 3)."""
        return self.position.shape[1]

    @property
    def n_particles(self) -> int:
        return self.position.shape[0]

    @property
    def n_contacts(self) -> int:
        return self.contact_i.shape[0]

    @property
    def cell_volume(self) -> float:
        """|det cell|: volume (3D, m3) or area (2D, m2) of the cell."""
        return float(abs(np.linalg.det(self.cell)))

    @property
    def particle_volume(self) -> np.ndarray:
        """Volume of each sphere (3D, m3) or area of each disk (2D, m2)."""
        r = self.radius
        return np.pi * r**2 if self.dim == 2 else 4.0 / 3.0 * np.pi * r**3

    @property
    def is_wall_contact(self) -> np.ndarray:
        return self.contact_j < 0

    def contact_segment(self) -> np.ndarray:
        """Segment owned by particle ``i`` of each contact: ``l`` (pairs) or ``l/2`` (walls), m."""
        seg = self.contact_branch.copy()
        seg[self.is_wall_contact] *= 0.5
        return seg

    def contact_point(self) -> np.ndarray:
        """Contact points (m): ``x_i + l/2`` for every contact (pairs and walls)."""
        return self.position[self.contact_i] + 0.5 * self.contact_branch


def _as(a, shape, name, dtype=float):
    a = np.asarray(a, dtype=dtype)
    if a.shape != tuple(shape):
        raise TrajectoryError(f"{name}: expected shape {tuple(shape)}, got {a.shape}")
    if dtype is float and not np.all(np.isfinite(a)):
        raise TrajectoryError(f"{name}: contains non-finite values")
    return a


def minimum_image(delta: np.ndarray, cell: np.ndarray, periodic: np.ndarray) -> np.ndarray:
    """Minimum-image of separation vectors ``delta`` (..., d) in the cell (m)."""
    inv = np.linalg.inv(cell)
    frac = delta @ inv.T
    frac = frac - np.where(periodic, np.round(frac), 0.0)
    return frac @ cell.T


def triangular_basis(cell: np.ndarray, periodic, max_index: int = 6) -> np.ndarray:
    """An upper-triangular basis of the same periodic lattice as ``cell`` (m).

    A sheared cell may be stored with any basis of its lattice (our DEM's tilt remap, for
    instance, also takes the tilted y vector off the x vector). The triangular basis
    (LAMMPS' convention: a along x, b in the xy plane) has a box ``[0, diag]`` that is a
    fundamental domain of the lattice. Built from lattice vectors ``H n`` with
    ``|n_a| <= max_index``: the shortest one along x, then the one of smallest positive y in
    the xy plane, then the one of smallest positive z. A cell that is triangular already
    is returned as is.

    Raises
    ------
    ValueError
        If no such basis exists within ``max_index`` (e.g. a lattice with no vector along
        x), or if a non-periodic cell vector is not axis-aligned.
    """
    h = np.asarray(cell, float)
    d = h.shape[0]
    if np.all(np.tril(h, -1) == 0) and np.all(np.diag(h) > 0):
        return h
    if not np.all(np.asarray(periodic, bool)):
        raise ValueError(
            f"cell: {h.tolist()} is not upper triangular and not periodic along every cell "
            "vector: no box-shaped fundamental domain; give the grid box explicitly"
        )
    rng = range(-max_index, max_index + 1)
    ns = np.array([n for n in itertools.product(rng, repeat=d) if any(n)])
    vec = ns @ h.T
    tol = 1e-9 * np.abs(h).max()
    basis = np.zeros((d, d))
    for a in range(d):
        # lattice vectors in the span of e_0..e_a with a positive component a
        ok = np.all(np.abs(vec[:, a + 1 :]) < tol, axis=1) & (vec[:, a] > tol)
        if not ok.any():
            raise ValueError(
                f"cell: no lattice vector of {h.tolist()} spans axis {a} within index "
                f"{max_index}; give the grid box explicitly"
            )
        k = np.flatnonzero(ok)[np.argmin(vec[ok, a])]
        basis[:, a] = vec[k]
        basis[a + 1 :, a] = 0.0
    # reduce the tilts into [0, 1) of the diagonal (the lattice does not change)
    for b in range(1, d):
        for a in range(b - 1, -1, -1):
            basis[:, b] -= np.floor(basis[a, b] / basis[a, a]) * basis[:, a]
    if abs(abs(np.linalg.det(basis)) - abs(np.linalg.det(h))) > 1e-9 * abs(np.linalg.det(h)):
        raise ValueError(f"cell: could not find a triangular basis of {h.tolist()}")
    return basis


class TrajectoryBuilder:
    """Build a contract-1 dataset in memory, frame by frame.

    Parameters
    ----------
    radius, mass : array (N,)
        Particle radii (m) and masses (kg); both must be positive.
    inertia : array (N,), optional
        Moments of inertia (kg m2); default solid spheres (3D, 2/5 m r^2) or disks (2D, 1/2 m r^2).
    dim : int
        2 or 3.
    cell : array (d, d)
        Cell matrix (m), columns are cell vectors; the cell is ``[0, cell]``. It may change per
        frame (``add_frame(cell=...)``).
    periodic : sequence of bool (d,)
        Periodicity per cell vector.
    wall_normal : array (W, d), optional
        Unit normals of planar walls (pointing into the domain).
    species : array (N,) of int, optional
    origin : array (d,), optional
        Origin of the cell (m), default 0; the cell is ``origin + cell [0, 1)^d``.
    attrs : dict, optional
        Extra provenance attributes (``input`` is stored as JSON, ``seed`` as given).

    Examples
    --------
    >>> b = TrajectoryBuilder([0.5, 0.5], [1.0, 1.0], dim=2, cell=np.eye(2) * 4, periodic=[1, 1])
    >>> b.add_frame(0.0, [[1.0, 1.0], [2.0, 1.0]], contact_i=[0], contact_j=[1],
    ...             contact_force=[[-1.0, 0.0]])
    >>> ds = b.to_dataset()
    """

    def __init__(
        self,
        radius,
        mass,
        inertia=None,
        *,
        dim: int,
        cell,
        periodic,
        wall_normal=None,
        species=None,
        origin=None,
        attrs: dict | None = None,
    ):
        if dim not in (2, 3):
            raise TrajectoryError(f"dim: must be 2 or 3, got {dim!r}")
        self.dim = dim
        self.radius = np.asarray(radius, dtype=float).ravel()
        n = self.radius.size
        self.mass = _as(mass, (n,), "mass")
        if np.any(self.radius <= 0):
            raise TrajectoryError(f"radius: must be positive, got min {self.radius.min()!r}")
        if np.any(self.mass <= 0):
            raise TrajectoryError(f"mass: must be positive, got min {self.mass.min()!r}")
        if inertia is None:
            inertia = (0.4 if dim == 3 else 0.5) * self.mass * self.radius**2
        self.inertia = _as(inertia, (n,), "inertia")
        self.cell = _as(cell, (dim, dim), "cell")
        if abs(np.linalg.det(self.cell)) <= 0:
            raise TrajectoryError("cell: singular cell matrix")
        self.periodic = _as(periodic, (dim,), "periodic", dtype=bool)
        self.wall_normal = (
            np.zeros((0, dim))
            if wall_normal is None
            else np.atleast_2d(np.asarray(wall_normal, float))
        )
        if self.wall_normal.shape[1:] != (dim,):
            raise TrajectoryError(
                f"wall_normal: expected shape (W, {dim}), got {self.wall_normal.shape}"
            )
        norms = np.linalg.norm(self.wall_normal, axis=1)
        if np.any(np.abs(norms - 1) > 1e-9):
            raise TrajectoryError("wall_normal: normals must be unit vectors")
        self.species = None if species is None else _as(species, (n,), "species", dtype=np.int64)
        self.origin = np.zeros(dim) if origin is None else _as(origin, (dim,), "origin")
        self.attrs = dict(attrs or {})
        self.frames: list[Frame] = []

    @property
    def n_walls(self) -> int:
        return self.wall_normal.shape[0]

    def add_frame(
        self,
        time: float,
        position,
        velocity=None,
        angular_velocity=None,
        *,
        contact_i=(),
        contact_j=(),
        contact_force=None,
        contact_branch=None,
        contact_overlap=None,
        cell=None,
        cell_velocity_gradient=None,
        wall_position=None,
        wall_force=None,
        **history,
    ) -> Frame:
        """Append one frame; returns it as a :class:`Frame`.

        Velocities are the full (lab-frame) ones; ``cell_velocity_gradient`` is the imposed
        velocity gradient L of a deforming cell (``dH/dt = L H``, 1/s; default 0), which sets
        the velocity of periodic images (``v + L H n``). Missing velocities are zero. A missing
        ``contact_branch`` is computed from the
        positions (minimum image; for walls twice the distance to the wall plane along
        ``-normal``). A missing ``contact_overlap`` is ``r_i + r_j - |l|`` (walls
        ``r_i - |l|/2``). History arrays are passed by their contract names.
        """
        d, n, w = self.dim, self.radius.size, self.n_walls
        nrot = 1 if d == 2 else 3
        pos = _as(position, (n, d), "position")
        vel = np.zeros((n, d)) if velocity is None else _as(velocity, (n, d), "velocity")
        if angular_velocity is None:
            omega = np.zeros((n, nrot))
        else:
            omega = _as(np.reshape(angular_velocity, (n, nrot)), (n, nrot), "angular_velocity")
        cell = self.cell if cell is None else _as(cell, (d, d), "cell")
        if abs(np.linalg.det(cell)) <= 0:
            raise TrajectoryError("cell: singular cell matrix")
        grad = (
            np.zeros((d, d))
            if cell_velocity_gradient is None
            else _as(cell_velocity_gradient, (d, d), "cell_velocity_gradient")
        )
        ci = np.asarray(contact_i, dtype=np.int64).ravel()
        cj = np.asarray(contact_j, dtype=np.int64).ravel()
        c = ci.size
        if cj.size != c:
            raise TrajectoryError(f"contact_j: expected {c} entries like contact_i, got {cj.size}")
        if c and (ci.min() < 0 or ci.max() >= n):
            raise TrajectoryError("contact_i: indices must be in [0, N)")
        if c and (cj.max() >= n or cj.min() < -w):
            raise TrajectoryError(f"contact_j: indices must be in [-{w}, {n}) (walls are -1-k)")
        force = (
            np.zeros((c, d))
            if contact_force is None
            else _as(contact_force, (c, d), "contact_force")
        )
        wall_pos = (
            np.zeros((w, d))
            if wall_position is None
            else _as(np.reshape(wall_position, (w, -1)), (w, d), "wall_position")
        )
        if contact_branch is None:
            branch = np.zeros((c, d))
            pair = cj >= 0
            branch[pair] = minimum_image(pos[cj[pair]] - pos[ci[pair]], cell, self.periodic)
            wk = -1 - cj[~pair]
            if wk.size:
                nrm = self.wall_normal[wk]
                dist = np.einsum("ij,ij->i", pos[ci[~pair]] - wall_pos[wk], nrm)
                branch[~pair] = -2.0 * dist[:, None] * nrm
        else:
            branch = _as(contact_branch, (c, d), "contact_branch")
        if contact_overlap is None:
            lnorm = np.linalg.norm(branch, axis=1)
            rj = np.where(cj >= 0, self.radius[np.maximum(cj, 0)], 0.0)
            overlap = np.where(cj >= 0, self.radius[ci] + rj - lnorm, self.radius[ci] - 0.5 * lnorm)
        else:
            overlap = _as(contact_overlap, (c,), "contact_overlap")
        hist = {}
        for name, arr in history.items():
            if name not in HISTORY_VARIABLES:
                raise TrajectoryError(
                    f"{name}: not a contract-1 history variable {HISTORY_VARIABLES}"
                )
            shape = (c, d) if TRAJECTORY[name].dims == ("contact", "spatial") else (c,)
            hist[name] = _as(arr, shape, name)
        if self.frames and set(hist) != set(self.frames[0].history):
            raise TrajectoryError("history: every frame must carry the same history variables")
        frame = Frame(
            time=float(time),
            position=pos,
            velocity=vel,
            angular_velocity=omega,
            radius=self.radius,
            mass=self.mass,
            inertia=self.inertia,
            cell=cell,
            periodic=self.periodic,
            contact_i=ci,
            contact_j=cj,
            contact_force=force,
            contact_branch=branch,
            contact_overlap=overlap,
            wall_normal=self.wall_normal,
            wall_position=wall_pos,
            wall_force=np.zeros((w, d))
            if wall_force is None
            else _as(wall_force, (w, d), "wall_force"),
            history=hist,
            origin=self.origin,
            cell_velocity_gradient=grad,
        )
        self.frames.append(frame)
        return frame

    def to_dataset(self) -> xr.Dataset:
        """The trajectory as a contract-1 :class:`xarray.Dataset` (with units and long names)."""
        if not self.frames:
            raise TrajectoryError("frame: the trajectory has no frames")
        fr = self.frames
        d = self.dim
        axes = ["x", "y", "z"][:d]
        data = {
            "time": np.array([f.time for f in fr]),
            "radius": self.radius,
            "mass": self.mass,
            "inertia": self.inertia,
            "position": np.stack([f.position for f in fr]),
            "velocity": np.stack([f.velocity for f in fr]),
            "angular_velocity": np.stack([f.angular_velocity for f in fr]),
            "cell": np.stack([f.cell for f in fr]),
            "cell_origin": self.origin,
            "velocity_gradient": np.stack([f.cell_velocity_gradient for f in fr]),
            "periodic": self.periodic.astype(np.int8),
            "contact_count": np.array([f.n_contacts for f in fr], dtype=np.int64),
            "contact_i": np.concatenate([f.contact_i for f in fr]),
            "contact_j": np.concatenate([f.contact_j for f in fr]),
            "contact_force": np.concatenate([f.contact_force for f in fr]).reshape(-1, d),
            "contact_branch": np.concatenate([f.contact_branch for f in fr]).reshape(-1, d),
            "contact_overlap": np.concatenate([f.contact_overlap for f in fr]),
            "wall_normal": self.wall_normal,
            "wall_position": np.stack([f.wall_position for f in fr]),
            "wall_force": np.stack([f.wall_force for f in fr]),
        }
        if self.species is not None:
            data["species"] = self.species
        for name in fr[0].history:
            arr = np.concatenate([f.history[name] for f in fr])
            data[name] = arr.reshape(-1, d) if TRAJECTORY[name].dims[-1] == "spatial" else arr
        variables = {}
        for name, arr in data.items():
            spec = TRAJECTORY[name]
            variables[name] = xr.Variable(spec.dims_for(d), arr, spec.attrs(d))
        variables["contact_count"].attrs["sample_dimension"] = "contact"
        ds = xr.Dataset(variables)
        ds = ds.set_coords("time")
        ds = ds.assign_coords(spatial=("spatial", axes), i=("i", axes), j=("j", axes))
        ds.attrs.update(
            {
                "Conventions": "CF-1.10",
                "title": "micromacro trajectory (contract 1)",
                "dimension": d,
                "package_version": __version__,
                "stress_sign": "forces: on i from j; branch: centre i -> centre j",
            }
        )
        for key, value in self.attrs.items():
            ds.attrs[key] = value if isinstance(value, (str, int, float)) else json.dumps(value)
        validate_trajectory(ds)
        return ds


def validate_trajectory(ds: xr.Dataset) -> None:
    """Check that ``ds`` follows contract 1; raise :class:`TrajectoryError` naming the problem.

    :func:`contracts.validate` against :data:`contracts.TRAJECTORY`: presence of the required
    variables, dims, ``long_name``, the ``units`` value of every variable for the file's
    dimension (a unit of another dimension, e.g. ``Pa`` on a 2D stress, or a prefixed unit
    such as ``kPa`` is refused, naming the unit found and the one expected), the ragged-array
    bookkeeping (``sum(contact_count) == len(contact)`` and ``sample_dimension``), index
    ranges and shapes. Reads only small variables (counts and indices).
    """
    try:
        validate(ds, TRAJECTORY)
    except TrajectoryError:
        raise
    except ContractError as e:
        raise TrajectoryError(str(e)) from None


def _offsets(ds: xr.Dataset) -> np.ndarray:
    counts = np.asarray(ds["contact_count"].values, dtype=np.int64)
    return np.concatenate([[0], np.cumsum(counts)])


def get_frame(ds: xr.Dataset, k: int, *, offsets: np.ndarray | None = None) -> Frame:
    """Frame ``k`` of a contract-1 dataset as a :class:`Frame` (loads only that frame)."""
    nf = ds.sizes["frame"]
    if not -nf <= k < nf:
        raise IndexError(f"frame: index {k} out of range for {nf} frames")
    k = k % nf
    off = _offsets(ds) if offsets is None else offsets
    sl = slice(int(off[k]), int(off[k + 1]))
    d = ds.sizes["spatial"]
    n = ds.sizes["particle"]
    w = ds.sizes.get("wall", 0)

    def contact(name, shape_tail=()):
        if name in ds:
            return np.asarray(ds[name][sl].values)
        return np.zeros((sl.stop - sl.start, *shape_tail))

    radius = np.asarray(ds["radius"].values, float)
    mass = np.asarray(ds["mass"].values, float)
    if "inertia" in ds:
        inertia = np.asarray(ds["inertia"].values, float)
    else:
        inertia = (0.4 if d == 3 else 0.5) * mass * radius**2
    nrot = 1 if d == 2 else 3
    omega = (
        np.asarray(ds["angular_velocity"][k].values, float)
        if "angular_velocity" in ds
        else np.zeros((n, nrot))
    )
    wall_position = (
        np.asarray(ds["wall_position"][k].values) if "wall_position" in ds else np.zeros((w, d))
    )
    origin = np.asarray(ds["cell_origin"].values, float) if "cell_origin" in ds else np.zeros(d)
    grad = (
        np.asarray(ds["velocity_gradient"][k].values, float)
        if "velocity_gradient" in ds and ds["velocity_gradient"].dims == ("frame", "i", "j")
        else np.zeros((d, d))
    )
    position = np.asarray(ds["position"][k].values, float)
    velocity = np.asarray(ds["velocity"][k].values, float)
    if is_peculiar(ds):
        velocity = velocity + (position - origin) @ grad.T
    return Frame(
        time=float(ds["time"][k].values),
        position=position,
        velocity=velocity,
        angular_velocity=omega,
        radius=radius,
        mass=mass,
        inertia=inertia,
        cell=np.asarray(ds["cell"][k].values, float),
        periodic=np.asarray(ds["periodic"].values).astype(bool),
        contact_i=np.asarray(ds["contact_i"][sl].values, dtype=np.int64),
        contact_j=np.asarray(ds["contact_j"][sl].values, dtype=np.int64),
        contact_force=np.asarray(ds["contact_force"][sl].values, float),
        contact_branch=np.asarray(ds["contact_branch"][sl].values, float),
        contact_overlap=contact("contact_overlap"),
        wall_normal=np.asarray(ds["wall_normal"].values, float)
        if "wall_normal" in ds
        else np.zeros((0, d)),
        wall_position=wall_position,
        wall_force=np.asarray(ds["wall_force"][k].values, float)
        if "wall_force" in ds
        else np.zeros((w, d)),
        history={name: np.asarray(ds[name][sl].values) for name in HISTORY_VARIABLES if name in ds},
        origin=origin,
        cell_velocity_gradient=grad,
    )


def is_peculiar(ds: xr.Dataset) -> bool:
    """True if the file's ``velocity`` is peculiar (relative to the cell's affine flow).

    Marked by ``velocity:reference = "peculiar"`` or, as our DEM writes it, by "peculiar" in
    the variable's ``long_name``. :func:`get_frame` then adds ``L (x - o)``.
    """
    attrs = ds["velocity"].attrs
    return attrs.get("reference") == "peculiar" or "peculiar" in str(attrs.get("long_name", ""))


def iter_frames(ds: xr.Dataset, frames=None) -> Iterator[Frame]:
    """Yield :class:`Frame` objects one at a time (``frames``: a slice or indices; default all).

    With a dataset opened lazily from disk (:func:`read_trajectory`), only one frame is in
    memory at a time.
    """
    off = _offsets(ds)
    idx = range(ds.sizes["frame"])
    if isinstance(frames, slice):
        idx = idx[frames]
    elif frames is not None:
        idx = [int(k) for k in np.atleast_1d(frames)]
    for k in idx:
        yield get_frame(ds, k, offsets=off)


def write_trajectory(ds: xr.Dataset, path: str | os.PathLike) -> Path:
    """Validate and write a contract-1 dataset to netCDF4 atomically (temp file + rename).

    ``frame`` is written as the unlimited dimension.
    """
    validate_trajectory(ds)
    path = Path(path)
    encoding = {
        name: {"_FillValue": None} for name, var in ds.variables.items() if var.dtype.kind in "fiu"
    }
    return write_atomic(
        path,
        lambda tmp: ds.to_netcdf(
            tmp, format="NETCDF4", unlimited_dims=["frame"], encoding=encoding
        ),
    )


def read_trajectory(path: str | os.PathLike, *, chunks=None) -> xr.Dataset:
    """Open a contract-1 file lazily (nothing but the small bookkeeping is loaded) and validate it.

    Parameters
    ----------
    path : path
        netCDF file.
    chunks : optional
        Passed to :func:`xarray.open_dataset` (e.g. ``{"frame": 1}`` for Dask arrays).

    Raises
    ------
    NetCDFFileError
        The file is missing, empty, text, truncated or corrupted (:func:`check_netcdf`).
    TrajectoryError
        It is a time series, or does not follow contract 1 (:func:`validate_trajectory`).
    """
    ds = open_netcdf(path, what="trajectory", chunks=chunks)
    try:
        check_kind(ds, path, needs="trajectory")
        try:
            validate_trajectory(ds)
        except TrajectoryError as e:  # named by its file (check_kind's errors name it)
            raise TrajectoryError(f"trajectory {str(path)!r}: {e}") from None
    except TrajectoryError:
        ds.close()
        raise
    except (OSError, RuntimeError) as e:  # the netCDF library's HDF errors on reading
        ds.close()
        raise NetCDFFileError(
            f"trajectory {str(path)!r}: corrupted: reading its bookkeeping failed ({e})"
        ) from None
    return ds
