"""The scene harness (benchmarks/scene_validation.py) at toy size: the die's chain.

One run of the die scene: a card from three periodic biaxial tests (N = 60, 3 % axial
strain, mu = 0.5, p = 100, 300, 900 N/m), the DEM die (N = 100, 1 % strain, frictionless
and frictional walls, one shared preparation), the periodic uniaxial test on the same
sample, and the continuum die (Mohr-Coulomb, Drucker-Prager) with the card. Kernels: those
of tests/test_protocols.py (2D periodic) and of the walled tests (2D walls with and without
friction).
"""

from __future__ import annotations

import csv
import math
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"
sys.path.insert(0, str(BENCH))

import scene_validation as sv  # noqa: E402

TOY = dict(N=100, fit_N=60, fit_strain=0.03, strain=0.01, outputs=30, fit_outputs=30)


@pytest.fixture(scope="module")
def die(tmp_path_factory):
    work = tmp_path_factory.mktemp("die_work")
    out = tmp_path_factory.mktemp("die_out")
    res = sv.scene_die(True, 0, work, sizes=TOY)
    last = sv.report(res, out, "_toy", "python benchmarks/scene_validation.py die --quick")
    return res, out, last


def _row(res, source):
    return next(r for r in res.rows if r["source"] == source)


def test_continuum_die_is_the_elastic_uniaxial_strain_of_the_card(die):
    """The frictionless continuum die is homogeneous uniaxial strain: while the stress path
    stays inside the Mohr-Coulomb cone, K0 = lambda / (lambda + 2 G) = (K2 - G) / (K2 + G)
    and the constrained modulus is K2 + G, exactly, with the 2D card's K2 and G (the
    plane-strain equivalent moduli keep lambda + G = K2). Physics (closed form); the
    tolerance is the fit's floating point (1e-6). Checked only when the path is elastic:
    the end-of-loading ratio above the active limit of the card's friction angle."""
    res, _, _ = die
    card = res.card
    K2, G = card["bulk_modulus"], card["shear_modulus"]
    s = math.sin(card["friction_angle"])
    for model in ("continuum mohr-coulomb", "continuum drucker-prager"):
        r = _row(res, model)
        assert r["k0_secant"] > (1 - s) / (1 + s), (model, r)  # the path stayed elastic
        assert r["k0_tangent"] == pytest.approx((K2 - G) / (K2 + G), rel=1e-6)
        assert r["loading_stiffness"] == pytest.approx(K2 + G, rel=1e-6)
        assert r["unloading_stiffness"] == pytest.approx(K2 + G, rel=1e-6)


def test_dem_die_rows_hold_the_walls_physics(die):
    """The DEM rows: frictional walls transmit less to the bottom (physics: the side walls
    carry the difference) and follow Janssen within 5 % (the model's uniform K and mu';
    tests/test_protocols_die.py states it); frictionless walls transmit all (1 %, inertia).
    The frictional die unloads stiffer than it loads (wall friction reverses; physics)."""
    res, _, _ = die
    fr = _row(res, "DEM frictional walls")
    fl = _row(res, "DEM frictionless walls")
    assert fr["transmission"] < 0.9
    assert fr["transmission"] == pytest.approx(fr["janssen_transmission"], rel=0.05)
    assert fl["transmission"] == pytest.approx(1.0, abs=0.01)
    assert fr["unloading_stiffness"] > fr["loading_stiffness"]


def test_report_files_and_last_line(die):
    """The harness writes the table, the curves and the figure, and its last line names the
    scene, the K0 error in % (recomputed here from the rows) and both wall times."""
    res, out, last = die
    for suffix in (".csv", "_curves.csv", ".md", ".png"):
        assert (out / f"scene_die_toy{suffix}").stat().st_size > 0
    with open(out / "scene_die_toy.csv") as f:
        rows = list(csv.DictReader(f))
    assert {r["source"] for r in rows} >= {
        "DEM frictionless walls",
        "DEM frictional walls",
        "DEM periodic uniaxial",
        "continuum mohr-coulomb",
        "continuum drucker-prager",
    }
    mc, ref = _row(res, "continuum mohr-coulomb"), _row(res, "DEM frictionless walls")
    err = 100 * (mc["k0_tangent"] / ref["k0_tangent"] - 1)
    assert last.startswith("die: relative error of K0")
    assert f"= {err:.1f} %" in last
    assert "DEM wall time" in last and "continuum wall time" in last
    assert (out / "scene_die_toy.md").read_text().rstrip().endswith(last)


@pytest.mark.parametrize("scene", ["chute", "split-bottom"])
def test_other_scenes_say_not_implemented(scene, capsys):
    assert sv.main([scene, "--quick"]) == 2
    assert "not implemented yet" in capsys.readouterr().err


def test_unknown_scene_is_refused():
    with pytest.raises(SystemExit):
        sv.main(["hopper"])
