"""Synthetic contract-2 datasets with known laws: TEST AND DEMO DATA ONLY, not physics.

The generators here build campaign datasets (element-test time series stacked along sweep
dims, contract 2 of the design) whose macroscopic behaviour follows the laws of
:mod:`constitutive.laws` exactly, with known parameters (a :class:`SyntheticMaterial`) and
seeded noise. They exist to test the fits and to demonstrate ``micromacro fit`` end to end
without running a DEM campaign. Variables the fits do not use (energies, fabric,
coordination number) are filled with smooth plausible placeholders.

The biaxial test (2D; the triaxial analogue in 3D) is side-stress controlled: the minor
principal stress ``s3`` is held at the confining ``pressure`` of the sweep point and the
major direction (``y`` in 2D, ``z`` in 3D) is compressed. Along the deviatoric strain
``e_D = e1 - e3``:

* the deviatoric stress fraction ``s_D = (s1 - s3)/tr(sigma)`` follows the anisotropy law
  ``s_max (1 - exp(-beta_s e_D))`` up to the peak at ``e_D = 7/beta_s``, then softens
  exponentially (scale ``0.5/beta_s``) to its critical-state value;
* ``s_max`` is set by the Mohr-Coulomb peak of cohesion ``c`` (the cohesion law of
  ``k1/k2``, ``kc/k2``) and friction angle ``phi_peak(mu, mu_r)`` (the friction map) at
  ``s3``; the critical state by ``phi_cs(mu, mu_r)`` without cohesion;
* ``beta_s`` and ``beta_F`` depend on pressure and volume fraction by
  :func:`constitutive.laws.state_dependence`; ``A = A_max (1 - exp(-beta_F e_D))``;
* the volumetric strain starts with the elastic contraction ``de_V/de_D = 2G/(dK)`` and
  dilates at the stress-dilatancy angle ``sin(psi) = (sin phi_p - sin phi_cs)/(1 - sin phi_p
  sin phi_cs)`` at the peak, ceasing at the critical state. ``K = K0 (p/p0)^n_K``; the
  initial shear modulus follows from the law above: ``G = (d/2) s3 beta_s s_max``.

Every test ``k`` of a campaign (flat index over the sweep and the seeds) draws its noise from
``numpy.random.default_rng([seed, k])``.
"""

from __future__ import annotations

import itertools
import json
from dataclasses import asdict, dataclass

import numpy as np
import xarray as xr

from constitutive import laws
from contracts import TIMESERIES

SWEEPABLE = ("mu", "mu_r", "k1_over_k2", "kc_over_k2", "confining_pressure")


