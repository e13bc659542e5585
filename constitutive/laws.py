"""The macroscopic laws as plain functions of arrays.

These are what the fits fit, and what ``continuum`` calls.

Every function is a pure, vectorised callable; its parameters are keyword arguments with the
same names as in the fits and the material card. Stresses are positive in compression and in
SI units (Pa in 3D, N/m in 2D); angles are in radians; strains are dimensionless and positive
in compression.
"""

from __future__ import annotations

import numpy as np


def exponential_approach(strain, beta, q_max, q_0=0.0):
    """Integrated anisotropy law: the solution of ``dq/de_D = beta (q_max - q)``.

    ``q(e_D) = q_max - (q_max - q_0) exp(-beta e_D)``; with ``q_0 = 0`` this is the lecture's
    ``1 - q/q_max = exp(-beta e_D)``. Used for the deviatoric stress fraction ``s_D``
    (``beta_s``, ``s_max``) and the structural anisotropy ``A`` (``beta_F``, ``A_max``).

    Parameters
    ----------
    strain : array_like
        Deviatoric strain ``e_D`` (dimensionless, positive in compression), measured from the
        start of the deviatoric loading.
    beta : float
        Rate of approach (dimensionless: per unit deviatoric strain).
    q_max : float
        Asymptotic (maximal) value.
    q_0 : float
        Value at ``e_D = 0``.
    """
    strain = np.asarray(strain, dtype=float)
    return q_max - (q_max - q_0) * np.exp(-beta * strain)


def mu_of_I(inertial_number, mu_s, mu_2, I_0):
    """The mu(I) rheology: ``mu = mu_s + (mu_2 - mu_s) / (1 + I_0 / I)``.

    Parameters
    ----------
    inertial_number : array_like
        ``I = gamma_dot d / sqrt(p / rho_p)`` (dimensionless, > 0).
    mu_s : float
        Quasi-static friction coefficient (the limit I -> 0).
    mu_2 : float
        Limit of the friction coefficient at large I.
    I_0 : float
        Inertial number at which mu is half-way between mu_s and mu_2.
    """
    inertial_number = np.asarray(inertial_number, dtype=float)
    return mu_s + (mu_2 - mu_s) / (1.0 + I_0 / inertial_number)


def mohr_coulomb_major(minor, cohesion, friction_angle):
    """Major principal stress at failure for a given minor one (Mohr-Coulomb).

    The envelope ``tau = c + sigma tan(phi)`` touching the Mohr circle of ``(s1, s3)`` is the
    same as ``(s1 - s3)/2 = c cos(phi) + (s1 + s3)/2 sin(phi)`` (the s-t form), i.e.::

        s1 = 2 c cos(phi) / (1 - sin(phi)) + s3 (1 + sin(phi)) / (1 - sin(phi))

    Parameters
    ----------
    minor : array_like
        Minor principal stress ``s3`` (compression positive; Pa, or N/m in 2D).
    cohesion : float
        ``c``, same units as the stress.
    friction_angle : float
        ``phi`` in radians, ``0 <= phi < pi/2``.
    """
    minor = np.asarray(minor, dtype=float)
    s = np.sin(friction_angle)
    return 2.0 * cohesion * np.cos(friction_angle) / (1.0 - s) + minor * (1.0 + s) / (1.0 - s)


def mohr_coulomb_tensile_strength(cohesion, friction_angle):
    """Uniaxial tensile strength of the Mohr-Coulomb envelope (no tension cut-off).

    The Mohr circle through ``s1 = 0`` and ``s3 = -T`` touches ``tau = c + sigma tan(phi)``
    for ``T = 2 c cos(phi) / (1 + sin(phi))`` (:func:`mohr_coulomb_major` with ``s1 = 0``
    solved for ``s3``). Returned positive (a tensile stress, of the units of ``c``); measured
    tensile strengths of granular solids are usually below it (the envelope curves
    towards tension).
    """
    s = np.sin(friction_angle)
    return 2.0 * np.asarray(cohesion, dtype=float) * np.cos(friction_angle) / (1.0 + s)


