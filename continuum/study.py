"""Parameter studies of continuum runs on the campaign layer (``micromacro campaign``).

A campaign whose ``task`` is ``"continuum.study:solve_point"`` runs one continuum problem per
sweep point, on the same Dask layer (LocalCluster or ``--scheduler ADDRESS``), with the same
atomic per-run files, retries and resumption as the DEM campaigns. The campaign's
``[protocol]`` table is the base of every run::

    [campaign]
    name = "footing-phi"
    task = "continuum.study:solve_point"
    [campaign.sweep]
    "card.friction_angle" = [0.0, 10.0, 20.0]    # a card entry, in the units of [protocol.units]
    "problem.width" = [1.0, 2.0]                 # a key of the problem file's [problem] table
    [protocol]
    problem = "footing.toml"     # a problem file (as for ``micromacro solve``) or an inline table
    card = "clay.json"           # a material card file (contract 4) or an inline table
    [protocol.units]
    "card.friction_angle" = "deg"

Sweep (and base) keys are dotted paths: ``card.NAME`` replaces the value of card entry
``NAME`` (added when the card lacks it and it is a card parameter of
:data:`constitutive.builder.PARAMETERS`; another name is refused with the nearest one), in
the unit given by ``[protocol.units]`` (default: the entry's SI unit after the card's
conversion, e.g. ``rad``, ``Pa``); ``problem.KEY``,
``solver.KEY``, ``model.KEY`` and ``mesh.KEY`` replace a key of that table of the problem
file. A campaign reads both files once, on the client, relative to the campaign file's folder
(:func:`prepare`), and sends them to the workers as inline tables, so the workers need no
shared folder; the study point's configuration may also give them inline.

Each run returns a small dataset: the problem's scalar results (``limit_pressure``,
``prandtl_pressure``, ``bearing_ratio``, ``factor_of_safety``, ``wall_stress_ratio``, ...:
every numeric attribute of the solution, in SI units, with its units where the solution
states them), ``converged`` (1/0), ``dofs``, ``wall_time_s`` and the load curves over
``step`` (``load_factor``, ``pressure``, ``settlement``, ...). The fields (stress per element,
displacement per node) are dropped unless ``keep_fields = true``: meshes differ between sweep
points of a geometry, and a campaign dataset holds what is compared across points.

A Newton failure is a result, not an error: the run's last converged state is returned with
``converged = 0`` (the campaign records it as finished; select on ``converged``). An input
error (unknown key, bad card entry, bad unit) raises a user error, so the campaign's
validation before submitting (:func:`validate_point`) refuses the point by name.
"""

from __future__ import annotations

import copy
import difflib
import json
import math
from pathlib import Path

import numpy as np
import xarray as xr

from constitutive.builder import PARAMETERS
from constitutive.card import CardError, MaterialCard, Parameter

#: tables of a problem file that a dotted key may address
TABLES = ("problem", "solver", "model", "mesh")
#: keys of the campaign's [protocol] table the task reads (besides the dotted overrides)
BASE_KEYS = ("problem", "card", "units", "keep_fields", "seed")


class StudyError(ValueError):
    """A continuum study point is malformed (names the key and the value)."""


def _path(value, base: Path | None, what: str) -> Path:
    p = Path(value)
    if not p.is_absolute() and base is not None:
        p = base / p
    if not p.is_file():
        raise StudyError(f"{what} = {str(value)!r}: no such file ({str(p)!r})")
    return p


def _problem(config: dict, base: Path | None) -> dict:
    prob = config.get("problem")
    if isinstance(prob, dict):
        return copy.deepcopy(prob if "problem" in prob else {"problem": prob})
    if not isinstance(prob, str):
        raise StudyError(
            f"problem = {prob!r}: a problem file (path) or an inline table with a 'type'"
        )
    from continuum.cli import load_config

    return load_config(_path(prob, base, "problem"))


def _card(config: dict, base: Path | None) -> MaterialCard:
    card = config.get("card")
    if isinstance(card, dict):
        return MaterialCard.from_dict(card)
    if not isinstance(card, str):
        raise StudyError(f"card = {card!r}: a material card file (path) or an inline table")
    return MaterialCard.load(_path(card, base, "card"))


def _overrides(config: dict) -> dict[str, object]:
    out = {}
    for k, v in config.items():
        if k in BASE_KEYS or k == "kill_worker_once":
            continue
        head, dot, tail = k.partition(".")
        if not dot or not tail or (head != "card" and head not in TABLES):
            raise StudyError(
                f"{k!r}: a study key is 'card.ENTRY' or one of "
                f"{', '.join(t + '.KEY' for t in TABLES)} (or one of {list(BASE_KEYS)})"
            )
        out[k] = v
    return out


