"""Moduli of a DEM state: strain probes on the engine against the affine estimate.

On a hexagonal lattice of equal disks every particle is a centre of symmetry, so the affine
deformation is the exact (relaxed) response: the probes through the DEM must give the affine
tensor. The hexagonal lattice is also isotropic in 2D: C_1111 = C_2222 = C_1122 + 2 C_1212.
"""

import numpy as np
import pytest

from dem.packing import lattice
from dem.scene import Contact, Domain, Friction, LinearNormal, Particles, Scene
from dem.simulation import Simulation
from micromacro.app.probes import dem_moduli
from micromacro.moduli import to_voigt


@pytest.mark.parametrize("mu", [None, 10.0, 0.0])
def test_probes_equal_affine_moduli_on_a_hexagonal_lattice(mu):
    """(mu = 0: a friction spring that slides at once carries no stiffness; the affine
    estimate once counted it.)"""
    spacing = 1e-3
    x, box = lattice("hexagonal", (6, 6), spacing)
    r = 0.5 * spacing * (1 + 1e-4)  # a small overlap: every lattice bond is a contact
    kn = 1e4
    fr = Friction(mu=mu, stiffness=0.5 * kn) if mu is not None else None
    scene = Scene(
        Particles(np.full(len(x), r), x, density=2500.0),
        Contact(LinearNormal(stiffness=kn, restitution=0.3), fr),
        Domain(lo=(0.0, 0.0), hi=tuple(box)),
    )
    sim = Simulation(scene)
    sim.run(10)
    m = dem_moduli(sim, amplitude=1e-6, tol=1e-12, max_steps=4000)
    cp, ca = to_voigt(m["probe"]), to_voigt(m["affine"])
    assert len(sim.contacts()["i"]) == 3 * len(x)  # six neighbours each
    np.testing.assert_allclose(cp, ca, rtol=2e-3, atol=2e-3 * np.abs(ca).max())
    # isotropy of the hexagonal lattice
    assert ca[0, 0] == pytest.approx(ca[1, 1], rel=1e-9)
    assert ca[0, 0] == pytest.approx(ca[0, 1] + 2 * ca[2, 2], rel=1e-9)
    assert m["K_probe"] == pytest.approx(m["K_affine"], rel=2e-3)
    assert m["G_probe"] == pytest.approx(m["G_affine"], rel=2e-3)
    assert m["probe_relaxed"] and m["probe_energy_ratio"] <= 1e-12


def test_a_probe_that_does_not_relax_is_reported():
    """A probe stopped by max_steps before its energy ratio fell below tol gives moduli that
    are not the relaxed ones: dem_moduli warns (ProbeNotRelaxedWarning, naming max_steps,
    tol and the ratio) and says so in its result. An undamped lattice never relaxes."""
    from micromacro.app.probes import ProbeNotRelaxedWarning

    spacing = 1e-3
    x, box = lattice("hexagonal", (6, 6), spacing)
    r = 0.5 * spacing * (1 + 1e-4)
    scene = Scene(
        Particles(np.full(len(x), r), x, density=2500.0),
        Contact(LinearNormal(stiffness=1e4, restitution=0.3)),
        Domain(lo=(0.0, 0.0), hi=tuple(box)),
    )
    sim = Simulation(scene)
    sim.run(10)
    with pytest.warns(ProbeNotRelaxedWarning, match=r"max_steps = 200 without relaxing"):
        m = dem_moduli(sim, amplitude=1e-6, tol=1e-30, max_steps=200)
    assert not m["probe_relaxed"] and m["probe_energy_ratio"] > 1e-30
