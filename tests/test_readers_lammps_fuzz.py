"""Property-based tests of the LAMMPS dump reader: a mutated dump is read or refused cleanly.

Valid atom and local dumps (written by :func:`write_lammps_dump` from a small random
trajectory with walls, 2D and 3D) are mutated at random, as a damaged or hand-edited file
would be: truncated at any byte, a line deleted or duplicated, a column dropped or two
swapped (in the header, in the data, or both), a number replaced by garbage (``abc``,
``nan``, ``1e999``, ``-``, an empty field, ``0x1F``), a count changed. Reading the result must
either give a valid contract-1 dataset (:func:`validate_trajectory` passes) or raise
:class:`DumpFormatError`; any other exception is a bug, and every example has a deadline
(no hang). A few seconds in all.
"""

from __future__ import annotations

import re

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from micromacro.readers import DumpFormatError, read_lammps_dump, write_lammps_dump
from micromacro.trajectory import TrajectoryBuilder, validate_trajectory

GARBAGE = ["abc", "nan", "inf", "-inf", "1e999", "-", "", "0x1F", "1,5", "--1", "3.5.1", "1e"]
SETTINGS = settings(
    max_examples=60,
    deadline=2000,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)


def _trajectory(dim: int, seed: int = 3):
    rng = np.random.default_rng(seed)
    n, c, L = 5, 4, 4.0
    b = TrajectoryBuilder(
        rng.uniform(0.2, 0.4, n),
        rng.uniform(1.0, 2.0, n),
        dim=dim,
        cell=np.eye(dim) * L,
        periodic=[True] * (dim - 1) + [False],
        wall_normal=np.eye(dim)[-1:],
    )
    for k in range(2):
        ci = rng.integers(0, n, c)
        cj = (ci + 1 + rng.integers(0, n - 1, c)) % n
        cj[0] = -1
        b.add_frame(
            0.25 * k,
            rng.uniform(0, L, (n, dim)),
            rng.normal(size=(n, dim)),
            rng.normal(size=(n, 1 if dim == 2 else 3)),
            contact_i=ci,
            contact_j=cj,
            contact_force=rng.normal(size=(c, dim)),
            wall_position=np.zeros((1, dim)),
            wall_force=rng.normal(size=(1, dim)),
        )
    return b.to_dataset()


@pytest.fixture(scope="module")
def dumps(tmp_path_factory):
    """``{dim: (atoms text, local text)}`` of valid dumps."""
    out = {}
    for dim in (2, 3):
        d = tmp_path_factory.mktemp(f"dump{dim}")
        write_lammps_dump(_trajectory(dim), d / "a.dump", d / "l.dump")
        out[dim] = ((d / "a.dump").read_text(), (d / "l.dump").read_text())
    return out


def _numbers(text: str) -> list[re.Match]:
    return list(re.finditer(r"(?<![\w.+-])[-+]?\d[\w.+-]*", text))


@st.composite
def mutation(draw, text: str) -> str:
    """One random damage of ``text`` (see the module docstring)."""
    lines = text.split("\n")
    kind = draw(
        st.sampled_from(
            ["truncate", "delete", "duplicate", "drop", "swap", "garbage", "count", "tokens"]
        )
    )
    if kind == "truncate":
        return text[: draw(st.integers(0, len(text)))]
    k = draw(st.integers(0, len(lines) - 1))
    if kind == "delete":
        return "\n".join(lines[:k] + lines[k + 1 :])
    if kind == "duplicate":
        return "\n".join(lines[: k + 1] + lines[k:])
    heads = [i for i, ln in enumerate(lines) if ln.startswith(("ITEM: ATOMS", "ITEM: ENTRIES"))]
    if kind in ("drop", "swap") and heads:
        h = draw(st.sampled_from(heads))
        ncol = len(lines[h].split()) - 2
        a = draw(st.integers(0, ncol - 1))
        b = draw(st.integers(0, ncol - 1))
        where = draw(st.sampled_from(["header", "data", "both"]))
        end = next((i for i in range(h + 1, len(lines)) if lines[i].startswith("ITEM:")), None)
        rows = range(h + 1, len(lines) if end is None else end)
        targets = ([h] if where != "data" else []) + (list(rows) if where != "header" else [])
        for i in targets:
            tok = lines[i].split()
            off = 2 if i == h else 0
            if a + off >= len(tok) or b + off >= len(tok):
                continue
            if kind == "drop":
                del tok[a + off]
            else:
                tok[a + off], tok[b + off] = tok[b + off], tok[a + off]
            lines[i] = " ".join(tok)
        return "\n".join(lines)
    nums = _numbers(text)
    if kind == "garbage" and nums:
        m = draw(st.sampled_from(nums))
        return text[: m.start()] + draw(st.sampled_from(GARBAGE)) + text[m.end() :]
    if kind == "count":
        counts = [i + 1 for i, ln in enumerate(lines) if ln.startswith("ITEM: NUMBER OF")]
        counts += [i for i, ln in enumerate(lines) if ln.startswith("ITEM: WALLS")]
        if counts:
            i = draw(st.sampled_from(counts))
            new = str(draw(st.integers(-2, 12)))
            tok = lines[i].split()
            tok[-1] = new
            lines[i] = " ".join(tok)
        return "\n".join(lines)
    # "tokens": a random line's tokens replaced by a random short text
    lines[k] = draw(st.text(alphabet="ITEM: 0123456789.-eabcxyz", max_size=30))
    return "\n".join(lines)


def _read_or_refuse(atoms_path, local_path, dim):
    try:
        ds = read_lammps_dump(atoms_path, local_path, dim=dim, dt=1e-3)
    except DumpFormatError as e:
        assert str(e), "an empty message"
        return "refused"
    validate_trajectory(ds)
    return "read"


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("which", ["atoms", "local"])
def test_a_mutated_dump_is_read_or_refused(dumps, dim, which, tmp_path):
    atoms, local = dumps[dim]

    @SETTINGS
    @given(data=st.data())
    def check(data):
        a = data.draw(mutation(atoms)) if which == "atoms" else atoms
        loc = data.draw(mutation(local)) if which == "local" else local
        (tmp_path / "a.dump").write_text(a)
        (tmp_path / "l.dump").write_text(loc)
        _read_or_refuse(tmp_path / "a.dump", tmp_path / "l.dump", dim)

    check()


def test_the_valid_dumps_are_read(dumps, tmp_path):
    for dim, (atoms, local) in dumps.items():
        (tmp_path / "a.dump").write_text(atoms)
        (tmp_path / "l.dump").write_text(local)
        assert _read_or_refuse(tmp_path / "a.dump", tmp_path / "l.dump", dim) == "read"