@dataclass(frozen=True)
class SyntheticMaterial:
    """Known macroscopic parameters of the synthetic material (SI; stresses N/m in 2D).

    Defaults describe a 2D frictional packing at confinements around 1e4 N/m.
    """

    # friction map, peak and critical state (rad)
    phi_0: float = 0.30
    phi_inf: float = 0.55
    mu_c: float = 0.15
    dphi_r: float = 0.10
    mu_rc: float = 0.05
    phi_cs_0: float = 0.25
    phi_cs_inf: float = 0.42
    mu_c_cs: float = 0.12
    dphi_r_cs: float = 0.05
    # cohesion law
    c0: float = 2000.0
    # anisotropy laws: beta = q0 (p/p0)^n exp(k_nu (nu - nu0))
    beta_s0: float = 60.0
    beta_s_n: float = -0.2
    beta_s_k: float = 10.0
    beta_F0: float = 40.0
    beta_F_n: float = -0.1
    beta_F_k: float = 0.0
    A_max0: float = 0.3
    A_max_n: float = 0.1
    p0: float = 1.0e4
    nu0: float = 0.82
    # volume fraction of the initial state: nu0 - dnu_mu (1 - exp(-mu/0.2)) + dnu_p log10(p/p0)
    dnu_mu: float = 0.04
    dnu_p: float = 0.005
    # bulk modulus K0 (p/p0)^n_K
    K0: float = 2.0e6
    n_K: float = 0.5
    # micro parameters when not swept
    mu: float = 0.5
    mu_r: float = 0.0
    k1_over_k2: float = 0.5
    kc_over_k2: float = 0.0
    confining_pressure: float = 1.0e4
    # particles (for inertial number and density)
    particle_density: float = 2000.0
    particle_diameter: float = 1.0e-3
    strain_rate: float = 1.0e-2

    def friction_angle(self, mu, mu_r):
        return laws.friction_map(
            mu, mu_r, self.phi_0, self.phi_inf, self.mu_c, self.dphi_r, self.mu_rc
        )

    def friction_angle_critical(self, mu, mu_r):
        return laws.friction_map(
            mu, mu_r, self.phi_cs_0, self.phi_cs_inf, self.mu_c_cs, self.dphi_r_cs, self.mu_rc
        )

    def cohesion(self, k1_over_k2, kc_over_k2):
        return laws.cohesion_law(k1_over_k2, kc_over_k2, self.c0)

    def volume_fraction(self, mu, pressure):
        return (
            self.nu0
            - self.dnu_mu * (1 - np.exp(-mu / 0.2))
            + self.dnu_p * np.log10(pressure / self.p0)
        )

    def beta_s(self, nu, pressure):
        return laws.state_dependence(
            nu, pressure, self.beta_s0, self.beta_s_n, self.beta_s_k, self.p0, self.nu0
        )

    def beta_F(self, nu, pressure):
        return laws.state_dependence(
            nu, pressure, self.beta_F0, self.beta_F_n, self.beta_F_k, self.p0, self.nu0
        )

    def A_max(self, pressure):
        return laws.power_law(pressure, self.A_max0, self.A_max_n, self.p0)

    def bulk_modulus(self, pressure):
        return laws.power_law(pressure, self.K0, self.n_K, self.p0)

    def s_max(self, point, dim):
        """Deviatoric stress fraction at the Mohr-Coulomb peak of a sweep point."""
        s3 = point["confining_pressure"]
        s1 = laws.mohr_coulomb_major(
            s3,
            self.cohesion(point["k1_over_k2"], point["kc_over_k2"]),
            self.friction_angle(point["mu"], point["mu_r"]),
        )
        return (s1 - s3) / (s1 + (dim - 1) * s3)

    def s_cs(self, point, dim):
        sp = np.sin(self.friction_angle_critical(point["mu"], point["mu_r"]))
        s3 = point["confining_pressure"]
        s1 = s3 * (1 + sp) / (1 - sp)
        return (s1 - s3) / (s1 + (dim - 1) * s3)

    def shear_modulus(self, point, dim):
        """Initial shear modulus ``G = (d/2) s3 beta_s s_max`` of a sweep point's test."""
        p = point["confining_pressure"]
        nu = self.volume_fraction(point["mu"], p)
        return 0.5 * dim * p * self.beta_s(nu, p) * self.s_max(point, dim)


def _attrs(units, long_name):
    return {"units": units, "long_name": long_name}


