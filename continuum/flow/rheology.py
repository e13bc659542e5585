"""The mu(I) rheology, its well-posedness window, and the granular fluidity of Henann & Kamrin.

All functions are vectorised over numpy arrays and use SI units. Stresses (pressure P,
shear stress tau) are **positive in compression** (P > 0 in a confined granular layer);
the friction coefficient ``mu = tau / P`` is dimensionless.

mu(I) (Jop, Forterre & Pouliquen 2006)::

    mu(I) = mu_s + (mu_2 - mu_s) / (1 + I_0 / I),      I = gamma_dot d / sqrt(P / rho_s)

with ``rho_s`` the density of the grains (the card's ``particle_density``), ``d`` the particle
diameter and ``gamma_dot`` the shear rate, ``gamma_dot = sqrt(2 D:D)`` (so that simple
shear ``u_x(y)`` has ``gamma_dot = |du_x/dy|``).

Well-posedness (Barker, Schaeffer, Bohorquez & Gray 2015, J. Fluid Mech. 779, 794-818):
with ``nu = I mu'(I) / mu(I)`` the incompressible two-dimensional mu(I) equations are
linearly well-posed if and only if ::

    4 nu^2 - 4 nu + mu^2 (1 - nu / 2)^2 < 0

(equivalently ``4 nu (1 - nu) > mu^2 (1 - nu/2)^2``). The form quoted in some summaries,
``... + mu^2 (1 - nu/2) > 0``, has the wrong sign and lacks the square: it would call the
rate-independent Coulomb limit ``nu = 0`` well-posed, which it is not. The expression here is
re-derived in :func:`growth_rate_factor` from the frozen-coefficient linearisation (the
test-suite checks both against a finite-difference linearisation of the stress law).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "IllPosedError",
    "NoSteadyFlowError",
    "MuI",
    "growth_rate_factor",
]


class IllPosedError(RuntimeError):
    """The solution entered a range of inertial numbers where mu(I) is ill-posed.

    Attributes
    ----------
    window : tuple of float
        ``(I_1, I_2)``, the well-posed window of the rheology (``nan`` if there is none).
    observed : tuple of float
        ``(I_min, I_max)`` of the offending points of the solution.
    fraction : float
        Fraction of the flowing domain (by volume) that is ill-posed.
    """

    def __init__(self, message, window=(np.nan, np.nan), observed=(np.nan, np.nan), fraction=0.0):
        super().__init__(message)
        self.window = tuple(window)
        self.observed = tuple(observed)
        self.fraction = float(fraction)


class NoSteadyFlowError(ValueError):
    """No steady flowing solution exists (e.g. a plane steeper than tan(theta) = mu_2)."""


@dataclass(frozen=True)
class MuI:
    """The local mu(I) rheology of one material.

    Parameters
    ----------
    mu_s : float
        Static (quasi-static) friction coefficient, dimensionless, > 0.
    mu_2 : float
        Limiting friction coefficient at large I, dimensionless, > mu_s.
    I_0 : float
        Inertial number scale, dimensionless, > 0.
    density : float
        Density of the grains rho_s, kg/m3.
    particle_diameter : float
        Particle diameter d, m.
    """

    mu_s: float
    mu_2: float
    I_0: float
    density: float
    particle_diameter: float

    def __post_init__(self):
        for name in ("mu_s", "I_0", "density", "particle_diameter"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"mu(I) parameter {name!r} must be finite and > 0, got {v!r}")
        if not (np.isfinite(self.mu_2) and self.mu_2 > self.mu_s):
            raise ValueError(
                f"mu(I) parameter 'mu_2' must exceed mu_s={self.mu_s!r}, got {self.mu_2!r}"
            )

    @classmethod
    def from_card(cls, card) -> MuI:
        """Read ``mu_s, mu_2, I_0, particle_density, particle_diameter`` from a material card.

        ``density`` is the card's ``particle_density`` (of the grains, kg/m^3): the inertial
        number's ``rho_s``. The weight of the layer is the card's bulk density
        (:meth:`MaterialCard.bulk_density`, ``solid_fraction * particle_density``), read by
        :func:`continuum.flow.problems.solve`. A card that lacks any of them is refused by
        :meth:`MaterialCard.require`, which names every missing parameter.
        """
        p = card.require(
            "mu_s", "mu_2", "I_0", "particle_density", "particle_diameter", model="mu(I)"
        )
        return cls(p["mu_s"], p["mu_2"], p["I_0"], p["particle_density"], p["particle_diameter"])

    # --- the law -----------------------------------------------------------------------
    def mu(self, I):
        """Friction coefficient mu(I), dimensionless."""
        I = np.asarray(I, dtype=float)
        return self.mu_s + (self.mu_2 - self.mu_s) * I / (I + self.I_0)

    def dmu_dI(self, I):
        """Derivative mu'(I), dimensionless."""
        I = np.asarray(I, dtype=float)
        return (self.mu_2 - self.mu_s) * self.I_0 / (I + self.I_0) ** 2

    def mu_integral(self, I):
        """Primitive ``int_0^I mu(J) dJ`` (used for the dissipation potential)."""
        I = np.asarray(I, dtype=float)
        return self.mu_2 * I - (self.mu_2 - self.mu_s) * self.I_0 * np.log1p(I / self.I_0)

    def inertial_number(self, mu):
        """Inverse of mu(I): ``I(mu) = I_0 (mu - mu_s) / (mu_2 - mu)`` for mu_s < mu < mu_2.

        Returns 0 below mu_s and ``inf`` at or above mu_2.
        """
        mu = np.asarray(mu, dtype=float)
        with np.errstate(divide="ignore", invalid="ignore"):
            out = self.I_0 * (mu - self.mu_s) / (self.mu_2 - mu)
        out = np.where(mu <= self.mu_s, 0.0, out)
        return np.where(mu >= self.mu_2, np.inf, out)

    def nu(self, I):
        """``nu = I mu'(I) / mu(I)``, the logarithmic slope of mu(I)."""
        I = np.asarray(I, dtype=float)
        return I * self.dmu_dI(I) / self.mu(I)

    # --- Barker et al. (2015) ----------------------------------------------------------
    def barker_discriminant(self, I):
        """``4 nu^2 - 4 nu + mu^2 (1 - nu/2)^2``: negative where mu(I) is well-posed."""
        nu = self.nu(I)
        mu = self.mu(I)
        return 4 * nu**2 - 4 * nu + mu**2 * (1 - nu / 2) ** 2

    def is_well_posed(self, I):
        """Boolean mask: True where the 2D incompressible mu(I) equations are well-posed."""
        return self.barker_discriminant(I) < 0

    def well_posed_window(self) -> tuple[float, float]:
        """``(I_1, I_2)``: the interval of inertial numbers where mu(I) is well-posed.

        For this mu(I) the discriminant is positive at I -> 0 and I -> inf and has at most one
        negative interval. Returns ``(nan, nan)`` when mu(I) is ill-posed for every I.
        """
        from scipy.optimize import brentq

        logI = np.linspace(-12, 6, 3601) + np.log10(self.I_0)
        q = self.barker_discriminant(10.0**logI)
        neg = np.flatnonzero(q < 0)
        if neg.size == 0:
            return (np.nan, np.nan)
        f = lambda x: float(self.barker_discriminant(10.0**x))
        i, j = neg[0], neg[-1]
        lo = brentq(f, logI[i - 1], logI[i], xtol=1e-13) if i > 0 else -np.inf
        hi = brentq(f, logI[j], logI[j + 1], xtol=1e-13) if j + 1 < logI.size else np.inf
        return (10.0**lo, 10.0**hi)

    # --- granular fluidity (Henann & Kamrin 2013) ---------------------------------------
    def local_fluidity(self, mu, P):
        """Local fluidity ``g_loc = gamma_dot_loc(mu, P) / mu`` in 1/s.

        ``gamma_dot_loc = I(mu) sqrt(P / rho_s) / d`` with ``I(mu)`` the inverse of the card's
        mu(I); zero for mu <= mu_s. Above ``mu_c = mu_s + 0.9 (mu_2 - mu_s)`` the inverse is
        continued linearly (its slope at mu_c), so that iterates that overshoot mu_2 stay finite.

        Parameters
        ----------
        mu : array
            Friction coefficient tau/P, dimensionless.
        P : array
            Pressure (positive in compression), Pa.
        """
        return self._gloc(mu, P)[0]

    def _gloc(self, mu, P, smooth=0.0):
        """``g_loc`` and ``d g_loc / d mu`` (see :meth:`local_fluidity`).

        ``smooth > 0`` replaces ``max(mu - mu_s, 0)`` by the softplus
        ``smooth * log(1 + exp((mu - mu_s) / smooth))`` (a C-infinity switch for Newton).
        """
        mu = np.asarray(mu, dtype=float)
        dmu = self.mu_2 - self.mu_s
        xc = 0.9 * dmu
        scale = np.sqrt(np.maximum(P, 0.0) / self.density) / self.particle_diameter
        x = mu - self.mu_s
        if smooth > 0:
            t = x / smooth
            xp = smooth * np.logaddexp(0.0, t)
            dxp = 0.5 * (1 + np.tanh(0.5 * t))  # logistic function, overflow-free
        else:
            xp = np.maximum(x, 0.0)
            dxp = (x > 0).astype(float)
        xm = np.minimum(xp, xc)
        Ic = self.I_0 * xm / (dmu - xm)
        dIc = self.I_0 * dmu / (dmu - xm) ** 2
        over = xp > xc
        I = np.where(over, Ic + dIc * (xp - xc), Ic)
        dI = dIc * dxp
        mpos = np.maximum(mu, 1e-300)
        g = scale * I / mpos
        dg = scale * (dI / mpos - I / mpos**2)
        return g, dg

    def cooperativity_length(self, mu, A):
        """Henann-Kamrin cooperativity length ``xi = A d / sqrt(|mu - mu_s|)`` in m."""
        return A * self.particle_diameter / np.sqrt(np.abs(np.asarray(mu, float) - self.mu_s))

    def bagnold_inertial_number(self, angle):
        """I_theta with mu(I_theta) = tan(theta); raises NoSteadyFlowError outside (mu_s, mu_2)."""
        t = np.tan(angle)
        if not self.mu_s < t < self.mu_2:
            raise NoSteadyFlowError(
                f"no steady flow down a plane at angle={np.degrees(angle):.4g} deg: "
                f"tan(angle)={t:.4g} is outside (mu_s, mu_2)=({self.mu_s:.4g}, {self.mu_2:.4g})"
            )
        return float(self.inertial_number(t))


def growth_rate_factor(mu, nu, angle):
    """Dimensionless high-wavenumber growth factor F of a plane-wave perturbation.

    Frozen-coefficient linearisation of incompressible 2D mu(I) flow about a uniform simple
    shear (Barker et al. 2015): a perturbation ``exp(i k.x + lambda t)`` with wave vector at
    ``angle`` (rad) to the flow direction grows as ``lambda = -(k^2 eta / rho) F`` with ::

        F = 1 - (1 - nu) cos^2(2 angle) / (1 - a sin(2 angle)),   a = mu (1 - nu/2)

    The equations are well-posed iff ``F > 0`` for all angles; minimising over the angle gives
    the closed form in :meth:`MuI.barker_discriminant`.
    """
    a = mu * (1 - nu / 2)
    c, s = np.cos(2 * angle), np.sin(2 * angle)
    return 1 - (1 - nu) * c**2 / (1 - a * s)
