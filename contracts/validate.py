"""Check a dataset against a contract: presence, dims, and the value of every ``units``."""

from __future__ import annotations

import warnings

import numpy as np

from contracts.table import CONTRACTS, LEGACY_UNITS, Contract
from contracts.units import UnitsError, dimensions


class ContractError(ValueError):
    """A dataset does not follow its contract (the message names the variable)."""


class ContractWarning(UserWarning):
    """A dataset follows an older form of its contract (e.g. a 2D energy labelled J m-1)."""


def _contract(contract) -> Contract:
    if isinstance(contract, Contract):
        return contract
    try:
        return CONTRACTS[contract]
    except KeyError:
        raise ContractError(f"contract: {contract!r} is not one of {sorted(CONTRACTS)}") from None


def dimension_of(ds, contract="trajectory") -> int:
    """Spatial dimension (2 or 3) of a dataset: its ``dimension`` attribute, else the size of
    its ``spatial`` (contract 1) or ``i`` dim. Raises :class:`ContractError` if they disagree
    or none is there."""
    c = _contract(contract)
    sizes = {k: int(v) for k, v in ds.sizes.items()}
    size_dim = sizes.get("spatial") if c.key == "trajectory" else sizes.get("i")
    attr = ds.attrs.get("dimension")
    if attr is not None:
        try:
            attr = int(attr)
        except (TypeError, ValueError):
            raise ContractError(f"dimension: attribute must be 2 or 3, got {attr!r}") from None
    d = attr if attr is not None else size_dim
    if d not in (2, 3):
        where = "spatial" if c.key == "trajectory" else "i"
        raise ContractError(
            f"dimension: cannot tell 2D from 3D (attribute dimension = {attr!r}, "
            f"size of {where!r} = {size_dim!r}); must be 2 or 3"
        )
    if size_dim is not None and attr is not None and size_dim != attr:
        raise ContractError(
            f"dimension: attribute says {attr} but the tensor/spatial dim has {size_dim}"
        )
    return d


def _dims_ok(c: Contract, expected: tuple[str, ...], found: tuple[str, ...]) -> bool:
    n = len(expected)
    if len(found) < n or (not c.leading_dims and len(found) != n):
        return False
    tail = found[len(found) - n :] if n else ()
    return all(f in c.dim_aliases.get(e, (e,)) for e, f in zip(expected, tail, strict=True))


def check_units(ds, contract, dim: int | None = None) -> None:
    """Check the ``units`` value of every contract variable present in ``ds``.

    A unit equals the table's if it is the same coherent SI unit (``"m/s"`` equals
    ``"m s-1"``); a prefixed or non-SI unit is refused. An old label listed in
    :data:`contracts.table.LEGACY_UNITS` passes with a :class:`ContractWarning`.

    Raises
    ------
    ContractError
        Naming the variable, the unit found and the unit expected in that dimension.
    """
    c = _contract(contract)
    d = dimension_of(ds, c) if dim is None else dim
    for name, var in c.variables.items():
        if name not in ds.variables:
            continue
        found = ds[name].attrs.get("units")
        expected = var.units(d)
        if found is None:
            raise ContractError(
                f"{name}: missing attribute 'units' (expected {expected!r} in {d}D)"
            )
        try:
            ok = dimensions(found) == dimensions(expected)
        except UnitsError:
            ok = False
        if ok:
            continue
        if str(found).strip() in LEGACY_UNITS.get((c.key, d, name), ()):
            warnings.warn(
                ContractWarning(
                    f"{name}: units {found!r} is the old label of this {d}D {var.quantity}; "
                    f"the values are {expected!r} (read as such)"
                ),
                stacklevel=3,
            )
            continue
        raise ContractError(
            f"{name}: units {found!r}, expected {expected!r} for a {d}D file "
            f"(contract {c.number}, {c.key}; quantity {var.quantity})"
        )


def validate(ds, contract) -> int:
    """Check that ``ds`` follows a contract; raise :class:`ContractError` naming the problem.

    Parameters
    ----------
    ds : xarray.Dataset
        Opened lazily is fine: only attributes, sizes and (contract 1) the small bookkeeping
        variables (counts, indices, radii) are read.
    contract : str or Contract
        ``"trajectory"`` (1), ``"timeseries"`` (2) or ``"fields"`` (3).

    Returns
    -------
    int
        The dataset's spatial dimension (2 or 3).

    Checks: every required variable is there; each variable of the table has its dims
    (contracts 2 and 3: as trailing dims, ``time`` may be a campaign's ``record``), a
    ``long_name`` and the ``units`` of the table for the file's dimension
    (:func:`check_units`); for contract 1 also the ragged contact array
    (``sum(contact_count) == len(contact)``, ``sample_dimension``), index ranges, the size of
    ``rotational`` and positive radii.
    """
    c = _contract(contract)
    for name in c.required:
        if name not in ds.variables:
            raise ContractError(f"{name}: required variable missing (contract {c.number}, {c.key})")
    if c.key == "trajectory":
        n = ds.sizes.get("spatial")
        if n not in (2, 3):
            raise ContractError(f"spatial: dimension must have size 2 or 3, got {n}")
    d = dimension_of(ds, c)
    for name, var in c.variables.items():
        if name not in ds.variables:
            continue
        found = tuple(ds[name].dims)
        allowed = (var.dims_for(d), *var.alt_dims)
        if not any(_dims_ok(c, e, found) for e in allowed):
            raise ContractError(f"{name}: expected dims {var.dims_for(d)}, got {found}")
        if "long_name" not in ds[name].attrs:
            raise ContractError(f"{name}: missing attribute 'long_name'")
    check_units(ds, c, d)
    if c.key == "trajectory":
        _check_trajectory(ds, d)
    return d


def _check_trajectory(ds, d: int) -> None:
    if "angular_velocity" in ds.variables and ds.sizes["rotational"] != (1 if d == 2 else 3):
        raise ContractError(f"rotational: must be {1 if d == 2 else 3} in {d}D")
    if ds["contact_count"].attrs.get("sample_dimension") != "contact":
        raise ContractError('contact_count: attribute sample_dimension must be "contact"')
    counts = np.asarray(ds["contact_count"].values, dtype=np.int64)
    n_contact = ds.sizes.get("contact", 0)
    if np.any(counts < 0) or counts.sum() != n_contact:
        raise ContractError(
            f"contact_count: sums to {counts.sum()} but the contact dimension has {n_contact}"
        )
    n = ds.sizes["particle"]
    w = ds.sizes.get("wall", 0)
    if n_contact:
        ci = np.asarray(ds["contact_i"].values)
        cj = np.asarray(ds["contact_j"].values)
        if ci.min() < 0 or ci.max() >= n:
            raise ContractError(f"contact_i: indices must lie in [0, {n})")
        if cj.max() >= n or cj.min() < -w:
            raise ContractError(f"contact_j: indices must lie in [-{w}, {n})")
    if np.any(np.asarray(ds["radius"].values) <= 0):
        raise ContractError("radius: must be positive")
