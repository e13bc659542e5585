"""Building a material card (contract 4) from fits.

:data:`PARAMETERS` lists the names the continuum solver asks for, with their units (2D and
3D) and meaning; :class:`CardBuilder` collects values with standard errors, the model and
data they came from and their range of validity, and builds a
:class:`~constitutive.card.MaterialCard`.
"""

from __future__ import annotations

import datetime as _dt
import math
from typing import Any

import numpy as np

from constitutive.card import CardError, MaterialCard, Parameter

# name: (units in 2D, units in 3D, description). Angles are stored in rad (a card loaded with
# "deg" is converted, see constitutive.units); 2D stresses are forces per unit length (N/m)
# and 2D densities masses per unit area (kg/m^2) of disks of unit thickness.
PARAMETERS: dict[str, tuple[str, str, str]] = {
    "youngs_modulus": ("N/m", "Pa", "Young's modulus (from K and G; areal in 2D)"),
    "poisson_ratio": ("1", "1", "Poisson's ratio (from K and G; 2D: (K-G)/(K+G))"),
    "bulk_modulus": ("N/m", "Pa", "bulk modulus K = dp/d(tr eps) at the reference pressure"),
    "shear_modulus": (
        "N/m",
        "Pa",
        "shear modulus G = d(s1-s3)/d(e1-e3)/2 at the reference pressure",
    ),
    "cohesion": ("N/m", "Pa", "Mohr-Coulomb cohesion c of the peak envelope"),
    "friction_angle": ("rad", "rad", "peak friction angle (Mohr-Coulomb)"),
    "friction_angle_critical": ("rad", "rad", "critical-state (residual) friction angle"),
    "dilatancy_angle": ("rad", "rad", "dilatancy angle at the peak, sin(psi) = -de_V/de_D"),
    "mu_s": ("1", "1", "mu(I): quasi-static friction coefficient"),
    "mu_2": ("1", "1", "mu(I): friction coefficient at large I"),
    "I_0": ("1", "1", "mu(I): inertial number scale"),
    "beta_s": ("1", "1", "rate of the stress-anisotropy law d s_D/d e_D = beta_s (s_max - s_D)"),
    "s_max": ("1", "1", "maximal deviatoric stress fraction of the stress-anisotropy law"),
    "beta_F": (
        "1",
        "1",
        "rate of the structural-anisotropy law dA/d e_D = beta_F (A_max - A), fitted to the "
        "FABRIC anisotropy A = 2 (F1 - F_d)/tr F of all force-carrying contacts (time-series "
        "variable 'anisotropy'), not the lecture's stiffness anisotropy C2 - C1",
    ),
    "A_max": (
        "1",
        "1",
        "saturation value of the FABRIC anisotropy 2 (F1 - F_d)/tr F in the structural-"
        "anisotropy law (dimensionless; not the stiffness anisotropy C2 - C1 of the moduli)",
    ),
    "c0": (
        "N/m",
        "Pa",
        "cohesion of the limit k1/k2 -> 0, kc -> inf in c = c0 (1-k1/k2)/(1+k2/kc)",
    ),
    "particle_density": (
        "kg/m^2",
        "kg/m^3",
        "density of the grains' material (2D: mass per unit area of a disk)",
    ),
    "particle_diameter": ("m", "m", "mean particle diameter"),
    "solid_fraction": (
        "1",
        "1",
        "solid volume (2D: area) fraction of the initial state; bulk density = "
        "solid_fraction x particle_density",
    ),
    **{
        f"{w}_volumetric_strain": (
            "1",
            "1",
            f"volumetric strain tr(eps) (compression positive) "
            f"at the {at} of the reference tests, from their start{tail}",
        )
        for w, at, tail in (
            ("peak", "peak of the stress ratio", ""),
            ("critical", "critical state", ": negative for a dilating (dense) sample"),
        )
    },
    # the incremental model d sigma_V = f (E de_V + A de_D), d sigma_D = f (A de_V + B
    # (1 - s_D/s_max) de_D), f = (sigma_V/p_ref)^n (constitutive.incremental)
    **{
        f"incremental_{q}": (("N/m", "Pa") if stress else ("1", "1"))
        + (f"incremental model: {desc}",)
        for q, stress, desc in (
            ("E", True, "volumetric modulus E at p_ref"),
            (
                "A",
                True,
                "coupling A at p_ref (A > 0: dilation under shear, e_V compression positive)",
            ),
            ("B", True, "deviatoric modulus B at p_ref"),
            ("s_max", False, "saturation s_max of B (1 - s_D/s_max)"),
            ("exponent", False, "pressure exponent n of f"),
            (
                "reference_pressure",
                True,
                "p_ref of f (mean initial pressure of its training tests)",
            ),
        )
    },
    # the friction-angle map phi(mu, mu_r) = phi_0 + (phi_inf + dphi_r (1 - exp(-mu_r/mu_rc))
    # - phi_0) (1 - exp(-mu/mu_c)) of the peak (and, suffix _critical, the critical state)
    **{
        name + sfx: (u, u, f"friction-angle map{what}: {desc}")
        for sfx, what in (("", " (peak)"), ("_critical", " (critical state)"))
        for name, u, desc in (
            ("phi_0", "rad", "friction angle of frictionless particles, phi(mu = 0)"),
            ("phi_inf", "rad", "saturation of phi for mu >> mu_c without rolling resistance"),
            ("mu_c", "1", "contact friction scale of the saturation"),
            ("dphi_r", "rad", "growth of the saturation with rolling resistance"),
            ("mu_rc", "1", "rolling-resistance scale of that growth"),
        )
    },
    # auxiliary parameters of pressure- and state-dependent laws
    "reference_pressure": ("N/m", "Pa", "reference pressure p0 of the moduli power laws"),
    "bulk_modulus_exponent": ("1", "1", "n in K = K(p0) (p/p0)^n"),
    "shear_modulus_exponent": ("1", "1", "n in G = G(p0) (p/p0)^n"),
}


