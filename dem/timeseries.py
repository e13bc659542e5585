"""The element-test time series (contract 2 of DESIGN.md), sampled from a running DEM.

Every sample is computed from the engine's state: the stress is the engine's virial
(:meth:`dem.simulation.Simulation.stress`, kinetic + contact, the same routine the servos use),
the structure from its contact network (:meth:`~dem.simulation.Simulation.contacts`).

Definitions (stress and strain positive in compression; principal values sorted
``s1 >= ... >= s_d``):

* strain: Hencky strain of the cell (or of the walled box) relative to the start of the test,
  ``eps = -1/2 ln(F F^T)`` with ``F = H H0^-1``; ``volumetric_strain = tr eps = -ln(V/V0)``;
  ``deviatoric_strain = e1 - e_d`` (the notes' ``eps_zz - eps_xx`` in the biaxial eigen-system).
* ``pressure = tr(sigma)/d``; ``deviatoric_stress = s1 - s_d`` (notes: ``dev sigma = sigma_zz -
  sigma_xx``); ``deviatoric_stress_fraction s_D = (s1 - s_d) / tr sigma``: in 2D exactly the
  notes' ``(sigma_1 - sigma_2)/(sigma_1 + sigma_2)`` (= sin of the mobilised friction angle);
  in 3D the biaxial-box form ``(sigma_zz - sigma_xx)/tr sigma`` in the eigen-system.
* rattlers (:func:`rattlers`): particles with fewer than ``k_min`` force-carrying contacts,
  removed iteratively (a removed particle's contacts no longer count for its partners); wall
  contacts count. ``k_min`` follows the contact law of the scene at the sample
  (:func:`rattler_min_contacts`): ``d + 1`` without friction, ``2`` with Coulomb friction
  (mu > 0); the dataset's attr ``rattler_min_contacts`` records it.
* ``coordination_number = 2 C / N`` over force-carrying particle-particle contacts; the
  ``_nonrattler`` variant counts only contacts and particles that are not rattlers.
* ``fabric F = <n (x) n>`` over ALL force-carrying particle-particle contacts (n the unit
  branch vector; tr F = 1), ``fabric_nonrattler`` the same over the contacts between
  non-rattlers (zeros, and anisotropy NaN, when there is no such contact);
  ``anisotropy a = 2 (F1 - F_d) / tr F`` (and ``anisotropy_nonrattler`` of
  ``fabric_nonrattler``): in 2D the Rothenburg-Bathurst
  ``a`` of ``P(theta) = (1 + a cos 2(theta - theta_a)) / 2 pi``; in 3D ``2/5`` of the
  amplitude ``a`` of ``P(n) = (1 + a (3 cos^2 theta - 1)/2) / 4 pi``. This is the *fabric*
  (contact-direction) anisotropy; the lecture's stiffness anisotropy ``A = C2 - C1`` comes
  from the moduli (:func:`micromacro.moduli.anisotropy_moduli`) and is not in the series.
* ``inertial_number I = gamma_dot d_mean sqrt(rho / p)`` with ``gamma_dot = sqrt(2 dev D : dev
  D)``, D the mean rate of deformation over the interval before the sample (1/s), rho the
  particle density, p the pressure (NaN where p <= 0).
* energies [J, in 2D as in 3D: a 2D system's forces are N and its masses kg]: translational
  (peculiar) and rotational kinetic energy, elastic energy stored in the contacts, energy
  dissipated since the start of the run.

Every variable's dims, ``units`` and ``long_name`` come from the one table of the contract,
:data:`contracts.TIMESERIES`.
"""

from __future__ import annotations

import json
import math

import numpy as np
import xarray as xr

from contracts import TIMESERIES, ContractError, same_units, validate
from dem import __version__

# the variables, their dims, units (2D and 3D) and long names: the one table of contract 2
VARIABLES = TIMESERIES.variables


def is_frictional(contact) -> bool:
    """Whether a contact law (:class:`dem.scene.Contact`) resists sliding: Coulomb friction
    with a static coefficient mu > 0 (rolling and torsion resistance need friction)."""
    fr = getattr(contact, "friction", None)
    return fr is not None and float(fr.mu) > 0.0


