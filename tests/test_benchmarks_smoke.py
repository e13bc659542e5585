"""Smoke tests of the DEM benchmark scripts (benchmarks/bench_dem_*.py) at toy size.

The benchmarks themselves are not timed here; these tests keep the scripts from rotting and
check the parts of them that can be checked exactly: the LAMMPS scene generator reproduces our
masses, cell and velocities; the per-mass damping gives the intended restitution; tiling a
periodic packing keeps every contact; and the toy runs write their tables. LAMMPS is not run.
"""

from __future__ import annotations

import csv
import math
import sys
from pathlib import Path

import numpy as np
import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"
sys.path.insert(0, str(BENCH))

import _lammps_scenes as S  # noqa: E402


def _toy_packing(dim: int, tilt: float = 0.0):
    """Simple cubic (square) lattice of touching-free particles in a tilted periodic cell."""
    n_side = 4
    a = 1.0e-3
    g = np.stack(np.meshgrid(*[np.arange(n_side)] * dim, indexing="ij"), -1).reshape(-1, dim)
    s = (g + 0.5) / n_side
    H = np.eye(dim) * n_side * a
    H[0, 1] = tilt * n_side * a
    r = np.full(len(s), 0.4e-3)
    p = S.params(dim, len(s))
    rng = np.random.default_rng(3)
    return p, {
        "s": s,
        "H": H,
        "origin": np.full(dim, -1.0e-3),
        "radius": r,
        "mass": p.mass(r),
        "v": rng.standard_normal((len(s), dim)) * 1e-3,
        "w": rng.standard_normal((len(s), 3 if dim == 3 else 1)),
    }


def _read_data(path: Path):
    text = path.read_text().splitlines()
    i = text.index("Atoms # sphere")
    j = text.index("Velocities")
    atoms = np.array([list(map(float, t.split())) for t in text[i + 2 : j - 1]])
    vel = np.array([list(map(float, t.split())) for t in text[j + 2 :] if t.strip()])
    header = {t.split()[-1]: list(map(float, t.split()[:-2])) for t in text if t.endswith("hi")}
    tilt = next(list(map(float, t.split()[:3])) for t in text if t.endswith("xy xz yz"))
    return atoms, vel, header, tilt


@pytest.mark.parametrize("dim", [2, 3])
def test_lammps_data_reproduces_masses_cell_and_streaming_velocity(tmp_path, dim):
    p, pk = _toy_packing(dim, tilt=0.25)
    rate = 3.0
    S.write_lammps_data(tmp_path / "data.txt", pk, dim, shear_rate=rate)
    atoms, vel, hdr, tilt = _read_data(tmp_path / "data.txt")
    n = len(pk["s"])
    assert atoms.shape == (n, 7) and vel.shape == (n, 7)
    # LAMMPS' mass = density * 4/3 pi r^3 (also in 2D) must equal ours
    r = atoms[:, 2] / 2
    np.testing.assert_allclose(atoms[:, 3] * 4 / 3 * np.pi * r**3, pk["mass"], rtol=1e-14)
    H, o = pk["H"], pk["origin"]
    assert hdr["xhi"] == pytest.approx([o[0], o[0] + H[0, 0]])
    assert hdr["yhi"] == pytest.approx([o[1], o[1] + H[1, 1]])
    assert tilt[0] == pytest.approx(H[0, 1])
    x = o + pk["s"] @ H.T
    np.testing.assert_allclose(atoms[:, 4 : 4 + dim], x, rtol=0, atol=1e-15)
    # total velocity = peculiar + rate * (y - ylo) along x: the affine flow of L[0, 1] = rate
    expect = pk["v"].copy()
    expect[:, 0] += rate * (x[:, 1] - o[1])
    np.testing.assert_allclose(vel[:, 1 : 1 + dim], expect, rtol=0, atol=1e-15)
    if dim == 2:
        np.testing.assert_allclose(vel[:, 6], pk["w"][:, 0])
        assert np.all(atoms[:, 6] == 0.0)