def quality(flags: dict[str, str] | None = None, **numbers) -> dict[str, Any]:
    """An entry's quality record: ``{"valid": bool, "flags": {code: why}, **numbers}``.

    ``valid`` is False when a flag of :data:`constitutive.card.BLOCKING` is set.
    """
    from constitutive.card import BLOCKING

    flags = dict(flags or {})
    return {"valid": not any(k in BLOCKING for k in flags), "flags": flags, **numbers}


def _float(v) -> float | None:
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


def _validity(validity: dict[str, Any] | None) -> dict[str, list[float]]:
    out = {}
    for k, v in (validity or {}).items():
        a = np.asarray(v, dtype=float).ravel()
        a = a[np.isfinite(a)]
        if a.size:
            out[str(k)] = [float(a.min()), float(a.max())]
    return out


def jsonable(obj):
    """Convert numpy scalars/arrays (nested in dicts and lists) to plain JSON types."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


class CardBuilder:
    """Collect fitted parameters and build a :class:`MaterialCard`.

    Parameters
    ----------
    name : str
        Name of the card.
    dim : int
        2 or 3: chooses the units of :data:`PARAMETERS` (stresses N/m and densities kg/m^2
        in 2D).
    source : str
        Default ``source`` of the entries (e.g. the campaign file name).
    """

    def __init__(self, name: str = "material", dim: int = 3, source: str = ""):
        if dim not in (2, 3):
            raise CardError(f"dim must be 2 or 3, got {dim!r}")
        self.name, self.dim, self.source = name, dim, source
        self.parameters: dict[str, Parameter] = {}
        self.micro: dict[str, Any] = {}
        self.provenance: dict[str, Any] = {}

    def units(self, name: str) -> str:
        return PARAMETERS[name][0 if self.dim == 2 else 1]

    def add(
        self,
        name: str,
        value,
        stderr=None,
        *,
        units: str | None = None,
        model: str = "",
        source: str | None = None,
        validity: dict | None = None,
        description: str | None = None,
        replace: bool = True,
        quality: dict | None = None,
    ) -> CardBuilder:
        """Add one parameter; units and description default to :data:`PARAMETERS`.

        A name not in :data:`PARAMETERS` needs explicit ``units`` and ``description``.
        ``replace=False`` keeps an existing entry. ``quality`` is the entry's
        ``{"valid": ..., "flags": {...}}`` (see :func:`quality`).
        """
        if name in self.parameters and not replace:
            return self
        if name not in PARAMETERS and (units is None or description is None):
            raise CardError(
                f"parameter {name!r} is not a known card name: give units and description"
            )
        v = _float(value)
        if v is None:
            shown = "none" if value is None else repr(float(value))  # not a DataArray's repr
            raise CardError(f"parameter {name!r}: value {shown} is not a finite number")
        self.parameters[name] = Parameter(
            value=v,
            stderr=_float(stderr),
            units=units if units is not None else self.units(name),
            model=model,
            source=self.source if source is None else source,
            validity=_validity(validity),
            description=description if description is not None else PARAMETERS[name][2],
            quality=jsonable(quality or {}),
        )
        return self

    def add_fit(self, name: str, fit, param: str | None = None, **kw) -> CardBuilder:
        """Add parameter ``param`` (default ``name``) of a :class:`FitResult` as ``name``.

        The entry's quality is the fit's judgement of that parameter
        (:meth:`~constitutive.fitting.FitResult.assess`).
        """
        p = param or name
        kw.setdefault("model", f"{fit.name}: {fit.formula}")
        kw.setdefault("quality", fit.assess(p))
        return self.add(name, fit.params[p], fit.stderr.get(p), **kw)

    def build(self) -> MaterialCard:
        prov = {
            "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
            **jsonable(self.provenance),
        }
        prov.setdefault("package_version", _version())
        return MaterialCard(dict(self.parameters), jsonable(self.micro), prov, self.name)


def _version() -> str:
    from constitutive import __version__

    return __version__