def _biaxial_series(mat, point, dim, n_time, strain_end, noise, spread, rng):
    """Arrays of one biaxial (2D) / triaxial (3D) test."""
    p = float(point["confining_pressure"])
    nu_start = mat.volume_fraction(point["mu"], p)
    f = 1.0 + spread * rng.standard_normal(3)  # realisation-to-realisation scatter
    beta = mat.beta_s(nu_start, p) * f[0]
    s_max = min(mat.s_max(point, dim) * f[1], 0.99)
    s_cs = min(mat.s_cs(point, dim), s_max)
    beta_F = mat.beta_F(nu_start, p) * f[2]
    A_max = mat.A_max(p)
    eD = np.linspace(0.0, strain_end, n_time)
    e_pk, e_soft = 7.0 / beta, 0.5 / beta
    rise = 1.0 - np.exp(-beta * eD)
    sD = np.where(
        eD <= e_pk,
        s_max * rise,
        s_cs + (s_max * (1 - np.exp(-7.0)) - s_cs) * np.exp(-(eD - e_pk) / e_soft),
    )
    # volumetric strain: elastic contraction, then dilation at the stress-dilatancy angle
    G = 0.5 * dim * p * beta * s_max
    K = mat.bulk_modulus(p)
    a = 2.0 * G / (dim * K)
    sin_p = np.sin(mat.friction_angle(point["mu"], point["mu_r"]))
    sin_c = np.sin(mat.friction_angle_critical(point["mu"], point["mu_r"]))
    sin_psi = max((sin_p - sin_c) / (1 - sin_p * sin_c), 0.0)
    psi_rate = np.where(eD <= e_pk, sin_psi * rise, sin_psi * np.exp(-(eD - e_pk) / e_soft))
    rate = a * np.exp(-beta * eD) - psi_rate
    eV = np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * np.diff(eD))])
    e1 = (eV + (dim - 1) * eD) / dim
    e3 = (eV - eD) / dim
    s3 = np.full(n_time, p)
    s1 = s3 * (1 + (dim - 1) * sD) / (1 - sD)
    stress = np.zeros((n_time, dim, dim))
    for k in range(dim - 1):
        stress[:, k, k] = s3
    stress[:, -1, -1] = s1
    stress = stress + noise * p * rng.standard_normal(stress.shape)
    stress = 0.5 * (stress + np.swapaxes(stress, 1, 2))
    strain = np.zeros((n_time, dim, dim))
    for k in range(dim - 1):
        strain[:, k, k] = e3
    strain[:, -1, -1] = e1
    tr = np.trace(stress, axis1=1, axis2=2)
    ev = np.linalg.eigvalsh(stress)
    dev = ev[:, -1] - ev[:, 0]
    A = A_max * (1 - np.exp(-beta_F * eD)) + 0.005 * rng.standard_normal(n_time)
    Z = 4.0 + 0.5 * np.exp(-beta * eD)
    fabric = np.zeros((n_time, dim, dim))
    for k in range(dim - 1):
        fabric[:, k, k] = Z / dim * (1 - A / 2)
    fabric[:, -1, -1] = Z / dim * (1 + (dim - 1) * A / 2)
    nu = nu_start * np.exp(eV)
    time = eD / mat.strain_rate
    inertial = mat.strain_rate * mat.particle_diameter / np.sqrt(p / mat.particle_density)
    return {
        "stress": stress,
        "strain": strain,
        "pressure": tr / dim,
        "volumetric_strain": eV,
        "deviatoric_strain": eD,
        "deviatoric_stress": dev,
        "deviatoric_stress_fraction": dev / tr,
        "volume_fraction": nu,
        "coordination_number": Z,
        "fabric": fabric,
        "anisotropy": A,
        "kinetic_energy": 1e-9 * p * np.ones(n_time),
        "rotational_energy": 1e-10 * p * np.ones(n_time),
        "elastic_energy": 0.5 * p**2 / K * (1 + sD) * np.ones(n_time),
        "dissipated_energy": np.cumsum(np.gradient(eD) * dev),
        "inertial_number": np.full(n_time, inertial),
        "_time": time,
    }


# the contract-2 variables a synthetic test holds (dims, units, long names: contracts.TIMESERIES)
_VARS = (
    "stress",
    "strain",
    "pressure",
    "volumetric_strain",
    "deviatoric_strain",
    "deviatoric_stress",
    "deviatoric_stress_fraction",
    "volume_fraction",
    "coordination_number",
    "fabric",
    "anisotropy",
    "kinetic_energy",
    "rotational_energy",
    "elastic_energy",
    "dissipated_energy",
    "inertial_number",
)


