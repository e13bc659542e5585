"""Concise notebook representations: a few lines with the key numbers and units, not the
kilobyte dataclass dumps (issue 18)."""

import re
from dataclasses import fields

import numpy as np

from constitutive import fits
from constitutive.builder import CardBuilder
from constitutive.card import Parameter
from dem.scene import Contact, Domain, Friction, HertzNormal, LinearNormal, Particles, Scene, Wall


def _dataclass_dump(obj) -> str:
    """What the generated dataclass repr printed: every field's repr."""
    return ", ".join(f"{f.name}={getattr(obj, f.name)!r}" for f in fields(obj))


def _scene(n=200, dim=3):
    rng = np.random.default_rng(0)
    edge = 20e-3
    x = rng.uniform(1e-3, edge - 1e-3, (n, dim))
    r = rng.uniform(0.4e-3, 0.5e-3, n)
    walls = (Wall((0.0,) * (dim - 1) + (1.0,), 0.0),)
    return Scene(
        Particles(r, x, density=2500.0),
        Contact(HertzNormal(7e10, 0.25, restitution=0.8), Friction(0.5)),
        Domain(lo=(0.0,) * dim, hi=(edge,) * dim, periodic=(True,) * (dim - 1) + (False,)),
        walls=walls,
        gravity=(0.0,) * (dim - 1) + (-9.81,),
        seed=7,
    )


def test_scene_repr_is_short_with_units():
    sc = _scene()
    text = repr(sc)
    assert len(_dataclass_dump(sc)) > 10_000  # the arrays, before
    assert len(text) < 500 and len(text.splitlines()) <= 5, text
    assert text.startswith("Scene: 3D, 200 spheres, radius 0.0004")
    assert "hertz E = 7e+10 Pa, nu = 0.25, e_n = 0.8; friction mu = 0.5" in text
    assert "cell 0.02 x 0.02 x 0.02 m, periodic xy" in text
    # the solid fraction is the particles' volume over the cell's
    phi = float(re.search(r"solid fraction ([0-9.e-]+)", text).group(1))
    want = np.sum(4 / 3 * np.pi * sc.particles.radius**3) / 0.02**3
    assert abs(phi / want - 1) < 1e-3
    assert "1 wall (fixed); gravity (0, 0, -9.81) m/s^2; seed 7" in text
    two = repr(Scene(Particles([1.0, 1.0], [[2.0, 2.0], [5.0, 5.0]], mass=1.0),
                     Contact(LinearNormal(1e3)), Domain(lo=(0, 0), hi=(10, 10))))  # fmt: skip
    assert two.splitlines()[0].startswith("Scene: 2D, 2 disks") and "linear k = 1000 N/m" in two


def test_card_repr_one_line_per_entry_with_si_units_and_flags():
    b = CardBuilder("sand", dim=3, source="campaign.nc")
    b.add("friction_angle", 0.5123456789, 0.01, model="mohr-coulomb")
    b.add("cohesion", 120.0, None)
    b.add("particle_density", 2650.0, 0.0)
    card = b.build()
    bad = Parameter(0.0, 0.0, "Pa", quality={"flags": {"degenerate": "every fit degenerate"}})
    zero = Parameter(0.01, 0.1, quality={"flags": {"consistent_with_zero": "0.01 +- 0.1"}})
    card = card.with_parameters(cohesion=bad, mu_r=zero)
    text = repr(card)
    lines = text.splitlines()
    assert lines[0] == "MaterialCard 'sand': 4 entries, 1 invalid (cohesion)"
    assert len(lines) == 5 and len(text) < 500, text
    assert any(re.fullmatch(r"  friction_angle += 0\.5123 \+- 0\.01 rad  \(mohr-coulomb\)", ln)
               for ln in lines), text  # fmt: skip
    assert "particle_density = 2650 +- 0 kg/m^3" in text
    assert "cohesion" in lines[1] and lines[1].endswith("INVALID: degenerate")
    assert lines[3].startswith("  mu_r") and lines[3].endswith("flags: consistent_with_zero")
    # a large card is cut with a count of the rest
    many = card.with_parameters(**{f"p{k:02d}": Parameter(float(k)) for k in range(40)})
    tail = repr(many).splitlines()
    assert len(tail) == 1 + many.REPR_ROWS + 1 and tail[-1].startswith("  ... 19 more")


def test_fit_result_repr_has_the_parameters_not_the_data():
    rng = np.random.default_rng(1)
    s3 = np.linspace(1e3, 5e4, 400)
    s1 = s3 * 3.0 + 2e3 + rng.normal(0, 150.0, s3.size)
    r = fits.fit_mohr_coulomb(s3, s1, sigma=150.0)
    text = repr(r)
    assert len(_dataclass_dump(r)) > 5_000
    assert len(text) < 400 and len(text.splitlines()) <= 2 + len(r.params), text
    assert text.startswith(f"FitResult {r.name}: {r.formula}\n  400 points, reduced chi2 = ")
    assert "success" in text
    for k, v in r.params.items():
        assert f"  {k} = {v:.4g}" in text


def test_simulation_repr_states_time_steps_and_pressure():
    """The scene's lines and the run's state; on the kernel of tests/test_cg_dem.py."""
    from dem_helpers import lattice_packing, periodic_scene

    from dem.simulation import Simulation

    rng = np.random.default_rng(2)
    r, x, v, box = lattice_packing(2, (6, 4), rng, overlap=5e-3, speed=0.01)
    sim = Simulation(periodic_scene(r, x, v, box, e=0.5))
    sim.run(20)
    text = repr(sim)
    lines = text.splitlines()
    assert lines[0].startswith(f"Simulation of a Scene: 2D, {len(r)} disks")
    assert len(lines) <= 6 and len(text) < 700, text
    state = lines[-1]
    assert f"after 20 steps of dt = {sim.dt:.4g} s (t_c = {sim.t_c:.4g} s)" in state
    assert f"t = {20 * sim.dt:.4g} s" in state
    p = np.trace(sim.stress()) / 2
    assert p > 0 and f"pressure {p:.4g} N/m (compression > 0)" in state