def test_per_mass_damping_gives_the_intended_restitution():
    from dem.contact_laws import linear_restitution

    for dim in (2, 3):
        p = S.params(dim)
        r = p.radius * (1.0 if dim == 3 else 1.2)
        meff = 0.5 * float(p.mass(r))
        e = linear_restitution(p.kn, meff, p.gamma_n * meff)
        assert e == pytest.approx(p.restitution, rel=1e-12)
        script = S.lammps_input(p, "data.txt", 1e-6, 1e-4, 10, 20)
        pair = next(t for t in script.splitlines() if t.startswith("pair_style"))
        vals = [float(v) for v in pair.split()[2:7]]
        assert vals == pytest.approx([p.kn, p.kt, p.gamma_n, p.gamma_n / 2, p.mu])
        assert "remap v" in script and "comm_modify vel yes" in script
        assert ("enforce2d" in script) == (dim == 2)


def test_tiling_keeps_every_contact_and_shuffles():
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(0)
    n, box = 60, 1.0
    s = rng.random((n, 3))
    pk = {
        "s": s,
        "H": np.eye(3) * box,
        "origin": np.zeros(3),
        "radius": np.full(n, 0.08),
        "mass": np.ones(n),
    }
    t = S.tile(pk, (2, 3, 1), seed=5)
    assert t["s"].shape == (6 * n, 3) and np.all((t["s"] >= 0) & (t["s"] < 1))
    np.testing.assert_allclose(np.diag(t["H"]), [2, 3, 1])

    def dists(q):
        bx = np.diag(q["H"])
        tree = cKDTree(q["s"] * bx, boxsize=bx)
        return np.sort(tree.sparse_distance_matrix(tree, 0.3, output_type="ndarray")["v"])

    d0, d1 = dists(pk), dists(t)
    # every pair distance of the base appears 6 times in the tiled packing, nothing else
    np.testing.assert_allclose(d1, np.repeat(d0, 6), atol=1e-12)
    # shuffled: the first n particles are not the first copy in its original order
    assert not np.allclose(t["s"][:n], pk["s"] / [2, 3, 1])


@pytest.mark.parametrize("target", [2.0e3, 1.0e6])
def test_packing_compression_stops_at_its_pressure_or_its_fraction_cap(tmp_path, target):
    """The benchmark packing's compression (a pressure servo with the strain rate capped)
    stops at whichever of its criteria comes first and passes neither: at 2 kPa (reached
    below phi = 0.62) the pressure settles within the servo's 5 % band; at 1 MPa with the cap
    at phi = 0.55 (below jamming: the pressure stays far from 1 MPa) the volume fraction lands
    on the cap from below, within one step of the capped rate. Either way the largest overlap
    stays below MAX_PACKING_OVERLAP. These are properties of the returned state, so they hold
    on any CPU."""
    p = S.params(3, 120, pressure=target, phi=0.62 if target < 1e5 else 0.55)
    pk = S.build_packing(p, cache=tmp_path, progress=False, relax=200, fast=True)
    phi = float(pk["phi"])
    one_step = 3 * 0.02 / 300  # volumetric strain of one step at the capped rate (fast)
    assert 0 < float(pk["max_overlap"]) <= S.MAX_PACKING_OVERLAP
    assert float(pk["pressure"]) > 0
    if target < 1e5:
        assert int(pk["stopped_by"]) == 0
        assert abs(float(pk["compression_pressure"]) / target - 1) <= 0.05
        assert phi < p.phi
    else:
        assert int(pk["stopped_by"]) == 1
        assert p.phi * (1 - 1.01 * one_step) <= phi <= p.phi * (1 + 1e-12)
        assert float(pk["compression_pressure"]) < 0.1 * target


def test_packing_compression_refuses_a_state_past_its_overlap_limit(tmp_path, monkeypatch):
    """The overlap check is live: with the limit set below what a jammed packing holds, the
    build stops with an error naming the overlap instead of returning the packing."""
    monkeypatch.setattr(S, "MAX_PACKING_OVERLAP", 1e-3)
    with pytest.raises(RuntimeError, match="largest overlap / radius"):
        S.build_packing(S.params(3, 120), cache=tmp_path, progress=False, relax=10, fast=True)


def _rows(path: Path):
    with open(path) as fh:
        return list(csv.DictReader(fh))


