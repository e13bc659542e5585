"""The compiled Mohr-Coulomb return mapping against the vectorised NumPy reference.

Both implement the same return (de Souza Neto, Peric & Owen 2008, section 8.2): the
compiled kernel must reproduce the reference's stresses, plastic strains, tangents and
return types to round-off (1e-12 relative) on trial strains that reach every return type,
for Mohr-Coulomb (associated and not) and Tresca, with repeated principal values.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from continuum.elastoplastic import MohrCoulomb
from continuum.elastoplastic.material import _tensor

K, G, C = 2e7, 1e7, 1e4
PHI = math.radians(30.0)


def _trial_strains(rng, n=3000):
    """Random strains (elastic to deep in the apex region) and strains with repeated
    principal values: no shear and two or three equal normal strains."""
    e = rng.normal(size=(n, 4)) * 2e-3 - np.array([1, 1, 1, 0]) * rng.uniform(
        -1e-3, 3e-3, size=(n, 1)
    )
    m = 300
    r = rng.normal(size=(m, 2)) * 2e-3
    rep = np.zeros((4 * m, 4))
    rep[:m, [0, 1, 2]] = r[:, [0, 0, 1]]  # e_xx = e_yy, in-plane degenerate
    rep[m : 2 * m, [0, 1, 2]] = r[:, [0, 1, 0]]  # e_xx = e_zz
    rep[2 * m : 3 * m, [0, 1, 2]] = r[:, [1, 0, 0]]  # e_yy = e_zz
    rep[3 * m :, [0, 1, 2]] = r[:, [0, 0, 0]]  # isotropic
    # an in-plane pair with e_zz equal to one in-plane principal strain
    th = rng.uniform(0, math.pi, m)
    pair = np.zeros((m, 4))
    c2, s2 = np.cos(th) ** 2, np.sin(th) ** 2
    pair[:, 0] = r[:, 0] * c2 + r[:, 1] * s2
    pair[:, 1] = r[:, 0] * s2 + r[:, 1] * c2
    pair[:, 3] = 2.0 * (r[:, 0] - r[:, 1]) * np.sin(th) * np.cos(th)
    pair[:, 2] = r[:, 0]
    return np.concatenate([e, rep, pair])


def _reference_kinds(mc, eps, eps_p):
    w = np.linalg.eigvalsh(_tensor(eps - eps_p, 0.5))[:, ::-1]
    st = (K - 2 * G / 3) * w.sum(1)[:, None] + 2 * G * w
    return mc.principal_return(st)[2]


def _rel(a, b, scale):
    """Largest per-point difference relative to the point's scale."""
    n = a.shape[0]
    return (np.abs(a - b).reshape(n, -1).max(axis=1) / scale).max()


@pytest.mark.parametrize(
    "phi, psi, kinds",
    [
        (PHI, PHI, {0, 1, 2, 3, 4}),
        (PHI, 0.0, {0, 1, 2, 3, 4}),
        (PHI, math.radians(10.0), {0, 1, 2, 3, 4}),
        (0.0, 0.0, {0, 1, 2, 3}),
    ],
    ids=["MC-associated", "MC-psi0", "MC-psi10", "Tresca"],
)
def test_compiled_return_map_equals_the_numpy_reference(phi, psi, kinds):
    mc = MohrCoulomb(K, G, C, phi, psi)
    rng = np.random.default_rng(17)
    eps = _trial_strains(rng)
    n = len(eps)
    eps_p = rng.normal(size=(n, 4)) * 2e-4  # a plastic history shifts the trial
    alpha = rng.uniform(0.0, 1e-3, n)
    sig, D, ep, al, kind = mc._return_map_kinds(eps, eps_p, alpha)
    sig0, D0, ep0, al0 = mc._return_map_numpy(eps, eps_p, alpha)
    assert set(np.unique(kind)) == kinds
    np.testing.assert_array_equal(kind, _reference_kinds(mc, eps, eps_p))
    s_scale = np.abs(sig0).max(axis=1) + C
    e_scale = np.abs(eps - eps_p).max(axis=1)
    assert _rel(sig, sig0, s_scale) < 1e-12
    # tangents relative to the point's own (zero at the apex: then the elastic modulus)
    assert _rel(D, D0, np.maximum(np.abs(D0).max(axis=(1, 2)), K)) < 1e-12
    assert _rel(ep, ep0, e_scale) < 1e-12
    assert _rel(al, al0, e_scale) < 1e-12
    # the points with repeated principal strains (the degenerate branch of the spectral
    # derivative) reach plastic returns too
    assert len(set(np.unique(kind[n - 1500 :])) - {0}) >= 2