def build_point(config: dict) -> tuple[dict, MaterialCard, bool]:
    """The problem configuration and the card of one study point.

    Parameters
    ----------
    config : dict
        The campaign's ``[protocol]`` table with the point's sweep values merged in (see the
        module docstring for the keys).

    Returns
    -------
    (dict, MaterialCard, bool)
        The problem configuration (as :func:`continuum.cli.load_config` returns it), the card
        with the overrides applied (SI units) and ``keep_fields``.
    """
    base = None  # relative paths: the working folder (a campaign sends files read in)
    units = config.get("units", {})
    if not isinstance(units, dict):
        raise StudyError(f"units = {units!r}: a table of 'card.ENTRY' = unit")
    over = _overrides(config)
    bad = sorted(set(units) - {k for k in over if k.startswith("card.")})
    if bad:
        raise StudyError(f"units: {bad} are not card entries of the study's keys")
    problem = _problem(config, base)
    card = _card(config, base)
    entries = {}
    for k, v in over.items():
        head, _, tail = k.partition(".")
        if head == "card":
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise StudyError(f"{k} = {v!r}: a finite number")
            old = card.parameters.get(tail)
            if old is None and tail not in PARAMETERS:
                near = difflib.get_close_matches(tail, [*card.parameters, *PARAMETERS], 1)
                hint = f"; did you mean 'card.{near[0]}'?" if near else ""
                raise StudyError(
                    f"{k}: the card has no entry {tail!r} and it is not a card parameter{hint}"
                )
            unit = units.get(k, old.units if old is not None else "1")
            keep = {} if old is None else {"model": old.model, "description": old.description}
            # the card converts the unit to SI (and refuses one of the wrong quantity by name)
            entries[tail] = Parameter(float(v), units=unit, source=f"study override {k}", **keep)
        else:
            problem.setdefault(head, {})
            if not isinstance(problem[head], dict):
                raise StudyError(f"{k}: [{head}] of the problem file is not a table")
            problem[head][tail] = v
    if entries:
        try:
            card = card.with_parameters(**entries)
        except CardError as e:
            raise StudyError(f"{sorted('card.' + k for k in entries)}: {e}") from e
    keep = config.get("keep_fields", False)
    if not isinstance(keep, bool):
        raise StudyError(f"keep_fields = {keep!r}: true or false")
    return problem, card, keep


def validate_point(config: dict) -> None:
    """Check a study point without solving: files, keys, card entries and units, and the
    problem file against its schema (:func:`continuum.schema.check_problem_file`: tables,
    keys, types, ranges). Raises :class:`StudyError` (or the card's / problem file's own
    error) naming what is wrong."""
    problem, _, _ = build_point(config)
    from continuum.schema import check_problem_file

    check_problem_file(problem)


def _number(v):
    if isinstance(v, bool):
        return int(v)
    if isinstance(v, int | float | np.integer | np.floating):
        return v
    return None


def summarise(ds: xr.Dataset, converged: bool, keep_fields: bool = False) -> xr.Dataset:
    """The campaign record of a solved problem: scalar results, load curves, ``converged``.

    Parameters
    ----------
    ds : xarray.Dataset
        A continuum solution (:func:`continuum.cli.run`).
    converged : bool
        Whether the solve reached its end (False: ``ds`` holds the last converged state).
    keep_fields : bool
        Keep the mesh fields too (only for sweeps that do not change the mesh).
    """
    skip = {"seed", "input", "package_version", "material_card"}
    data = {}
    for k, v in ds.attrs.items():
        x = _number(v)
        if x is None or k in skip or k.endswith("_units"):
            continue
        attrs = {"long_name": k.replace("_", " ")}
        if isinstance(ds.attrs.get(f"{k}_units"), str):
            attrs["units"] = ds.attrs[f"{k}_units"]
        data[k] = ((), x, attrs)
    data["converged"] = ((), int(bool(converged)), {"long_name": "solve converged", "units": "1"})
    out = xr.Dataset(data)
    names = [v for v in ds.data_vars if keep_fields or set(ds[v].dims) <= {"step"}]
    out = out.merge(ds[names].drop_vars([c for c in ds[names].coords if c not in ds[names].dims]))
    out.attrs = {
        k: v
        for k, v in ds.attrs.items()
        if isinstance(v, str) and k in ("problem", "geometry", "element", "sign_convention")
    }
    out.attrs["task"] = "continuum.study:solve_point"
    out["converged"].attrs["message"] = str(ds.attrs.get("message", ""))
    return out


def solve_point(config: dict) -> xr.Dataset:
    """Campaign task: solve one continuum study point (see the module docstring).

    Parameters
    ----------
    config : dict
        The campaign's ``[protocol]`` table with the sweep values and ``seed`` merged in
        (the seed is recorded, the solvers are deterministic).

    Returns
    -------
    xarray.Dataset
        :func:`summarise` of the solution, SI units, compression positive.
    """
    problem, card, keep = build_point(config)
    from continuum.cli import run

    ds, _, ok = run(problem, card, None)
    out = summarise(ds, ok, keep)
    out.attrs["study_point"] = json.dumps(
        {k: v for k, v in config.items() if k not in ("card", "problem")},
        sort_keys=True,
        default=str,
    )
    return out


def prepare(protocol: dict, base_dir: str | None = None) -> dict:
    """The base of every study run with its files read in: ``problem`` becomes the problem
    file's tables and ``card`` the card's contract-4 dictionary, so the workers need no access
    to the campaign's folder. Relative paths are resolved against ``base_dir`` (the campaign
    file's folder), else the working folder."""
    base = Path(base_dir) if base_dir else None
    out = dict(protocol)
    out["problem"] = _problem(protocol, base)
    out["card"] = _card(protocol, base).to_dict()
    return out


solve_point.validate = validate_point
solve_point.prepare = prepare