def test_benchmark_scripts_run_at_toy_size(tmp_path, monkeypatch):
    """Each script at toy size (one shared kernel + one collision kernel; LAMMPS off)."""
    monkeypatch.setenv("MICROMACRO_BENCH_CACHE", str(tmp_path / "cache"))
    import _against
    import bench_dem_accuracy
    import bench_dem_features
    import bench_dem_throughput

    out = tmp_path / "results"
    args = ["--quick", "--no-lammps", "--dims", "3", "--out", str(out)]
    args += ["--parts", "compare,scaling", "--scaling-points", "1"]
    args += ["--scenes", "sheared_poly_3d,static_poly_3d"]  # one packing, one kernel
    assert bench_dem_throughput.main(args) == 0
    rows = _rows(out / "dem_throughput.csv")
    assert [(r["scene"], r["code"], int(r["cores"])) for r in rows] == [
        (s, "ours", c) for s in ("sheared_poly_3d", "static_poly_3d") for c in (1, 2)
    ]
    assert float(rows[0]["particle_steps_per_s"]) > 0
    # the machine beside every figure: the CPU model and its SIMD flags
    assert all(_against.cpu_model() in r["machine"] and "avx512f" in r["machine"] for r in rows)
    assert "machine: " in (out / "dem_throughput_3d.txt").read_text()
    assert len(_rows(out / "dem_scaling.csv")) == 1
    assert (out / "dem_scaling.png").stat().st_size > 0

    assert bench_dem_features.main(["--quick", "--variants", "frictional", "--out", str(out)]) == 0
    assert _rows(out / "dem_features.csv")[0]["ratio_to_frictionless"] == "nan"

    assert (
        bench_dem_accuracy.main(
            ["--quick", "--cases", "linear", "--ratios", "20", "--out", str(out)]
        )
        == 0
    )
    (row,) = _rows(out / "dem_accuracy.csv")
    # second-order restitution: at dt = t_c/20 the error is far below 1 %
    assert float(row["exact"]) == pytest.approx(0.5, rel=1e-12)
    assert 0 <= float(row["error"]) < 1e-2
    assert math.isfinite(float(row["wall_s"]))
    assert (out / "dem_accuracy.png").stat().st_size > 0


def test_scaling_against_lammps_runs_at_toy_size(tmp_path, monkeypatch):
    """The side-by-side scaling script at toy size (two tiny packings), where LAMMPS exists."""
    if S.find_lammps() is None:
        pytest.skip("LAMMPS (lmp) not installed")
    monkeypatch.setenv("MICROMACRO_BENCH_CACHE", str(tmp_path / "cache"))
    import bench_dem_scaling_lammps

    out = tmp_path / "results"
    assert bench_dem_scaling_lammps.main(["--quick", "--out", str(out)]) == 0
    rows = _rows(out / "dem_scaling_lammps_quick.csv")
    assert [int(r["n"]) for r in rows] == [250, 500]
    for r in rows:
        assert float(r["lammps_ns_per_particle_step"]) > 0
        assert float(r["ours_ns_per_particle_step"]) > 0


def test_card_cost_report_rebuilds_from_the_measured_rows(tmp_path):
    """bench_card_cost --plot-only on the committed rows (the DEM grid itself takes minutes
    even at toy size, so it is not run here): the chart and the table come back, and the
    table holds every measured grid point with a finite cost."""
    import shutil

    import bench_card_cost

    res = BENCH / "results"
    for f in ("card_cost.csv", "card_cost_heldout.csv", "card_cost_commands.txt"):
        shutil.copy(res / f, tmp_path / f)
    rows = _rows(tmp_path / "card_cost.csv")
    assert rows and all(0 < float(r["cpu_s"]) < math.inf for r in rows)
    assert bench_card_cost.main(["--out", str(tmp_path), "--plot-only"]) == 0
    assert (tmp_path / "card_cost.png").stat().st_size > 0
    table = (tmp_path / "card_cost.md").read_text()
    for r in rows:
        assert f"| {r['N']} |" in table


