"""Elastic moduli of a DEM state: strain probes on the engine and the affine estimate.

This is the thin adapter between :mod:`micromacro.moduli` (which knows nothing of any DEM) and
:mod:`dem`; it takes a :class:`dem.simulation.Simulation` and uses its public methods only.

Probe protocol (:func:`dem_strain_probe`): every probe starts from the reference state (a copy
of the simulation, contact history included), deforms the periodic cell by the small strain ``e``
at a constant rate over ``ramp_steps`` steps (compression positive: ``L = -e / T``, so
``H -> exp(-e) H ~ (I - e) H``; a ramp, not a jump, because the tangential springs grow with the
relative velocity of the contacts), then relaxes at fixed cell until the kinetic energy is
below ``tol`` times the elastic energy (or ``max_steps``), and returns the virial stress.
Central differences of +-e then give the tangent stiffness ``C_ijkl = d sigma_ij / d e_kl``,
relaxed (non-affine) response included. The amplitude must be small against the strain at
which contacts open or slide (the default 1e-5 is; check by halving it) and large against the
residual stress fluctuations of the reference state (relax it first).
"""

from __future__ import annotations

import warnings

import numpy as np

from micromacro.moduli import affine_stiffness, isotropic_moduli, probe_stiffness


class ProbeNotRelaxedWarning(UserWarning):
    """A strain probe reached ``max_steps`` before its kinetic energy fell below ``tol``
    times the elastic energy: its stress, and so the moduli, are not the relaxed ones (on a
    soft disordered packing the shear modulus comes out too high, by 20 % measured on 400
    frictionless disks with the defaults)."""


def dem_strain_probe(
    sim, *, ramp_steps: int = 50, tol: float = 1e-8, max_steps: int = 20000, chunk: int = 200
):
    """A ``apply_strain(e) -> sigma`` callable for :func:`micromacro.moduli.probe_stiffness`.

    The callable's attribute ``relaxation`` lists, per call, ``(steps, ratio, relaxed)``:
    the relaxation steps run, the final (kinetic + rotational) / elastic energy ratio and
    whether it fell below ``tol`` (else ``max_steps`` stopped it).

    Parameters
    ----------
    sim : dem.simulation.Simulation
        The reference state (periodic in every direction, no cell deformation running).
    ramp_steps : int
        Steps over which the strain is applied.
    tol : float
        Relaxation stops when kinetic + rotational energy < ``tol`` x elastic energy.
    max_steps : int
        Upper bound of relaxation steps per probe.
    chunk : int
        Steps between convergence checks.
    """
    if not all(sim.scene.domain.periodic_flags):
        raise ValueError("strain probes need a cell periodic in every direction")
    ref = sim.copy_state()
    d = sim.dim

    def elastic_energy():
        # only a scale for the stopping rule [J]
        c = sim.contacts()
        overlap = np.clip(c["overlap"], 0, None)
        kn = sim.contact_stiffness()["normal"]  # the linear k, or Luding's k1
        if kn is not None:
            return 0.5 * kn * float(np.sum(overlap**2))
        # Hertz (k depends on the overlap): E = 2/5 f_n delta per contact, f_n the normal force
        branch = c["branch"]
        f_n = np.einsum("ca,ca->c", c["force"], branch) / np.linalg.norm(branch, axis=1)
        return 0.4 * float(np.sum(np.abs(f_n) * overlap))

    def apply_strain(e):
        e = np.asarray(e, float)
        if e.shape != (d, d):
            raise ValueError(f"strain must be ({d}, {d}), got {e.shape}")
        sim.restore_state(ref)
        sim.set_velocity_gradient(-e / (ramp_steps * sim.dt))
        sim.run(ramp_steps, chunk=ramp_steps)
        sim.set_velocity_gradient(np.zeros((d, d)))
        done, ratio = 0, float("inf")
        while done < max_steps:
            sim.run(chunk, chunk=chunk)
            done += chunk
            ek = sim.kinetic_energy() + sim.rotational_energy()
            ratio = ek / max(elastic_energy(), 1e-300)
            if ratio <= tol:
                break
        apply_strain.relaxation.append((done, float(ratio), bool(ratio <= tol)))
        out = sim.stress()
        return 0.5 * (out + out.T)

    apply_strain.relaxation = []
    return apply_strain


def dem_affine_stiffness(sim) -> np.ndarray:
    """Affine (Voigt) stiffness tensor ``C_ijkl`` from the contacts of ``sim`` [Pa; N/m in 2D].

    Uses the contact law's normal stiffness ``k_n`` (linear law; k2max for Luding's) and the
    tangential ``k_t`` of the sliding spring (0 without friction), on the pair contacts of the
    last recorded step.
    """
    c = sim.contacts()
    pair = c["j"] >= 0
    touching = pair & (c["overlap"] > 0)
    k = sim.contact_stiffness()
    if k["unloading"] is None:
        raise ValueError("the affine estimate here needs a linear normal law (Hertz is not)")
    kn, kt = k["unloading"], k["tangential"]
    return affine_stiffness(c["branch"][touching], kn, kt, sim.volume)


def dem_moduli(sim, amplitude: float = 1e-5, **probe_options) -> dict:
    """Bulk and shear moduli of a DEM state by strain probes and by the affine estimate.

    Returns ``{"probe": C, "affine": C_aff, "K_probe", "G_probe", "K_affine", "G_affine",
    "probe_relaxed", "probe_energy_ratio"}`` (tensors (d, d, d, d); moduli in Pa, N/m in 2D;
    compression positive; ``probe_relaxed``: every probe relaxed below ``tol``,
    ``probe_energy_ratio``: the largest final kinetic / elastic energy ratio of the probes).
    ``probe_options`` go to :func:`dem_strain_probe` (``tol``, ``max_steps``, ...).

    Warns
    -----
    ProbeNotRelaxedWarning
        A probe ran ``max_steps`` without relaxing below ``tol``: the probed moduli are
        not the relaxed ones (raise ``max_steps``; on 400 frictionless disks C_xyxy fell
        by 17 % from the default 20,000 steps to 400,000 at ``tol = 1e-12``).
    """
    apply_strain = dem_strain_probe(sim, **probe_options)
    c_probe = probe_stiffness(apply_strain, sim.dim, amplitude)
    steps, ratios, relaxed = zip(*apply_strain.relaxation, strict=True)
    if not all(relaxed):
        tol = probe_options.get("tol", 1e-8)
        warnings.warn(
            f"dem_moduli: {relaxed.count(False)} of {len(relaxed)} strain probes ran "
            f"max_steps = {max(steps)} without relaxing to tol = {tol:g} (worst kinetic / "
            f"elastic energy ratio {max(ratios):.3g}): the probed moduli are not the relaxed "
            "ones; give a larger max_steps",
            ProbeNotRelaxedWarning,
            stacklevel=2,
        )
    c_aff = dem_affine_stiffness(sim)
    mp = isotropic_moduli(c_probe)
    ma = isotropic_moduli(c_aff)
    return {
        "probe": c_probe,
        "affine": c_aff,
        "K_probe": mp["bulk_modulus"],
        "G_probe": mp["shear_modulus"],
        "K_affine": ma["bulk_modulus"],
        "G_affine": ma["shear_modulus"],
        "probe_relaxed": all(relaxed),
        "probe_energy_ratio": max(ratios),
    }
