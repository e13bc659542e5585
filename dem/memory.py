"""Memory of a DEM run, estimated from the engine's arrays before any is allocated.

:func:`engine_bytes` counts the arrays a :class:`dem.simulation.Simulation` of ``N`` particles
holds (float64 and int64, 8 bytes each; ``rot`` = 1 in 2D, 3 in 3D):

* per particle: ``radius, mass, inertia`` (3), ``s, v, f, f_prev, dv`` and the Verlet
  reference ``s_ref`` (6 d), ``w, tq`` (2 rot), ``fixed, ids, level`` (3), the two neighbour
  lists' row starts (2), the rebuild's cell index and cell order (2), and the scene's own
  ``position`` and ``radius`` (d + 1); with ``T > 1`` threads the per-thread force and torque
  buffers (T (d + rot));
* per neighbour-pair slot: the engine starts with ``6 N`` slots in 2D and ``14 N`` in 3D (a
  dense packing has about 2 and 6 contacts per particle, the Verlet skin adds candidates) and
  holds per slot the two lists' neighbour index (2), the two buffers' history (2 (2 d + 2):
  tangential and rolling springs, torsion spring, largest overlap) and the recorded force and
  overlap (d + 1).

* per wall-contact slot (``N/4`` per wall, at least one wall's): the same as a pair slot.

That is 216 B + 816 B + 34 B per disk (2D) and 304 B + 2464 B + 44 B per sphere (3D). Slots
never used are zero pages the system does not map, and a list that overflows grows by 1.5x
(old and new lists held together while the history is copied): measured peaks are 0.65-1.23
times the estimate (``benchmarks/bench_memory.py``, docs/cli.md). :func:`check_memory`
refuses a run whose estimate exceeds the memory available to the process (``MemAvailable``,
and a cgroup limit if one is set), before anything is allocated.
"""

from __future__ import annotations

import os
from pathlib import Path

#: bytes of the interpreter, numpy, Numba and a cached kernel (195 MiB measured by
#: benchmarks/bench_memory.py, 2D and 3D)
BASELINE_BYTES = 200 * 2**20


class InsufficientMemoryError(ValueError):
    """A run whose estimated memory exceeds what the machine has available (a user error)."""


def engine_bytes(n: int, dim: int, walls: int = 0, threads: int = 1) -> dict:
    """Bytes of a Simulation's arrays for ``n`` particles in ``dim`` dimensions (see the module).

    Returns ``{"particles": B, "pairs": B, "walls": B, "total": B}`` (without
    :data:`BASELINE_BYTES`).
    """
    n, d = int(n), int(dim)
    rot = 3 if d == 3 else 1
    per_particle = 3 + 6 * d + 2 * rot + 3 + 2 + 2 + (d + 1)
    if threads > 1:
        per_particle += threads * (d + rot)
    slots = max(16, (14 if d == 3 else 6) * n)
    per_slot = 2 + 2 * (2 * d + 2) + (d + 1)
    wslots = max(16, n // 4 * max(walls, 1))
    out = {
        "particles": 8 * per_particle * n,
        "pairs": 8 * per_slot * slots,
        "walls": 8 * (2 + 2 * (2 * d + 2) + (d + 1)) * wslots,
    }
    out["total"] = sum(out.values())
    return out


def _read_int(path: str) -> int | None:
    try:
        text = Path(path).read_text().strip()
    except OSError:
        return None
    return int(text) if text.isdigit() else None


def available_bytes() -> int | None:
    """Memory this process can still allocate [B]: ``MemAvailable`` of ``/proc/meminfo``, less
    if a cgroup (v2 or v1) limit leaves less; ``None`` where neither can be read."""
    avail = None
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                avail = int(line.split()[1]) * 1024
                break
    except (OSError, ValueError, IndexError):
        pass
    if avail is None and hasattr(os, "sysconf"):
        try:
            avail = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        except (ValueError, OSError):
            avail = None
    for limit, used in (
        ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory.current"),
        (
            "/sys/fs/cgroup/memory/memory.limit_in_bytes",
            "/sys/fs/cgroup/memory/memory.usage_in_bytes",
        ),
    ):
        lim, cur = _read_int(limit), _read_int(used)
        if lim is not None and cur is not None and lim < 2**60:
            left = max(lim - cur, 0)
            avail = left if avail is None else min(avail, left)
            break
    return avail


def check_memory(
    n: int,
    dim: int,
    *,
    walls: int = 0,
    threads: int = 1,
    copies: int = 1,
    what: str = "scene",
    available: int | None = None,
) -> int:
    """Refuse a run of ``n`` particles whose estimated memory exceeds what is available.

    Parameters
    ----------
    n, dim : int
        Particle count and dimension (2 or 3).
    walls, threads : int
        Planar walls and kernel threads of the run.
    copies : int
        Simulations held at once (a protocol's preparation rebuilds its sample: 2).
    what : str
        The input named in the message (e.g. ``"scene.N = 1000000000"``).
    available : int, optional
        Available bytes (default :func:`available_bytes`; unknown: nothing is refused).

    Returns
    -------
    int
        The estimate [B]: ``copies`` times :func:`engine_bytes` plus :data:`BASELINE_BYTES`.

    Raises
    ------
    InsufficientMemoryError
        ``"<what>: needs about X GiB (estimate), Y GiB available"``.
    """
    need = copies * engine_bytes(n, dim, walls, threads)["total"] + BASELINE_BYTES
    have = available_bytes() if available is None else available
    if have is not None and need > have:
        gib = 2.0**30
        raise InsufficientMemoryError(
            f"{what}: {int(n)} particles need about {need / gib:.3g} GiB (the engine's arrays, "
            f"estimated), {have / gib:.3g} GiB available; use fewer particles or a larger machine"
        )
    return need