def test_plumbing_scene_classes_cpu_model_and_lazy_lammps():
    """``dem_scene`` builds from the scene module it is given (``bench_dem_ab`` passes an
    exported revision's; nothing patches ``_lammps_scenes``' globals), ``cpu_model`` lives in
    ``_against``, and ``_lammps_scenes`` imports the LAMMPS helpers only when LAMMPS is
    looked for or run; ``bench_dem_ab.py --help`` still works."""
    import subprocess
    import types

    import _against
    import bench_dem_ab

    from dem import scene as dem_scene

    p, pk = _toy_packing(2)
    names = ("Contact", "Domain", "Friction", "LinearNormal", "LudingNormal")
    names += ("Particles", "Resistance")
    fake = types.SimpleNamespace(
        **{k: getattr(dem_scene, k) for k in names}, Scene=lambda *a, **kw: ("fake", a, kw)
    )
    built = S.dem_scene(pk, p, "frictional", scene_module=fake)
    assert built[0] == "fake" and built[2] == {"skin": p.skin(pk["radius"])}
    assert isinstance(built[1][1], dem_scene.Contact)
    assert isinstance(S.dem_scene(pk, p, "frictional"), dem_scene.Scene)
    assert isinstance(bench_dem_ab.scene_for("dem", pk, p, "frictional"), dem_scene.Scene)
    assert not hasattr(S, "Scene") and not hasattr(S, "Contact")  # no globals to patch
    model = _against.cpu_model()
    assert isinstance(model, str) and model
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.exists() and "model name" in cpuinfo.read_text():
        assert model in cpuinfo.read_text()
    code = (
        "import sys; sys.path.insert(0, sys.argv[1]); import _lammps_scenes; "
        "assert 'micromacro.app.peers.lammps' not in sys.modules, 'imported eagerly'"
    )
    run = lambda *a: subprocess.run([sys.executable, *a], capture_output=True, text=True)
    res = run("-c", code, str(BENCH))
    assert res.returncode == 0, res.stderr
    res = run(str(BENCH / "bench_dem_ab.py"), "--help")
    assert res.returncode == 0 and "--against" in res.stdout, res.stderr


def test_heldout_benchmark_3d_configs_are_valid_and_a_2d_card_is_refused():
    """bench_heldout --dim 3: the fitting campaign's and the held-out triaxial test's inputs
    are valid 3D protocols (checked before any DEM runs), at the 2D pressures' multiples of
    the scene's default pressure; a 2D card is refused for the 3D test by predict."""
    import bench_heldout as hb

    from constitutive.builder import CardBuilder
    from dem.protocols import parse
    from micromacro.app.predict import PredictError, predict

    s2, s3 = hb.sizes(True, None), hb.sizes(True, None, 3)
    d2 = parse({"type": "biaxial", "dimension": 2}).scene.pressure
    d3 = parse({"type": "biaxial", **hb._scene(s3)}).scene.pressure  # monodisperse spheres
    assert [p / d3 for p in s3["pressures"]] == pytest.approx([p / d2 for p in s2["pressures"]])
    runs = hb.fit_campaign(s3, 1).runs()
    assert len(runs) == 9
    tests = hb.heldout_tests(s3)
    assert list(tests) == ["triaxial_p"]
    flat = dict(tests["triaxial_p"], N=s3["N"], mu=hb.FRICTIONS[1], seed=0, **hb._scene(s3))
    cfg = parse(flat)
    assert cfg.scene.dimension == 3 and cfg.protocol.type == "biaxial"
    assert min(s3["pressures"]) < cfg.scene.pressure < max(s3["pressures"])
    b = CardBuilder("disks", dim=2)
    for k, v in dict(bulk_modulus=3e4, shear_modulus=2e4, friction_angle=0.5).items():
        b.add(k, v, 0.0)
    b.add("cohesion", 0.0, 0.0)
    with pytest.raises(PredictError, match="is 2D"):
        predict(b.build(), cfg, "mohr-coulomb")


def test_heldout_summary_claims_better_only_where_compared():
    """Where Drucker-Prager and Mohr-Coulomb refused the card (no rows with errors), the
    anisotropic model is not called better than them; where they ran, it is compared."""
    import bench_heldout as hb

    err = {"pressure": 0.2, "deviatoric_stress": 0.1, "deviatoric_stress_fraction": 0.1}
    rows = [dict(test="t", model="anisotropic", axis="x", anisotropy=0.1, **err)]
    rows += [dict(test="t", model=m, error="refused") for m in hb.MODELS[1:]]
    (a, *_) = hb.summary(rows, ["t"])
    assert a["model"] == "anisotropic" and not a["compared_with_dp_mc"]
    assert not a["better_than_dp_mc"] and not a["meets_10pct"]
    worse = dict(err, pressure=0.3, deviatoric_stress=0.3, anisotropy=float("nan"))
    rows = rows[:1] + [dict(test="t", model=m, axis="x", **worse) for m in hb.MODELS[1:]]
    (a, *_) = hb.summary(rows, ["t"])
    assert a["compared_with_dp_mc"] and a["better_than_dp_mc"]