def _assemble(rows, sweep, seeds, dim, attrs):
    """Stack per-test dicts (in itertools.product order) into one dataset."""
    names = list(sweep) + ["seed"]
    shape = [len(v) for v in sweep.values()] + [len(seeds)]
    s_units = TIMESERIES["stress"].units(dim)
    axes = "xyz"[:dim]
    data = {}
    time = rows[0].pop("_time")
    for r in rows[1:]:
        r.pop("_time")
    for k in _VARS:
        arr = np.stack([r[k] for r in rows]).reshape(*shape, *rows[0][k].shape)
        data[k] = ([*names, *TIMESERIES[k].dims], arr, TIMESERIES[k].attrs(dim))
    coords = {
        k: (k, np.asarray(v, dtype=float), _attrs(_coord_units(k, s_units), k))
        for k, v in sweep.items()
    }
    coords["seed"] = ("seed", np.asarray(seeds, dtype=np.int64), _attrs("1", "realisation seed"))
    coords["time"] = ("time", time, TIMESERIES["time"].attrs(dim))
    coords["i"] = ("i", list(axes), {"long_name": "tensor row"})
    coords["j"] = ("j", list(axes), {"long_name": "tensor column"})
    return xr.Dataset(data, coords=coords, attrs=attrs)


def _coord_units(k, s_units):
    return s_units if k == "confining_pressure" else "1"


def biaxial_campaign(
    sweep: dict[str, list[float]],
    seeds=(0, 1, 2),
    material: SyntheticMaterial | None = None,
    dim: int = 2,
    n_time: int = 800,
    strain_end: float = 0.4,
    noise: float = 0.005,
    spread: float = 0.01,
) -> xr.Dataset:
    """A synthetic campaign of biaxial (2D) / triaxial (3D) tests (test and demo data).

    Parameters
    ----------
    sweep : dict
        Sweep dims and their values, any of ``mu``, ``mu_r``, ``k1_over_k2``, ``kc_over_k2``,
        ``confining_pressure`` (the minor principal stress, N/m in 2D, Pa in 3D). Unswept
        ones take the material's defaults.
    seeds : sequence of int
        Realisations per sweep point (a ``seed`` dim).
    material : SyntheticMaterial
        The known truth (default ``SyntheticMaterial()``).
    dim : int
        2 or 3.
    n_time : int
        Samples per test; ``deviatoric_strain`` runs linearly from 0 to ``strain_end``.
    noise : float
        Standard deviation of the stress-component noise relative to the confinement.
    spread : float
        Relative scatter of ``beta_s``, ``s_max``, ``beta_F`` between realisations.
    """
    material = material or SyntheticMaterial()
    unknown = set(sweep) - set(SWEEPABLE)
    if unknown:
        raise ValueError(f"cannot sweep {sorted(unknown)}; sweepable: {SWEEPABLE}")
    if dim not in (2, 3):
        raise ValueError(f"dim must be 2 or 3, got {dim!r}")
    base = {k: getattr(material, k) for k in SWEEPABLE}
    rows = []
    for k, combo in enumerate(itertools.product(*sweep.values(), seeds)):
        point = dict(base, **dict(zip(sweep, combo[:-1], strict=True)))
        rng = np.random.default_rng([int(combo[-1]), k])
        rows.append(_biaxial_series(material, point, dim, n_time, strain_end, noise, spread, rng))
    attrs = _provenance(
        "biaxial",
        material,
        sweep,
        seeds,
        dim,
        n_time=n_time,
        strain_end=strain_end,
        noise=noise,
        spread=spread,
    )
    return _assemble(rows, sweep, seeds, dim, attrs)