def rattler_min_contacts(dim: int, frictional: bool) -> int:
    """Fewest force-carrying contacts of a particle in mechanical equilibrium.

    * frictionless (normal forces only, every force through the centre): ``dim + 1``, the
      fewest repulsive normal forces in general position that balance with none of them
      zero (they must not lie in a half-space) -- the rattler rule of frictionless jamming
      (O'Hern, Silbert, Liu, Nagel, Phys. Rev. E 68, 011306 (2003));
    * frictional (mu > 0): ``2``. One contact force cannot balance (force balance makes it
      zero); two can, equal and opposite along the line through both contact points, when
      that line lies inside both Coulomb cones. Rolling or torsion resistance does not lower
      this. This is the rule of Thornton's mechanical coordination number
      ``Z_m = (2C - N_1)/(N - N_0 - N_1)``, which leaves out the particles with zero or one
      contact (C. Thornton, Geotechnique 50(1), 43-53 (2000)). The frictionless rule applied
      to a frictional packing cascades: sheared at mu = 0.5 the 2D network (Z ~ 3.1) is
      removed entirely.
    """
    return 2 if frictional else int(dim) + 1


def rattlers(
    i, j, n_particles: int, dim: int, frictional: bool = False, k_min: int | None = None
) -> np.ndarray:
    """Rattler mask: particles with fewer than ``k_min`` contacts, removed iteratively.

    Parameters
    ----------
    i, j : (C,) int arrays
        Force-carrying contacts (``j < 0``: a wall; it counts for ``i`` only).
    n_particles, dim : int
    frictional : bool
        The contact law has Coulomb friction (:func:`is_frictional`); sets the default
        ``k_min`` = :func:`rattler_min_contacts` (``2`` frictional, ``dim + 1`` frictionless).
    k_min : int, optional
        Override the threshold (>= 1).

    Returns
    -------
    (N,) bool, True for rattlers. A removed particle's contacts no longer count for its
    partners (in equilibrium a rattler's contacts carry no force), so the rule is iterated
    until no particle falls below ``k_min``.
    """
    kmin = rattler_min_contacts(dim, frictional) if k_min is None else int(k_min)
    if kmin < 1:
        raise ValueError(f"k_min = {k_min!r}: must be >= 1")
    i = np.asarray(i, np.int64)
    j = np.asarray(j, np.int64)
    alive = np.ones(i.size, bool)
    rat = np.zeros(n_particles, bool)
    pp = j >= 0
    while True:
        z = np.bincount(i[alive], minlength=n_particles)
        z += np.bincount(j[alive & pp], minlength=n_particles)
        new = (z < kmin) & ~rat
        if not new.any():
            return rat
        rat |= new
        alive &= ~rat[i]
        alive &= ~(pp & rat[np.where(pp, j, 0)])


def fabric_tensor(branch: np.ndarray, dim: int) -> np.ndarray:
    """``<n (x) n>`` of the unit branch vectors (zeros when there is no contact)."""
    if len(branch) == 0:
        return np.zeros((dim, dim))
    n = branch / np.linalg.norm(branch, axis=1, keepdims=True)
    return np.einsum("ca,cb->ab", n, n) / len(n)


def anisotropy(F: np.ndarray) -> float:
    """``2 (F1 - F_d) / tr F`` from the principal values of the fabric (see module doc);
    NaN for a fabric without contacts (zero trace), where no direction is defined."""
    tr = np.trace(F)
    if not tr > 0:
        return float("nan")
    ev = np.linalg.eigvalsh(0.5 * (F + F.T))
    return float(2.0 * (ev[-1] - ev[0]) / tr)


def hencky_strain(F: np.ndarray) -> np.ndarray:
    """Compression-positive Hencky strain ``-1/2 ln(F F^T)`` of a deformation gradient."""
    B = F @ F.T
    w, V = np.linalg.eigh(0.5 * (B + B.T))
    return -0.5 * (V * np.log(w)) @ V.T


