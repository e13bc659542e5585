"""LAMMPS / LIGGGHTS text dumps <-> contract 1.

Reading
-------
:func:`read_lammps_dump` takes an atom dump (``dump custom`` with at least ``id x y z``
and ``radius`` or ``diameter``, plus ``mass``, ``vx vy vz``, ``omegax omegay omegaz``,
``type`` where present) and optionally a local dump of contacts (``dump local``; e.g.
``compute property/local patom1 patom2`` with ``compute pair/local fx fy fz`` or
``compute pair/local dist force`` in LAMMPS, or ``compute pair/gran/local`` in LIGGGHTS).
Local columns are mapped to our names by ``local_columns`` (our name -> dump column):

* ``"i"``, ``"j"``: the atom ids of the pair (``patom1 patom2``);
* the force on atom ``i`` from ``j`` (N), either as a vector ``"fx", "fy"[, "fz"]`` (as
  LAMMPS's ``pair/local fx fy fz`` are), or as the scalar pair force ``"force"``
  (``pair/local force``: positive repulsive), which becomes the vector
  ``-force * l / |l|`` with ``l`` the branch i -> j;
* optionally ``"ftx", "fty"[, "ftz"]``: a tangential force on ``i`` from ``j`` added to
  either of those (for LAMMPS's granular pair styles ``pair/local fx fy fz`` and ``force``
  are the **normal** force only; their shear force is ``pair/local p1 p2 p3``, so a
  frictional packing needs ``"ftx": "c_pl[..]"`` ... for its full stress);
* optionally ``"bx", "by"[, "bz"]`` (branch i -> j, m; else the minimum image of the
  positions in the atom dump at the same timestep), ``"dist"`` (the centre distance, m,
  ``pair/local dist``: checked against ``|l|`` to catch a wrong frame or image) and
  ``"overlap"``.

IDs are mapped to particle indices (sorted by id). Frames of the two files are matched by
timestep. Time is ``ITEM: TIME`` when present (``dump_modify time yes``), else
``timestep * dt``.

A malformed file raises :class:`DumpFormatError` naming the file and line.

Writing
-------
:func:`write_lammps_dump` writes a contract-1 dataset as an atom dump (with ``ITEM: TIME``
and an extra ``inertia`` column) and a local dump with columns
``i j fx fy fz bx by bz overlap`` (atom ids; wall contacts keep their negative ``j``).
Walls are written to the local dump as a micromacro extension block
``ITEM: WALLS n`` (normal, point and force per wall) that LAMMPS itself never writes.
Numbers are written with 17 significant digits, so a round trip is exact.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import xarray as xr

from contracts.atomic import atomic_output
from micromacro.trajectory import (
    TrajectoryBuilder,
    TrajectoryError,
    get_frame,
    minimum_image,
    triangular_basis,
)

DEFAULT_LOCAL = {
    "i": "i",
    "j": "j",
    "fx": "fx",
    "fy": "fy",
    "fz": "fz",
    "bx": "bx",
    "by": "by",
    "bz": "bz",
    "overlap": "overlap",
    "force": "force",
    "dist": "dist",
    "ftx": "ftx",
    "fty": "fty",
    "ftz": "ftz",
}


class DumpFormatError(ValueError):
    """A dump file is malformed; the message names the file and the line."""


class _Lines:
    def __init__(self, path):
        self.path = Path(path)
        self.fh = open(self.path)  # noqa: SIM115
        self.lineno = 0

    def next(self, expect: str | None = None) -> str | None:
        line = self.fh.readline()
        if not line:
            if expect:
                self.fail(f"unexpected end of file, expected {expect!r}")
            return None
        self.lineno += 1
        return line.rstrip("\n")

    def fail(self, msg: str):
        raise DumpFormatError(f"{self.path}:{self.lineno}: {msg}")

    def numbers(self, ncol: int, what: str) -> np.ndarray:
        line = self.next(what)
        parts = line.split()
        if len(parts) != ncol:
            self.fail(f"{what}: expected {ncol} columns, got {len(parts)}: {line!r}")
        try:
            values = np.array([float(p) for p in parts])
        except ValueError:
            self.fail(f"{what}: not a number in {line!r}")
        if not np.all(np.isfinite(values)):
            self.fail(f"{what}: not a finite number in {line!r}")
        return values

    def close(self):
        self.fh.close()


def _read_blocks(path, count_item: str):
    """Yield dicts (time, step, box, periodic, columns, data, walls) per frame of a dump."""
    src = _Lines(path)
    try:
        line = src.next()
        while line is not None:
            if not line.strip():
                line = src.next()
                continue
            frame = {"time": None, "walls": None}
            if line.strip() == "ITEM: TIME":
                frame["time"] = float(src.numbers(1, "time")[0])
                line = src.next("ITEM: TIMESTEP")
            if not line.startswith("ITEM: TIMESTEP"):
                src.fail(f"expected 'ITEM: TIMESTEP', got {line!r}")
            frame["step"] = int(src.numbers(1, "timestep")[0])
            line = src.next(f"ITEM: {count_item}")
            if not line.startswith(f"ITEM: {count_item}"):
                src.fail(f"expected 'ITEM: {count_item}', got {line!r}")
            n = src.numbers(1, count_item.lower())[0]
            if n != int(n) or n < 0:
                src.fail(f"{count_item.lower()}: not a non-negative integer")
            n = int(n)
            line = src.next("ITEM: BOX BOUNDS")
            if not line.startswith("ITEM: BOX BOUNDS"):
                src.fail(f"expected 'ITEM: BOX BOUNDS', got {line!r}")
            flags = line.split()[3:]
            tilt = len(flags) >= 3 and flags[0] == "xy"
            if tilt:
                flags = flags[3:]
            if len(flags) != 3:
                src.fail(f"box bounds: expected three boundary flags, got {flags}")
            rows = [src.numbers(3 if tilt else 2, "box bounds") for _ in range(3)]
            frame["periodic"] = [f == "pp" for f in flags]
            frame["box"] = _cell_from_bounds(rows, tilt)
            line = src.next("ITEM: ATOMS/ENTRIES")
            if line.startswith("ITEM: WALLS"):
                tok = line.split()
                if len(tok) != 3 or not tok[2].isdigit():
                    src.fail(f"expected 'ITEM: WALLS n' with a count n >= 0, got {line!r}")
                nw = int(tok[2])
                frame["walls"] = np.array([src.numbers(9, "wall") for _ in range(nw)]).reshape(
                    nw, 9
                )
                line = src.next("ITEM: ENTRIES")
            head = "ITEM: ATOMS" if count_item == "NUMBER OF ATOMS" else "ITEM: ENTRIES"
            if not line.startswith(head):
                src.fail(f"expected {head!r}, got {line!r}")
            cols = line.split()[2:]
            if len(set(cols)) != len(cols):
                src.fail(f"duplicate column names in {cols}")
            data = np.empty((n, len(cols)))
            for k in range(n):
                data[k] = src.numbers(len(cols), "data row")
            frame["columns"] = {name: data[:, k] for k, name in enumerate(cols)}
            yield frame
            line = src.next()
    finally:
        src.close()


def _cell_from_bounds(rows, tilt):
    """LAMMPS box bounds -> (origin (3,), cell matrix (3,3) with columns a, b, c)."""
    if not tilt:
        lo = np.array([r[0] for r in rows])
        hi = np.array([r[1] for r in rows])
        return lo, np.diag(hi - lo)
    xy, xz, yz = rows[0][2], rows[1][2], rows[2][2]
    xlo = rows[0][0] - min(0.0, xy, xz, xy + xz)
    xhi = rows[0][1] - max(0.0, xy, xz, xy + xz)
    ylo = rows[1][0] - min(0.0, yz)
    yhi = rows[1][1] - max(0.0, yz)
    zlo, zhi = rows[2][0], rows[2][1]
    cell = np.array([[xhi - xlo, xy, xz], [0.0, yhi - ylo, yz], [0.0, 0.0, zhi - zlo]])
    return np.array([xlo, ylo, zlo]), cell


def _col(frame, names, path, required=True):
    for name in names:
        if name in frame["columns"]:
            return frame["columns"][name]
    if required:
        raise DumpFormatError(
            f"{path}: timestep {frame['step']}: missing column, need one of {list(names)}; "
            f"have {list(frame['columns'])}"
        )
    return None


def read_lammps_dump(
    atoms: str | os.PathLike,
    local: str | os.PathLike | None = None,
    *,
    dim: int = 3,
    dt: float | None = None,
    local_columns: dict | None = None,
    density: float | None = None,
    velocity_gradient=None,
) -> xr.Dataset:
    """Read LAMMPS/LIGGGHTS text dumps into a contract-1 dataset.

    Parameters
    ----------
    atoms : path
        Atom dump (``dump custom``).
    local : path, optional
        Local dump of contacts.
    dim : int
        2 (disks: z columns dropped, ``omegaz`` kept) or 3.
    dt : float, optional
        Time step (s), used when the dump has no ``ITEM: TIME``.
    local_columns : dict, optional
        Our names -> dump column names (see the module docstring).
    density : float, optional
        Material density (kg/m3) when the dump has no ``mass`` column.
    velocity_gradient : array (d, d) or (frames, d, d), optional
        The imposed velocity gradient L of a deforming box (1/s; ``dH/dt = L H``, e.g. the
        ``erate`` of ``fix deform``), which a dump does not record. It sets the velocity of
        periodic images (``v + L H n``), so give it for a sheared box: without it the
        fields within a kernel width of a sheared boundary see images with unshifted
        velocities. Default 0. The velocities in the dump are taken as full velocities
        (``fix deform ... remap v``).

    Returns
    -------
    xarray.Dataset
        Contract 1 (validated). The box origin of the first frame is the cell origin; should
        a later frame's box move (``fix deform`` changing ``xlo`` ...), its positions are
        shifted by the difference, so that every frame's cell starts at that origin.
    """
    if dim not in (2, 3):
        raise ValueError(f"dim: must be 2 or 3, got {dim!r}")
    try:
        return _read(atoms, local, dim, dt, local_columns, density, velocity_gradient)
    except TrajectoryError as e:  # what the dumps hold is not a valid trajectory
        files = str(atoms) if local is None else f"{atoms} + {local}"
        raise DumpFormatError(f"{files}: {e}") from e


def _read(atoms, local, dim, dt, local_columns, density, velocity_gradient) -> xr.Dataset:
    frames = list(_read_blocks(atoms, "NUMBER OF ATOMS"))
    if not frames:
        raise DumpFormatError(f"{atoms}: no frames")
    grads = np.zeros((len(frames), dim, dim))
    if velocity_gradient is not None:
        g = np.asarray(velocity_gradient, float)
        if g.shape not in ((dim, dim), (len(frames), dim, dim)) or not np.all(np.isfinite(g)):
            raise ValueError(
                f"velocity_gradient: expected finite ({dim}, {dim}) or ({len(frames)}, {dim}, "
                f"{dim}) values, got shape {g.shape}"
            )
        grads[:] = g
    cmap = dict(DEFAULT_LOCAL, **(local_columns or {}))
    contacts = {}
    if local is not None:
        for fr in _read_blocks(local, "NUMBER OF ENTRIES"):
            contacts[fr["step"]] = fr
    first = frames[0]
    ids = _col(first, ["id"], atoms).astype(np.int64)
    order = np.argsort(ids)
    ids_sorted = ids[order]
    radius = _col(first, ["radius"], atoms, required=False)
    if radius is None:
        radius = 0.5 * _col(first, ["diameter"], atoms)
    radius = radius[order]
    mass = _col(first, ["mass"], atoms, required=False)
    if mass is None:
        if density is None:
            raise DumpFormatError(f"{atoms}: no 'mass' column; pass density=")
        vol = np.pi * radius**2 if dim == 2 else 4.0 / 3.0 * np.pi * radius**3
        mass = density * vol
    else:
        mass = mass[order]
    inertia = _col(first, ["inertia"], atoms, required=False)
    inertia = None if inertia is None else inertia[order]
    species = _col(first, ["type"], atoms, required=False)
    axes = "xyz"[:dim]
    origin, cell3 = first["box"]
    walls0 = contacts[first["step"]]["walls"] if first["step"] in contacts else None
    b = TrajectoryBuilder(
        radius,
        mass,
        inertia,
        dim=dim,
        cell=cell3[:dim, :dim],
        periodic=first["periodic"][:dim],
        origin=origin[:dim],
        wall_normal=None if walls0 is None else walls0[:, 0:dim],
        species=None if species is None else species[order].astype(np.int64),
        attrs={
            "source": "LAMMPS/LIGGGHTS text dump",
            "input": json.dumps(
                {
                    "atoms": Path(atoms).name,
                    "local": None if local is None else Path(local).name,
                    "dim": dim,
                    "dt": dt,
                    "local_columns": local_columns,
                }
            ),
        },
    )
    for kf, fr in enumerate(frames):
        fid = _col(fr, ["id"], atoms).astype(np.int64)
        o = np.argsort(fid)
        if not np.array_equal(fid[o], ids_sorted):
            raise DumpFormatError(f"{atoms}: timestep {fr['step']}: atom ids differ from frame 0")
        org, cell3 = fr["box"]
        org = org - origin  # a moved box: shift to the first frame's origin
        pos = np.stack([_col(fr, [a], atoms)[o] - org[k] for k, a in enumerate(axes)], 1)
        vel = np.stack(
            [
                (
                    c[o]
                    if (c := _col(fr, ["v" + a], atoms, required=False)) is not None
                    else np.zeros(len(o))
                )
                for a in axes
            ],
            1,
        )
        rot_axes = ["z"] if dim == 2 else ["x", "y", "z"]
        omega = np.stack(
            [
                (
                    c[o]
                    if (c := _col(fr, ["omega" + a], atoms, required=False)) is not None
                    else np.zeros(len(o))
                )
                for a in rot_axes
            ],
            1,
        )
        time = fr["time"] if fr["time"] is not None else fr["step"] * (1.0 if dt is None else dt)
        kw = {}
        cfr = contacts.get(fr["step"])
        if cfr is not None and cfr["walls"] is not None:
            kw["wall_position"] = cfr["walls"][:, 3 : 3 + dim] - org[:dim]
            kw["wall_force"] = cfr["walls"][:, 6 : 6 + dim]
        if local is not None and cfr is None:
            raise DumpFormatError(f"{local}: no contacts for timestep {fr['step']}")
        if cfr is not None and len(next(iter(cfr["columns"].values()), [])):
            cols = cfr["columns"]

            def get(key, required=True, _cols=cols, _fr=cfr):
                name = cmap[key]
                if name in _cols:
                    return _cols[name]
                if required:
                    raise DumpFormatError(
                        f"{local}: timestep {_fr['step']}: missing column {name!r} (for {key}); "
                        f"have {list(_cols)}; map it with local_columns"
                    )
                return None

            ii, jj = get("i").astype(np.int64), get("j").astype(np.int64)
            ci = np.searchsorted(ids_sorted, ii)
            bad = (ci >= len(ids_sorted)) | (ids_sorted[np.minimum(ci, len(ids_sorted) - 1)] != ii)
            if bad.any():
                raise DumpFormatError(
                    f"{local}: timestep {cfr['step']}: unknown atom id {ii[bad][0]}"
                )
            cj = np.where(jj < 0, jj, np.searchsorted(ids_sorted, np.maximum(jj, 0)))
            pair = jj >= 0
            if pair.any() and np.any(
                ids_sorted[np.minimum(cj[pair], len(ids_sorted) - 1)] != jj[pair]
            ):
                raise DumpFormatError(
                    f"{local}: timestep {cfr['step']}: unknown atom id in column j"
                )
            fcols = [get("f" + a, required=False) for a in axes]
            scalar = get("force", required=False)
            if any(c is None for c in fcols) and scalar is None:
                want = ", ".join(repr(cmap["f" + a]) for a in axes)
                raise DumpFormatError(
                    f"{local}: timestep {cfr['step']}: no force columns: need the force "
                    f"vector on atom i from j ({want}: map fx, fy[, fz] to e.g. the columns "
                    f"of 'compute pair/local fx fy fz') or the scalar pair force "
                    f"({cmap['force']!r}: map force to the column of 'compute pair/local "
                    f"force', positive repulsive) with local_columns; have {list(cols)}"
                )
            bcols = [get("b" + a, required=False) for a in axes]
            branch = None if any(c is None for c in bcols) else np.stack(bcols, 1)
            if branch is None and np.any(~pair):
                raise DumpFormatError(f"{local}: wall contacts need branch columns bx, by[, bz]")
            if branch is None:
                branch = minimum_image(
                    pos[cj] - pos[ci], cell3[:dim, :dim], np.array(fr["periodic"][:dim])
                )
            lnorm = np.linalg.norm(branch, axis=1)
            dist = get("dist", required=False)
            if dist is not None:
                off = np.abs(lnorm - dist) > 1e-4 * np.maximum(dist, 1e-300)
                if np.any(off[pair]):
                    q = int(np.flatnonzero(off & pair)[0])
                    raise DumpFormatError(
                        f"{local}: timestep {cfr['step']}: contact {ii[q]}-{jj[q]}: "
                        f"column {cmap['dist']!r} = {dist[q]!r} but the branch from the "
                        f"positions has length {lnorm[q]!r} (atom dump of another timestep, "
                        f"or a 2D dump read with dim=3?)"
                    )
            if all(c is not None for c in fcols):
                force = np.stack(fcols, 1)
            else:
                if np.any(lnorm <= 0):
                    raise DumpFormatError(
                        f"{local}: timestep {cfr['step']}: a contact with zero branch has "
                        f"no direction for the scalar force {cmap['force']!r}"
                    )
                force = -scalar[:, None] * branch / lnorm[:, None]
            tcols = [get("ft" + a, required=False) for a in axes]
            if any(c is not None for c in tcols):
                if any(c is None for c in tcols):
                    raise DumpFormatError(
                        f"{local}: timestep {cfr['step']}: tangential force needs all of "
                        f"{[cmap['ft' + a] for a in axes]}; have {list(cols)}"
                    )
                force = force + np.stack(tcols, 1)
            kw.update(
                contact_i=ci,
                contact_j=cj,
                contact_force=force,
                contact_branch=branch,
                contact_overlap=get("overlap", required=False),
            )
        b.add_frame(
            time, pos, vel, omega, cell=cell3[:dim, :dim], cell_velocity_gradient=grads[kf], **kw
        )
    return b.to_dataset()


def _box_item(cell, origin, flags, periodic) -> str:
    """ITEM: BOX BOUNDS of a cell (orthorhombic, or triclinic with the bounding-box bounds).

    A cell in another basis of its lattice is written in its upper-triangular basis (LAMMPS
    boxes have a along x and b in the xy plane)."""
    d = cell.shape[0]
    cell = triangular_basis(cell, periodic)
    h = np.zeros((3, 3))
    h[:d, :d] = cell
    o = np.zeros(3)
    o[:d] = origin
    if d == 2:
        h[2, 2], o[2] = 1.0, -0.5
    lo, hi = o, o + np.diag(h)
    xy, xz, yz = h[0, 1], h[0, 2], h[1, 2]
    if xy == 0 and xz == 0 and yz == 0:
        bounds = [f"{float(lo[a])!r} {float(hi[a])!r}" for a in range(3)]
        return f"ITEM: BOX BOUNDS {flags}\n" + "\n".join(bounds) + "\n"
    bx = (lo[0] + min(0.0, xy, xz, xy + xz), hi[0] + max(0.0, xy, xz, xy + xz))
    by = (lo[1] + min(0.0, yz), hi[1] + max(0.0, yz))
    rows = [(*bx, xy), (*by, xz), (lo[2], hi[2], yz)]
    body = "\n".join(" ".join(repr(float(v)) for v in r) for r in rows)
    return f"ITEM: BOX BOUNDS xy xz yz {flags}\n{body}\n"


def _fmt(a) -> str:
    return " ".join(repr(float(v)) for v in a)


def write_lammps_dump(ds: xr.Dataset, atoms: str | os.PathLike, local: str | os.PathLike) -> None:
    """Write a contract-1 dataset as LAMMPS text dumps (atoms and contacts), exactly.

    Orthorhombic or sheared cells (the tilts xy, xz, yz of the upper-triangular basis of
    the cell's lattice are written as a triclinic box) with the cell origin as the box origin.
    In 2D the z columns are 0 and the z bounds ``-0.5 0.5``; read back with ``dim=2``. The
    cell velocity gradient is not part of a dump (see :func:`read_lammps_dump`). Both files
    are written atomically (:func:`contracts.atomic.atomic_output`).
    """
    d = ds.sizes["spatial"]
    nf = ds.sizes["frame"]
    offsets = np.concatenate([[0], np.cumsum(ds["contact_count"].values)])
    flags = " ".join("pp" if p else "ff" for p in ds["periodic"].values.astype(bool))
    if d == 2:
        flags += " pp"
    with (
        atomic_output(atoms) as tmp_atoms,
        atomic_output(local) as tmp_local,
        open(tmp_atoms, "w") as fa,
        open(tmp_local, "w") as fl,
    ):
        for k in range(nf):
            fr = get_frame(ds, k, offsets=offsets)
            box = _box_item(fr.cell, fr.origin, flags, fr.periodic)
            n = fr.n_particles
            pad = np.zeros((n, 3))
            pos, vel, om = pad.copy(), pad.copy(), pad.copy()
            pos[:, :d], vel[:, :d] = fr.position, fr.velocity
            if d == 2:
                om[:, 2] = fr.angular_velocity[:, 0]
            else:
                om[:] = fr.angular_velocity
            species = ds["species"].values if "species" in ds else np.ones(n, int)
            fa.write(f"ITEM: TIME\n{fr.time!r}\nITEM: TIMESTEP\n{k}\nITEM: NUMBER OF ATOMS\n{n}\n")
            fa.write(box)
            fa.write(
                "ITEM: ATOMS id type x y z vx vy vz omegax omegay omegaz radius mass inertia\n"
            )
            for p in range(n):
                fa.write(
                    f"{p + 1} {int(species[p])} {_fmt(pos[p])} {_fmt(vel[p])} {_fmt(om[p])} "
                    f"{float(fr.radius[p])!r} {float(fr.mass[p])!r} {float(fr.inertia[p])!r}\n"
                )
            c = fr.n_contacts
            fl.write(
                f"ITEM: TIME\n{fr.time!r}\nITEM: TIMESTEP\n{k}\nITEM: NUMBER OF ENTRIES\n{c}\n"
            )
            fl.write(box)
            w = fr.wall_normal.shape[0]
            if w:
                fl.write(f"ITEM: WALLS {w}\n")
                for q in range(w):
                    row = np.zeros(9)
                    row[0:d] = fr.wall_normal[q]
                    row[3 : 3 + d] = np.reshape(fr.wall_position[q], -1)[:d]
                    row[6 : 6 + d] = fr.wall_force[q]
                    fl.write(_fmt(row) + "\n")
            fl.write("ITEM: ENTRIES i j " + " ".join(f"f{a}" for a in "xyz"[:d]) + " ")
            fl.write(" ".join(f"b{a}" for a in "xyz"[:d]) + " overlap\n")
            for q in range(c):
                i, j = int(fr.contact_i[q]), int(fr.contact_j[q])
                jid = j + 1 if j >= 0 else j
                fl.write(
                    f"{i + 1} {jid} {_fmt(fr.contact_force[q])} {_fmt(fr.contact_branch[q])} "
                    f"{float(fr.contact_overlap[q])!r}\n"
                )