def simple_shear_campaign(
    inertial_numbers,
    seeds=(0, 1, 2),
    mu_s: float = 0.38,
    mu_2: float = 0.64,
    I_0: float = 0.28,
    pressure: float = 1.0e4,
    dim: int = 2,
    n_time: int = 200,
    noise: float = 0.02,
    material: SyntheticMaterial | None = None,
) -> xr.Dataset:
    """A synthetic campaign of simple-shear tests at imposed inertial numbers (test and demo data).

    The stress is ``sigma_xx = sigma_yy = p`` and ``sigma_xy = mu(t) p`` with ``mu(t)`` rising
    to the mu(I) value over the first fifth of the test; fluctuations of relative size
    ``noise`` on every component; ``inertial_number`` fluctuates by ``noise`` around the
    sweep value.
    """
    material = material or SyntheticMaterial()
    I = np.asarray(inertial_numbers, dtype=float)
    rows = []
    t = np.linspace(0.0, 1.0, n_time)
    for k, (Ik, seed) in enumerate(itertools.product(I, seeds)):
        rng = np.random.default_rng([int(seed), k])
        m = laws.mu_of_I(Ik, mu_s, mu_2, I_0) * (1 - np.exp(-t / 0.04))
        stress = np.zeros((n_time, dim, dim))
        for a in range(dim):
            stress[:, a, a] = pressure
        stress[:, 0, 1] = stress[:, 1, 0] = m * pressure
        stress = stress + noise * pressure * rng.standard_normal(stress.shape)
        stress = 0.5 * (stress + np.swapaxes(stress, 1, 2))
        gamma = t * 2.0
        strain = np.zeros((n_time, dim, dim))
        strain[:, 0, 1] = strain[:, 1, 0] = gamma / 2
        tr = np.trace(stress, axis1=1, axis2=2)
        ev = np.linalg.eigvalsh(stress)
        dev = ev[:, -1] - ev[:, 0]
        rows.append(
            {
                "stress": stress,
                "strain": strain,
                "pressure": tr / dim,
                "volumetric_strain": np.zeros(n_time),
                "deviatoric_strain": gamma,
                "deviatoric_stress": dev,
                "deviatoric_stress_fraction": dev / tr,
                "volume_fraction": np.full(n_time, 0.8 - 0.2 * Ik),
                "coordination_number": np.full(n_time, 3.5),
                "fabric": np.broadcast_to(np.eye(dim) * 3.5 / dim, (n_time, dim, dim)).copy(),
                "anisotropy": np.full(n_time, 0.1),
                "kinetic_energy": np.full(n_time, Ik**2 * pressure),
                "rotational_energy": np.full(n_time, 0.1 * Ik**2 * pressure),
                "elastic_energy": np.full(n_time, 1e-4 * pressure),
                "dissipated_energy": gamma * m * pressure,
                "inertial_number": Ik * (1 + noise * rng.standard_normal(n_time)),
                "_time": t,
            }
        )
    sweep = {"imposed_inertial_number": list(I)}
    attrs = _provenance(
        "simple_shear",
        material,
        sweep,
        seeds,
        dim,
        n_time=n_time,
        noise=noise,
        mu_s=mu_s,
        mu_2=mu_2,
        I_0=I_0,
        pressure=pressure,
    )
    return _assemble(rows, sweep, seeds, dim, attrs)


def _provenance(protocol, material, sweep, seeds, dim, **kw):
    from constitutive import __version__

    inp = {
        "protocol": protocol,
        "material": asdict(material),
        "sweep": {k: list(map(float, v)) for k, v in sweep.items()},
        "seeds": [int(s) for s in seeds],
        "dimension": dim,
        **kw,
    }
    return {
        "Conventions": "CF-1.10",
        "title": f"synthetic {protocol} campaign (test and demo data, not DEM)",
        "protocol": protocol,
        "dimension": dim,
        "particle_density": material.particle_density,
        "particle_diameter": material.particle_diameter,
        "package_version": __version__,
        "input": json.dumps(inp),
        "seed": json.dumps([int(s) for s in seeds]),
        "source": "constitutive.synthetic",
    }