def cohesion_law(k1_over_k2, kc_over_k2, c0):
    """Macroscopic cohesion of the adhesive elasto-plastic contact law.

    ``c = c0 (1 - k1/k2) / (1 + k2/kc)``, with ``k1`` the loading, ``k2`` the (maximal)
    un/reloading and ``kc`` the adhesive ("cohesion") stiffness of the contact law. ``c0`` is
    the cohesion of the limit ``k1/k2 -> 0`` (fully plastic contacts) and ``kc -> infinity``
    (infinitely stiff adhesion); it is a stress (Pa in 3D, N/m in 2D) and scales like the
    contact adhesion force over the particle size (``f_a / d`` in 2D, ``f_a / d^2`` in 3D).
    ``kc_over_k2 = 0`` (no adhesion) gives ``c = 0``.
    """
    k1 = np.asarray(k1_over_k2, dtype=float)
    kc = np.asarray(kc_over_k2, dtype=float)
    with np.errstate(divide="ignore"):
        return c0 * (1.0 - k1) * kc / (kc + 1.0)


def saturating(x, phi_0, phi_inf, x_c):
    """Saturating growth ``phi_0 + (phi_inf - phi_0) (1 - exp(-x/x_c))``.

    Used for the friction angle against the contact friction ``mu`` (``x_c = mu_c``): it
    grows linearly from ``phi_0`` (frictionless particles) with slope
    ``(phi_inf - phi_0)/mu_c`` and saturates at ``phi_inf`` for ``mu >> mu_c``.
    """
    x = np.asarray(x, dtype=float)
    return phi_0 + (phi_inf - phi_0) * (1.0 - np.exp(-x / x_c))


def friction_map(mu, mu_r, phi_0, phi_inf, mu_c, dphi_r, mu_rc):
    """Friction angle against sliding friction ``mu`` and rolling resistance ``mu_r``.

    ``phi = phi_0 + (phi_inf(mu_r) - phi_0) (1 - exp(-mu/mu_c))`` with a saturation level
    that itself grows and saturates with rolling resistance:
    ``phi_inf(mu_r) = phi_inf + dphi_r (1 - exp(-mu_r/mu_rc))``. Without sliding friction
    rolling resistance has no effect (frictionless particles slide instead of rolling).
    Angles in radians; ``mu``, ``mu_r`` dimensionless.
    """
    mu = np.asarray(mu, dtype=float)
    mu_r = np.asarray(mu_r, dtype=float)
    top = phi_inf + dphi_r * (1.0 - np.exp(-mu_r / mu_rc))
    return phi_0 + (top - phi_0) * (1.0 - np.exp(-mu / mu_c))


def power_law(pressure, q0, n, p0=1.0):
    """Pressure dependence of a modulus: ``q = q0 (p/p0)^n`` (``p0`` a fixed reference)."""
    pressure = np.asarray(pressure, dtype=float)
    return q0 * (pressure / p0) ** n


def state_dependence(volume_fraction, pressure, q0, n_p, k_nu, p0=1.0, nu0=0.0):
    """State dependence of an anisotropy-law parameter: ``q0 (p/p0)^n_p exp(k_nu (nu - nu0))``.

    A power law in pressure and an exponential in volume fraction (linear in ``log q``, so a
    small change of ``nu`` is a relative change ``k_nu d nu``). ``p0`` and ``nu0`` are fixed
    references (the fits use the geometric mean pressure and the mean volume fraction of the
    data, which decorrelates ``q0`` from the exponents).
    """
    nu = np.asarray(volume_fraction, dtype=float)
    p = np.asarray(pressure, dtype=float)
    return q0 * (p / p0) ** n_p * np.exp(k_nu * (nu - nu0))


def elastic_constants(bulk_modulus, shear_modulus, dim):
    """Young's modulus and Poisson's ratio from the bulk and shear moduli.

    3D: ``E = 9KG/(3K+G)``, ``nu = (3K-2G)/(2(3K+G))``. 2D (areal moduli, stresses in N/m,
    ``p = tr(sigma)/2 = K tr(eps)``): ``E = 4KG/(K+G)``, ``nu = (K-G)/(K+G)``.
    """
    K, G = float(bulk_modulus), float(shear_modulus)
    if dim == 3:
        return 9 * K * G / (3 * K + G), (3 * K - 2 * G) / (2 * (3 * K + G))
    if dim == 2:
        return 4 * K * G / (K + G), (K - G) / (K + G)
    raise ValueError(f"dim must be 2 or 3, got {dim!r}")