def deviator_measure(t: np.ndarray) -> float:
    """Largest minus smallest principal value of a symmetric tensor."""
    ev = np.linalg.eigvalsh(0.5 * (t + t.T))
    return float(ev[-1] - ev[0])


class Recorder:
    """Collects contract-2 samples from a simulation.

    Parameters
    ----------
    sim : Simulation
        The run; the reference state (strain zero, dissipated energy offset) is its state now.
    box : callable or None
        For the walled box: ``box(sim) -> (edges (d,) [m])`` of the region between the walls;
        then the volume and strain are those of the box and the stress is the engine's
        virial rescaled to the box volume. None: the periodic cell ``sim.H``.
    density : float
        Particle density [kg/m^3; kg/m^2 in 2D] for the inertial number.
    extra : dict
        ``name -> (units, long_name)`` of extra scalar variables given to :meth:`observe`.
    """

    def __init__(self, sim, box=None, density: float | None = None, extra: dict | None = None):
        self.d = sim.dim
        self.box = box
        self.N = sim.N
        self.pvol = (
            math.pi * sim.radius**2 if self.d == 2 else 4.0 / 3.0 * math.pi * sim.radius**3
        ).sum()
        self.d_mean = 2.0 * float(np.mean(sim.radius))
        self.density = (
            float(density)
            if density is not None
            else float(np.mean(sim.mass) / (self.pvol / self.N))
        )
        self.extra = dict(extra or {})
        self.H0 = self._cell(sim)
        self.H_prev = self.H0.copy()
        self.t_prev = sim.time
        self.diss0 = sim.energies()["dissipated"] if sim.features.ENERGY else 0.0
        self.rows: list[dict] = []

    def _cell(self, sim) -> np.ndarray:
        if self.box is None:
            return sim.H.copy()
        return np.diag(np.asarray(self.box(sim), float))

    def stress(self, sim) -> np.ndarray:
        """The engine's virial stress, over the box volume for walled samples."""
        sig = sim.stress()
        if self.box is not None:
            sig = sig * sim.volume / float(np.prod(self.box(sim)))
        return sig

    def observe(self, sim, **extra) -> dict:
        """Append one sample of the current state (the contacts of the last recorded step)."""
        d = self.d
        H = self._cell(sim)
        V = float(abs(np.linalg.det(H)))
        sig = self.stress(sim)
        sig = 0.5 * (sig + sig.T)
        eps = hencky_strain(H @ np.linalg.inv(self.H0))
        tr = float(np.trace(sig))
        p = tr / d
        q = deviator_measure(sig)
        c = sim.contacts()
        fn = np.linalg.norm(c["force"], axis=1) if len(c["i"]) else np.zeros(0)
        carry = fn > 0
        ci, cj, br = c["i"][carry], c["j"][carry], c["branch"][carry]
        kmin = rattler_min_contacts(d, is_frictional(sim.scene.contact))
        rat = rattlers(ci, cj, self.N, d, k_min=kmin)
        pp = cj >= 0
        n_pp = int(pp.sum())
        nr = pp & ~rat[ci] & ~rat[np.where(pp, cj, 0)]
        n_nr = int((~rat).sum())
        F = fabric_tensor(br[pp], d)
        F_nr = fabric_tensor(br[nr], d)
        dt = sim.time - self.t_prev
        if dt > 0:
            Hm = 0.5 * (H + self.H_prev)
            Lm = (H - self.H_prev) @ np.linalg.inv(Hm) / dt
            D = 0.5 * (Lm + Lm.T)
            D -= np.trace(D) / d * np.eye(d)
            rate = math.sqrt(2.0 * float(np.sum(D * D)))
        else:
            rate = float("nan")
        inert = rate * self.d_mean * math.sqrt(self.density / p) if p > 0 else float("nan")
        en = sim.energies() if sim.features.ENERGY else {}
        row = {
            "time": sim.time,
            "stress": sig,
            "strain": eps,
            "pressure": p,
            "volumetric_strain": -math.log(V / float(abs(np.linalg.det(self.H0)))),
            "deviatoric_strain": deviator_measure(eps),
            "deviatoric_stress": q,
            "deviatoric_stress_fraction": q / tr if tr != 0 else float("nan"),
            "volume_fraction": self.pvol / V,
            "coordination_number": 2.0 * n_pp / self.N,
            "coordination_number_nonrattler": 2.0 * int(nr.sum()) / n_nr if n_nr else 0.0,
            "rattler_fraction": float(rat.mean()),
            "fabric": F,
            "anisotropy": anisotropy(F),
            "fabric_nonrattler": F_nr,
            "anisotropy_nonrattler": anisotropy(F_nr),
            "kinetic_energy": sim.kinetic_energy(),
            "rotational_energy": sim.rotational_energy(),
            "elastic_energy": en.get("elastic", float("nan")),
            "dissipated_energy": en.get("dissipated", float("nan")) - self.diss0,
            "inertial_number": inert,
            "strain_rate": rate,
            "volume": V,
            "rattler_min_contacts": kmin,  # an attribute of the dataset, not a variable
        }
        for k in self.extra:
            row[k] = extra.get(k, float("nan"))
        self.rows.append(row)
        self.H_prev = H
        self.t_prev = sim.time
        return row

    @property
    def last(self) -> dict:
        return self.rows[-1]

    def series(self, name: str) -> np.ndarray:
        return np.array([r[name] for r in self.rows])

    def to_dataset(self, attrs: dict | None = None) -> xr.Dataset:
        """The samples as a contract-2 dataset, validated (dims, units and long names from
        :data:`contracts.TIMESERIES`; an extra variable that the table lists takes the
        table's attributes, and its declared units must agree with them)."""
        d = self.d
        axes = list("xyz"[:d])
        present = self.rows[0].keys() if self.rows else ()
        data = {}
        for name, spec in VARIABLES.items():
            if name == "time" or name in self.extra or name not in present:
                continue
            arr = np.array([r[name] for r in self.rows], float)
            data[name] = (spec.dims_for(d), arr, spec.attrs(d))
        for name, (units, ln) in self.extra.items():
            arr = np.array([r[name] for r in self.rows], float)
            dims = ("time", "i", "j") if arr.ndim == 3 else ("time",)
            var_attrs = {"units": units, "long_name": ln}
            if name in VARIABLES:
                var_attrs = VARIABLES[name].attrs(d)
                if not same_units(units, var_attrs["units"]):
                    raise ContractError(
                        f"{name}: the protocol declares units {units!r}, "
                        f"contract 2 has {var_attrs['units']!r} in {d}D"
                    )
            data[name] = (dims, arr, var_attrs)
        coords = {
            "time": ("time", self.series("time"), VARIABLES["time"].attrs(d)),
            "i": ("i", axes, {"long_name": "tensor row"}),
            "j": ("j", axes, {"long_name": "tensor column"}),
        }
        base = {
            "Conventions": "CF-1.10",
            "title": "micromacro element-test time series",
            "source": f"micromacro dem {__version__}",
            "package_version": __version__,
            "dimension": d,
            "stress_sign": "compression positive",
            "volume_note": (
                "in 2D volumes are areas (m2), densities kg m-2, masses kg, forces N, "
                "stresses N m-1, energies J"
            ),
        }
        kk = sorted({r["rattler_min_contacts"] for r in self.rows if "rattler_min_contacts" in r})
        if kk:
            base["rattler_min_contacts"] = kk[0] if len(kk) == 1 else json.dumps(kk)
            base["rattler_rule"] = (
                "fewer than rattler_min_contacts force-carrying contacts, iteratively: "
                "d + 1 frictionless, 2 with Coulomb friction (mu > 0)"
            )
        for k, v in (attrs or {}).items():
            base[k] = json.dumps(v) if isinstance(v, dict | list | tuple) else v
        ds = xr.Dataset(data, coords=coords, attrs=base)
        validate(ds, TIMESERIES)
        return ds
