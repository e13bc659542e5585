"""Sound propagation checks at benchmark size (the ``wave`` protocol, ``micromacro.waves``).

1. ``chain``: a pre-compressed chain of disks, the frequency-space diagram of sigma_xx and its
   ridge against omega = 2 sqrt(k/m) |sin(k a / 2)|; the travel time against N_L t_c.
2. ``lattice``: the triangular lattice (2D) and the fcc crystal (3D), P and S pulses: the
   long-wavelength phase speed against sqrt(C_xxxx / rho) and sqrt(C_xyxy / rho) of the
   lattice's closed-form elastic constants and of the toolkit's affine moduli.
3. ``packing``: a frictionless disordered packing (2D) tiled along x: P and S speeds against
   sqrt((K + G) / rho) and sqrt(G / rho) (2D: the P-wave modulus is K + G) from the probed
   (relaxed) and the affine moduli (micromacro.app.probes.dem_moduli), and against
   sqrt(C_xxxx / rho), sqrt(C_xyxy / rho) of the probed tensor.
4. ``poly``: weakly polydisperse triangular lattices (radii r (1 + Delta a u)): the power
   spectrum of sigma_xx at a station and its fraction above half the chain's largest
   frequency, against Delta a.
5. ``transmission``, ``packing3d``, ``sgap``, ``sgap_relax``: see their docstrings.
6. ``s3d_waves``: why the 3D packing's S wave ran at half the probed speed (the tiled
   sample's instability, the source's rattler, the amplitude, the polarisation) and the P
   and S speeds of the sample minimised as a whole against its own probed moduli (about 15
   min). ``s3d_probe`` (not run by default, about an hour): the probe of the quenched cell
   against its relaxation steps. ``s3d_protocol`` (not run by default, about 10 min): the
   same packing through the protocol alone (``relax = 1500``: its minimiser on the tiled
   sample), P and S speeds and the relaxed sample's force balance.

Writes ``benchmarks/results/waves.json`` (every number), ``waves.md`` (the tables),
``waves_chain.png`` and ``waves_polydispersity.png``. ``--quick``: toy sizes (seconds).

    python benchmarks/bench_waves.py            # ~10 min on one core
    python benchmarks/bench_waves.py --parts chain lattice
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
import time
from pathlib import Path

import numpy as np

from dem.protocols import parse
from dem.protocols.drivers import Driver
from dem.protocols.wave import force_imbalance, minimise
from micromacro.moduli import affine_stiffness
from micromacro.waves import (
    arrival_time,
    chain_dispersion,
    dispersion_ridge,
    layer_displacement,
    line_fields,
    lock_in,
    mode_frequency,
    power_spectrum,
    space_time_power,
)

RESULTS = Path(__file__).resolve().parent / "results"
KEEP = None  #: --keep DIR: parts that support it save their raw arrays there
K2 = 1.0e5  # the scene default normal stiffness [N/m]
#: the predicted speeds of a packing's tables: (wave, isotropic probe, directional probe, affine)
PREDICTIONS = (
    ("P", "P_probe_isotropic", "P_probe_xxxx", "P_affine_isotropic"),
    ("S", "S_probe_isotropic", "S_probe_xyxy", "S_affine_isotropic"),
)


def run_wave(cfg: dict, workdir: Path, points_per_layer: int = 2, across: int = 1, width=None):
    """Run the wave protocol with a trajectory; returns (timeseries, line fields, driver)."""
    out = workdir / f"run{len(list(workdir.iterdir()))}"
    drv = Driver(parse({**cfg, "type": "wave", "trajectory": True}), out_dir=out)
    t0 = time.perf_counter()
    ds = drv.run()
    t_dem = time.perf_counter() - t0
    n = cfg.get("layers", 64)
    if cfg.get("geometry") == "packing":
        n = int(round(ds.attrs["sample_length"] / ds.attrs["mean_diameter"]))
    t0 = time.perf_counter()
    if width is None:
        width = 0.5 * ds.attrs.get("layer_spacing", ds.attrs["mean_diameter"])
    f = line_fields(out / "trajectory.nc", points_per_layer * n, width=width, across=across)
    ds.attrs["time_dem_s"] = t_dem
    ds.attrs["time_cg_s"] = time.perf_counter() - t0
    return ds, f, drv


def component(f, pol: str):
    return f["stress"].sel(i="x", j="x" if pol == "P" else "y").values


def long_wave_speed(f, pol: str, nk: int = 3):
    """Phase speed omega/k of the ridge at the nk smallest wavenumbers [m/s], their mean,
    and the frequency bin over omega at the first of them."""
    P = space_time_power(component(f, pol), f["time"].values, f["x"].values)
    r = dispersion_ridge(P)
    k = r["wavenumber"].values[:nk]
    c = r.values[:nk] / k
    dw = float(np.diff(P["angular_frequency"].values)[0])
    return c, float(dw / r.values[0])


# --------------------------------------------------------------------------------- chain
def part_chain(work, quick):
    layers, dur, nout = (32, 40.0, 160) if quick else (64, 120.0, 600)
    cfg = dict(geometry="chain", layers=layers, duration=dur, outputs=nout, mu=0.0)
    cfg.update(dimension=2, distribution="monodisperse")
    ds, f, _ = run_wave(cfg, work, points_per_layer=2)
    a, m, tc = ds.attrs["layer_spacing"], ds.attrs["mean_mass"], ds.attrs["contact_time"]
    sxx = component(f, "P")
    P = space_time_power(sxx, f["time"].values, f["x"].values)
    ridge = dispersion_ridge(P)
    k = ridge["wavenumber"].values
    exact = chain_dispersion(k, K2, m, a)
    dw = float(np.diff(P["angular_frequency"].values)[0])
    t = f["time"].values
    n = np.arange(4, layers // 2 - 1, 2)
    ta = np.array([arrival_time(sxx[:, 2 * j], t, 0.25) for j in n])
    slope = float(np.polyfit(n, ta, 1)[0])
    res = {
        "layers": layers,
        "duration_tc": dur,
        "frames": nout + 1,
        "frequency_bin_over_omega_max": dw / (2 * math.sqrt(K2 / m)),
        "ridge_error_max_over_bin": float(np.max(np.abs(ridge.values - exact)) / dw),
        "ridge_error_max_over_omega_max": float(
            np.max(np.abs(ridge.values - exact)) / (2 * math.sqrt(K2 / m))
        ),
        "travel_time_per_layer_over_tc": slope / tc,
        "travel_time_per_layer_expected_over_tc": math.sqrt(m / K2) / tc,
        "coordination_min": float(ds["coordination_number"].values.min()),
        "time_dem_s": ds.attrs["time_dem_s"],
        "time_cg_s": ds.attrs["time_cg_s"],
    }
    return res, (P, ridge, a, m, f, sxx)


def plot_chain(data, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    P, ridge, a, m, f, sxx = data
    w0 = math.sqrt(K2 / m)
    fig, ax = plt.subplots(1, 3, figsize=(13, 4))
    om = P["angular_frequency"].values / w0
    ka = P["wavenumber"].values * a
    sel = om >= 0
    img = np.log10(P.values[sel] + 1e-30 * P.values.max())
    ax[0].pcolormesh(ka, om[sel], img, shading="auto", vmin=img.max() - 6, cmap="magma")
    kk = np.linspace(ka.min(), ka.max(), 400)
    ax[0].plot(kk, 2 * np.abs(np.sin(kk / 2)), "c--", lw=0.8, label="2 |sin(ka/2)|")
    ax[0].set(xlabel="k a", ylabel="omega / sqrt(k_n/m)", title="frequency-space diagram")
    ax[0].set_ylim(0, 2.5)
    ax[0].legend(loc="upper right", fontsize=8)
    k = ridge["wavenumber"].values
    ax[1].plot(k * a, ridge.values / w0, "o", ms=3, label="ridge of the CG sigma_xx")
    kk = np.linspace(0, k.max() * a, 400)
    ax[1].plot(kk, 2 * np.abs(np.sin(kk / 2)), "k-", lw=0.8, label="closed form")
    ax[1].set(xlabel="k a", ylabel="omega / sqrt(k_n/m)", title="dispersion relation")
    ax[1].legend(fontsize=8)
    t = f["time"].values
    for j in (4, 8, 16):
        s = power_spectrum(sxx[:, 2 * j], t)
        ax[2].semilogy(s["angular_frequency"] / w0, s.values, lw=0.8, label=f"station {j} a")
    ax[2].axvline(2, color="k", lw=0.5)
    ax[2].set_xlim(0, 4.5)
    ax[2].set(xlabel="omega / sqrt(k_n/m)", ylabel="PSD of sigma_xx", title="station spectra")
    ax[2].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


# ------------------------------------------------------------------------------- lattice
def lattice_constants(dim):
    """C_xxxx / (rho c0^2) and C_xyxy / (rho c0^2), c0 = a sqrt(k_n/m), of the frictionless
    nearest-neighbour lattices (central springs, affine = exact on a Bravais lattice):
    triangular 9/8 and 3/8, fcc (cube axes) 1 and 1/2."""
    return (9 / 8, 3 / 8) if dim == 2 else (1.0, 0.5)


def part_lattice(work, quick):
    rows = []
    dims = (2,) if quick else (2, 3)
    for dim in dims:
        for pol in ("P", "S"):
            layers, dur, nout = (24, 30.0, 120) if quick else (64, 120.0, 480)
            cfg = dict(geometry="lattice", layers=layers, cross=3 if dim == 2 else 2)
            cfg.update(duration=dur, outputs=nout, mu=0.0, polarisation=pol)
            cfg.update(dimension=dim, distribution="monodisperse")
            ds, f, drv = run_wave(cfg, work)
            a, m = ds.attrs["layer_spacing"], ds.attrs["mean_mass"]
            c0 = a * math.sqrt(K2 / m)
            rho = ds.attrs["sample_particles"] * m / drv.sim.volume
            c = drv.sim.contacts()
            pair = (c["j"] >= 0) & (c["overlap"] > 0)
            # frictionless: no tangential stiffness (mu = 0 caps the tangential force at 0)
            C = affine_stiffness(c["branch"][pair], K2, 0.0, drv.sim.volume)
            exact = lattice_constants(dim)[0 if pol == "P" else 1]
            cij = C[0, 0, 0, 0] if pol == "P" else C[0, 1, 0, 1]
            speeds, bin_rel = long_wave_speed(f, pol)
            spacing = a / math.sqrt(2) if dim == 3 else a  # between layers along x
            n = np.arange(4, layers // 2 - 1, 2)
            s = component(f, pol)
            t = f["time"].values
            ta = np.array([arrival_time(s[:, 2 * j], t, 0.25) for j in n])
            rows.append(
                {
                    "dimension": dim,
                    "lattice": "triangular" if dim == 2 else "fcc",
                    "polarisation": pol,
                    "particles": ds.attrs["sample_particles"],
                    "speed_closed_form_over_c0": math.sqrt(exact),
                    "speed_affine_over_c0": math.sqrt(cij / rho) / c0,
                    "speed_ridge_over_c0": [float(v / c0) for v in speeds],
                    "frequency_bin_over_omega_k1": bin_rel,
                    "front_speed_over_c0": float(spacing / np.polyfit(n, ta, 1)[0] / c0),
                    "travel_time_per_layer_over_tc": float(
                        np.polyfit(n, ta, 1)[0] / ds.attrs["contact_time"]
                    ),
                    "time_dem_s": ds.attrs["time_dem_s"],
                    "time_cg_s": ds.attrs["time_cg_s"],
                }
            )
            print(rows[-1], flush=True)
    return rows


# ------------------------------------------------------------------------------- packing
def part_packing(work, quick):
    from micromacro.app.probes import dem_moduli

    N, copies = (100, 3) if quick else (400, 4)
    # (duration [t_c], frames): the S wave is ~3.5x slower; its k1 needs ~600 t_c to be
    # resolved by three frequency bins
    runs = {"P": (40.0, 120), "S": (40.0, 120)} if quick else {"P": (150.0, 450), "S": (600.0, 600)}
    base = dict(dimension=2, N=N, mu=0.0, seed=1, geometry="packing", copies=copies)
    # the same preparation as the wave run (deterministic): moduli of the prepared cell
    drv = Driver(parse({**base, "type": "wave"}))
    sim, _ = drv.prepare()
    mod = dem_moduli(sim)
    vol = sim.volume
    rho = float(np.sum(sim.mass) / vol)
    out = {
        "particles_cell": N,
        "copies": copies,
        "volume_fraction": drv.info["prepared_volume_fraction"],
        "pressure": drv.info["prepared_pressure"],
        "bulk_density": rho,
    }
    for key in ("K_probe", "G_probe", "K_affine", "G_affine"):
        out[key] = mod[key]
    Cp = mod["probe"]
    pred = {
        "P_probe_isotropic": math.sqrt((mod["K_probe"] + mod["G_probe"]) / rho),
        "P_affine_isotropic": math.sqrt((mod["K_affine"] + mod["G_affine"]) / rho),
        "P_probe_xxxx": math.sqrt(Cp[0, 0, 0, 0] / rho),
        "S_probe_isotropic": math.sqrt(mod["G_probe"] / rho),
        "S_affine_isotropic": math.sqrt(mod["G_affine"] / rho),
        "S_probe_xyxy": math.sqrt(Cp[0, 1, 0, 1] / rho),
    }
    out["predicted_speed"] = pred
    d_mean = float(2 * np.mean(sim.radius))
    across = max(1, round(float(sim.H[1, 1]) / d_mean))  # lines one diameter apart
    for pol in ("P", "S"):
        dur, nout = runs[pol]
        cfg = {**base, "polarisation": pol, "duration": dur, "outputs": nout}
        ds, f, _ = run_wave(cfg, work, points_per_layer=1, across=across, width=d_mean)
        n = f.sizes["x"]  # one station per mean diameter
        j = np.arange(n // 8, 3 * n // 8 + 1)
        s = component(f, pol)
        ta = np.array([arrival_time(s[:, k], f["time"].values, 0.25) for k in j])
        x = f["x"].values[j] - f["x"].values[0]
        out[f"{pol}_front_speed"] = float(1.0 / np.polyfit(x, ta, 1)[0])
        speeds, bin_rel = long_wave_speed(f, pol)
        out[f"{pol}_speed_ridge"] = [float(v) for v in speeds]
        out[f"{pol}_frequency_bin_over_omega_k1"] = bin_rel
        out[f"{pol}_time_dem_s"] = ds.attrs["time_dem_s"]
        out[f"{pol}_time_cg_s"] = ds.attrs["time_cg_s"]
        print(pol, out[f"{pol}_front_speed"], out[f"{pol}_speed_ridge"], flush=True)
    return out


# ------------------------------------------------------------------- shared sample runs
def tiled_sample(cfg: dict):
    """The wave protocol's sample of ``cfg`` (prepared and tiled once): a Scene."""
    return Driver(parse({**cfg, "type": "wave"})).start().scene


def run_on(scene, cfg: dict, workdir: Path):
    """Run the wave protocol of ``cfg`` on a copy of the sample ``scene`` (no new
    preparation) with a trajectory; returns (timeseries, trajectory path)."""
    from dem.simulation import Simulation

    out = workdir / f"run{len(list(workdir.iterdir()))}"
    drv = Driver(parse({**cfg, "type": "wave", "trajectory": True}), out_dir=out)
    drv.start = lambda: Simulation(scene)
    return drv.run(), out / "trajectory.nc"


def mode_speeds(u, t, x, modes, c_max):
    """Phase speeds 2 pi f_n / k_n [m/s] of the spatial modes n of u (time, x), by
    :func:`mode_frequency` below the frequency of the speed ``c_max``."""
    L = x.size * (x[1] - x[0])
    return [mode_frequency(u, t, x, n, fmax=c_max * n / L) * L / n for n in modes]


# -------------------------------------------------------------------------- transmission
def part_transmission(work, quick):
    """Vibrating source: the amplitude at stations over the source's against frequency, for
    the chain (closed form: 1 below omega_max, exp(-kappa n) above) and a disordered 2D
    packing (P, slab-mean displacement)."""
    out = {"chain": [], "packing": []}
    layers = 64 if quick else 128
    ratios = (0.4, 0.8, 1.2) if quick else (0.2, 0.4, 0.6, 0.8, 0.9, 0.95, 1.05, 1.2, 1.5)
    stations = (1, 2, 4, 8) if quick else (1, 2, 4, 8, 16)
    base = dict(geometry="chain", layers=layers, mu=0.0, dimension=2)
    base.update(distribution="monodisperse", source="vibrating")
    spec = parse({**base, "type": "wave", "frequency": 1.0}).scene
    m = spec.density * math.pi * spec.radius**2
    tau = math.sqrt(m / K2)
    tc = math.pi * tau / math.sqrt(2)
    for r in ratios:
        f = r / (math.pi * tau)  # omega = r omega_max
        ramp = 3.0 if r < 1 else 16.0  # above the cut-off: a longer ramp leaks less below it
        ramp_t = ramp / f
        vg = math.sqrt(1 - r * r) if r < 1 else None
        # anything from the other side of the periodic chain arrives after (layers - n) tau
        # (the long-wave speed is the largest group speed)
        # (the protocol rounds the run down to whole sampling intervals: 10 % more)
        dur = 1.1 * (layers - max(stations)) * tau if vg else ramp_t + 40 * tau
        cfg = {**base, "frequency": f, "duration": dur / tc, "outputs": int(3 * dur / tau)}
        cfg["ramp"] = ramp
        ds, traj = run_on_fresh(cfg, work)
        u = layer_displacement(traj, layers)
        t, ux = u["time"].values, u.sel(spatial="x").values
        U = ds.attrs["source_displacement_amplitude"]
        row = {"omega_over_omega_max": r, "stations": list(stations), "ramp_cycles": ramp}

        def amp(n, t1, t2, ux=ux, t=t, f=f):
            t2 = min(t2, float(t[-1]))
            return lock_in(ux[:, n], t, f, t1, t2) if t2 > t1 + 1.0 / f else complex("nan")

        # after the ramp and the front (at the group speed), for at least a period
        A = np.array(
            [
                amp(n, ramp_t + (n * tau / vg + 8 * tau if vg else 4 * tau), (layers - n) * tau)
                for n in stations
            ]
        )
        row["amplitude"] = [float(abs(a) / U) for a in A]
        row["closed_form"] = [1.0 if r < 1 else math.exp(-2 * math.acosh(r) * n) for n in stations]
        if r < 1:  # the phase lag per site over the consecutive sites 0 ... 8, one window
            n = np.arange(0, 9)
            a8 = np.array([amp(j, ramp_t + 8 * tau / vg + 8 * tau, (layers - 8) * tau) for j in n])
            if np.all(np.isfinite(a8)):
                row["phase_per_site"] = float(np.polyfit(n, np.unwrap(np.angle(a8)), 1)[0])
            row["phase_per_site_closed_form"] = 2 * math.asin(r)
        row["coordination_min"] = float(ds["coordination_number"].values.min())
        out["chain"].append(row)
        print("transmission chain", row, flush=True)

    # disordered packing, P: slab-mean x-displacement at X = 5, 10, 20 mean diameters
    N, copies = (100, 3) if quick else (400, 4)
    pbase = dict(dimension=2, N=N, mu=0.0, seed=1, geometry="packing", copies=copies)
    scene = tiled_sample(pbase)
    d_mean = 2.0 * float(np.mean(scene.particles.radius))
    m_mean = float(np.mean(scene.particles.masses()))
    f_chain = math.sqrt(K2 / m_mean) / math.pi
    length = float(scene.domain.matrix[0, 0])
    n_slabs = int(round(length / d_mean))
    h = length / n_slabs
    # the chain's speed bounds the packing's wave speeds from above (nothing arrives from the
    # other side sooner); the P front arrives at about half of it (measured: 5.1 m/s)
    c_fast = d_mean * math.sqrt(K2 / m_mean)
    c_slow = 0.5 * c_fast
    from dem.simulation import Simulation

    tc_p = Simulation(scene).t_c
    prat = (0.2, 0.6, 1.0) if quick else (0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 1.0, 1.2)
    xs = (4, 8, 16) if not quick else (3, 6)
    for r in prat:
        f = r * f_chain
        ramp_t = 3.0 / f
        dur = ramp_t + (length - min(xs) * h) / c_fast
        cfg = {**pbase, "source": "vibrating", "frequency": f, "ramp": 3.0}
        cfg.update(duration=dur / tc_p, outputs=int(min(2000, max(200, 16 * dur * f))))
        ds, traj = run_on(scene, cfg, work)
        u = layer_displacement(traj, n_slabs)
        t, ux = u["time"].values, u.sel(spatial="x").values
        U = ds.attrs["source_displacement_amplitude"]
        amps = []
        for X in xs:
            t1 = ramp_t + X * h / c_slow + 1.0 / f
            t2 = ramp_t + (length - X * h) / c_fast
            t2 = min(t2, float(t[-1]))
            amps.append(
                float(abs(lock_in(ux[:, X], t, f, t1, t2)) / U) if t2 > t1 + 1.0 / f else None
            )
        row = {"f_over_f_chain": r, "stations_diameters": list(xs), "amplitude": amps}
        out["packing"].append(row)
        print("transmission packing", row, flush=True)
    out["packing_f_chain_hz"] = f_chain
    out["packing_particles"] = int(scene.particles.count)
    return out


def run_on_fresh(cfg, work):
    out = work / f"run{len(list(work.iterdir()))}"
    ds = Driver(parse({**cfg, "type": "wave", "trajectory": True}), out_dir=out).run()
    return ds, out / "trajectory.nc"


def plot_transmission(res, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    rows = res["chain"]
    r = np.array([q["omega_over_omega_max"] for q in rows])
    rr = np.linspace(0.05, max(r.max(), 1.6), 400)
    for k, n in enumerate(rows[0]["stations"]):
        a = [q["amplitude"][k] for q in rows]
        (line,) = ax[0].semilogy(r, a, "o", ms=4, label=f"site {n}")
        cf = np.where(rr < 1, 1.0, np.exp(-2 * np.arccosh(np.maximum(rr, 1)) * n))
        ax[0].semilogy(rr, cf, "-", lw=0.7, color=line.get_color())
    ax[0].axvline(1.0, color="k", lw=0.5)
    ax[0].set(xlabel="omega / omega_max", ylabel="|A_n| / U", title="chain (lines: closed form)")
    ax[0].set_ylim(1e-9, 3)
    ax[0].legend(fontsize=8)
    rows = res["packing"]
    r = [q["f_over_f_chain"] for q in rows]
    for k, X in enumerate(rows[0]["stations_diameters"]):
        a = [q["amplitude"][k] if q["amplitude"][k] is not None else np.nan for q in rows]
        ax[1].semilogy(r, a, "o-", ms=4, label=f"x = {X} d")
    ax[1].axvline(1.0, color="k", lw=0.5)
    ax[1].set(
        xlabel="f / f_max of the chain (mean mass)",
        ylabel="|A(x)| / U (slab-mean u_x)",
        title="disordered 2D packing, P",
    )
    ax[1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


# ---------------------------------------------------------------------- 3D packing
def quench(sim, tc_count: float) -> float:
    """Zero the velocities every 2 t_c for ``tc_count`` contact durations (the scene's
    damping between); returns the kinetic over elastic energy at the end."""
    chunk = max(1, round(2.0 * sim.t_c / sim.dt))
    for _ in range(max(1, round(tc_count / 2.0))):
        sim.v[:] = 0.0
        sim.w[:] = 0.0
        sim.run(chunk, chunk=chunk)
    ek = sim.kinetic_energy() + sim.rotational_energy()
    return float(ek / sim.energies()["elastic"])


def part_packing3d(work, quick):
    """A weakly polydisperse frictionless 3D packing tiled along x: P and S speeds at the
    lowest wavenumbers (mode_frequency of the slab-mean displacement) against the moduli.
    The prepared state is quenched first and probed with a tight relaxation (the default
    probe of this soft packing gave a negative C_xyxy: see docs/waves.md)."""
    from micromacro.app.probes import dem_moduli

    N, copies = (150, 3) if quick else (300, 4)
    base = dict(dimension=3, N=N, mu=0.0, seed=1, geometry="packing", copies=copies)
    base.update(distribution="uniform", ratio=1.2)
    drv = Driver(parse({**base, "type": "wave"}))
    sim, _ = drv.prepare()
    quenched = quench(sim, 200.0)
    ref = sim.copy_state()  # the probes leave sim strained: restored after them
    t0 = time.perf_counter()
    mod = dem_moduli(sim, tol=1e-12, max_steps=100000)
    t_mod = time.perf_counter() - t0
    sim.restore_state(ref)
    rho = float(np.sum(sim.mass) / sim.volume)
    Cp, Ca = mod["probe"], mod["affine"]

    def speed(c):
        return math.sqrt(c / rho) if c > 0 else float("nan")

    out = {
        "particles_cell": N,
        "copies": copies,
        "distribution": "uniform radii in [r, 1.2 r]",
        "volume_fraction": drv.info["prepared_volume_fraction"],
        "pressure": drv.info["prepared_pressure"],
        "quenched_energy_ratio": quenched,
        "bulk_density": rho,
        "probe": "amplitude 1e-5, tol 1e-12, max_steps 100000, after the quench",
        "time_moduli_s": t_mod,
        **{k: mod[k] for k in ("K_probe", "G_probe", "K_affine", "G_affine")},
        "C_probe_xxxx": float(Cp[0, 0, 0, 0]),
        "C_probe_xyxy": float(Cp[0, 1, 0, 1]),
        "C_probe_xzxz": float(Cp[0, 2, 0, 2]),
    }
    out["predicted_speed"] = {
        "P_probe_isotropic": speed(mod["K_probe"] + 4 * mod["G_probe"] / 3),
        "P_affine_isotropic": speed(mod["K_affine"] + 4 * mod["G_affine"] / 3),
        "P_probe_xxxx": speed(Cp[0, 0, 0, 0]),
        "S_probe_isotropic": speed(mod["G_probe"]),
        "S_affine_isotropic": speed(mod["G_affine"]),
        "S_probe_xyxy": speed(Cp[0, 1, 0, 1]),
        "S_probe_xzxz": speed(Cp[0, 2, 0, 2]),
        "P_affine_xxxx": speed(Ca[0, 0, 0, 0]),
        "S_affine_xyxy": speed(Ca[0, 1, 0, 1]),
    }
    print(out, flush=True)
    scene = drv._tiled(sim)
    d_mean = float(2 * np.mean(sim.radius))
    length = float(scene.domain.matrix[0, 0])
    n_slabs = int(round(length / d_mean))
    runs = {"P": (60.0, 300), "S": (60.0, 300)} if quick else {"P": (150.0, 600), "S": (400.0, 800)}
    for pol in ("P", "S"):
        dur, nout = runs[pol]
        cfg = {**base, "polarisation": pol, "duration": dur, "outputs": nout}
        t0 = time.perf_counter()
        ds, traj = run_on(scene, cfg, work)
        u = layer_displacement(traj, n_slabs)
        comp = u.sel(spatial="x" if pol == "P" else "y").values
        t, x = u["time"].values, u["x"].values
        c_max = 2.0 * out["predicted_speed"][f"{pol}_affine_isotropic"]
        out[f"{pol}_speed_modes"] = mode_speeds(comp, t, x, (1, 2, 3), c_max)
        P = space_time_power(comp, t, x)
        r = dispersion_ridge(P)
        out[f"{pol}_speed_ridge"] = [float(v) for v in (r.values / r["wavenumber"].values)[:3]]
        out[f"{pol}_frequency_bin_over_omega_k1"] = float(
            np.diff(P["angular_frequency"].values)[0] / r.values[0]
        )
        out[f"{pol}_time_s"] = time.perf_counter() - t0
        out[f"{pol}_coordination_min"] = float(ds["coordination_number"].values.min())
        print(pol, out[f"{pol}_speed_modes"], out[f"{pol}_speed_ridge"], flush=True)
    return out


def released(sim, tc_count: float = 100.0) -> float:
    """The largest kinetic / elastic energy ratio of ``sim`` released at rest for
    ``tc_count`` t_c (sampled every 10 t_c; the state is restored after)."""
    st = sim.copy_state()
    sim.v[:] = 0.0
    sim.w[:] = 0.0
    n = round(10.0 * sim.t_c / sim.dt)
    worst = 0.0
    for _ in range(max(1, round(tc_count / 10.0))):
        sim.run(n, chunk=n)
        ek = sim.kinetic_energy() + sim.rotational_energy()
        worst = max(worst, ek / sim.energies()["elastic"])
    sim.restore_state(st)
    return float(worst)


def prepared_3d(quick):
    """The 3D packing of ``packing3d`` (prepared, quenched 200 t_c): (base config, driver,
    simulation, the state's record)."""
    N = 150 if quick else 300
    base = dict(dimension=3, N=N, mu=0.0, seed=1, geometry="packing")
    base.update(distribution="uniform", ratio=1.2)
    drv = Driver(parse({**base, "type": "wave"}))
    sim, _ = drv.prepare()
    ratio = quench(sim, 200.0)
    return base, drv, sim, {"quench_tc": 200.0, "quench_energy_ratio": ratio, **at_rest(sim)}


def at_rest(sim) -> dict:
    """The state's force balance: its largest net force over the mean contact force and
    its kinetic / elastic energy released for 100 t_c (velocities zeroed first)."""
    sim.v[:] = 0.0
    sim.w[:] = 0.0
    return {"force_imbalance": force_imbalance(sim), "released_energy_ratio": released(sim)}


def minimised_3d(sim) -> dict:
    """Minimise the quenched 3D packing ``sim`` for 800 t_c in place; its record."""
    zeros = minimise(sim, 800.0)["quenches"]
    return {"minimise_tc": 800.0, "minimise_quenches": zeros, **at_rest(sim)}


def relaxation_history(sim, ref, strain, *, ramp_steps=50, max_steps=1000000, chunk=2000):
    """The strain probe of ``dem_strain_probe`` (ramp ``strain`` over ``ramp_steps``, then
    relax at fixed cell), recording the stress and the kinetic / elastic energy ratio every
    ``chunk`` steps up to ``max_steps``: (steps (n,), stress (n, d, d), ratio (n,))."""
    d = sim.dim
    sim.restore_state(ref)
    sim.set_velocity_gradient(-np.asarray(strain, float) / (ramp_steps * sim.dt))
    sim.run(ramp_steps, chunk=ramp_steps)
    sim.set_velocity_gradient(np.zeros((d, d)))
    steps, stress, ratio = [], [], []
    done = 0
    while done < max_steps:
        sim.run(chunk, chunk=chunk)
        done += chunk
        s = sim.stress()
        steps.append(done)
        stress.append(0.5 * (s + s.T))
        ek = sim.kinetic_energy() + sim.rotational_energy()
        ratio.append(ek / max(sim.energies()["elastic"], 1e-300))
    sim.restore_state(ref)
    return np.array(steps), np.array(stress), np.array(ratio)


def part_s3d_probe(work, quick):
    """The 3D packing's probed stiffness against the relaxation time (the quenched cell of
    ``packing3d``): C_xyxy, C_xzxz and C_xxxx from +-1e-5 probes relaxed up to 1e6 steps
    (the stress recorded every 2000 steps), the steps at which the energy ratio first
    falls below 1e-8 and 1e-12 (the probe's stopping rule), and ``dem_moduli`` with tol
    1e-12, max_steps 1e5 (as ``packing3d`` ran it) and its flags. About 20 min per
    component on one core."""
    from micromacro.app.probes import dem_moduli

    base, drv, sim, rec = prepared_3d(quick)
    ref = sim.copy_state()
    rho = float(np.sum(sim.mass) / sim.volume)
    amp, max_steps = 1e-5, (40000 if quick else 1000000)
    marks = [m for m in (20000, 50000, 100000, 200000, 400000, 1000000) if m <= max_steps]
    out = {"state": rec, "bulk_density": rho, "amplitude": amp, "max_steps": max_steps}
    out["components"] = {}
    for name, (a, b) in {"xyxy": (0, 1), "xzxz": (0, 2), "xxxx": (0, 0)}.items():
        t0 = time.perf_counter()
        e = np.zeros((3, 3))
        e[a, b] = e[b, a] = amp
        runs = [relaxation_history(sim, ref, sg * e, max_steps=max_steps) for sg in (1, -1)]
        steps = runs[0][0]
        C = (runs[0][1][:, a, b] - runs[1][1][:, a, b]) / (2 * amp * (2 if a != b else 1))
        ratio = np.maximum(runs[0][2], runs[1][2])
        every = max(1, steps.size // 100)
        row = {"steps": steps[::every].tolist(), "C": C[::every].tolist()}
        row["ratio"] = ratio[::every].tolist()
        row["C_at"] = {str(m): float(C[np.searchsorted(steps, m)]) for m in marks}
        for tol in (1e-8, 1e-12):
            below = np.flatnonzero(ratio <= tol)
            row[f"first_below_{tol:g}"] = int(steps[below[0]]) if below.size else None
        row["time_s"] = time.perf_counter() - t0
        out["components"][name] = row
        print("s3d probe", name, row["C_at"], row["first_below_1e-08"], flush=True)
    t0 = time.perf_counter()
    mod = dem_moduli(sim, tol=1e-12, max_steps=20000 if quick else 100000)
    sim.restore_state(ref)
    Cp = mod["probe"]
    out["dem_moduli"] = {
        "tol": 1e-12,
        "max_steps": 20000 if quick else 100000,
        "C_xxxx": float(Cp[0, 0, 0, 0]),
        "C_xyxy": float(Cp[0, 1, 0, 1]),
        "C_xzxz": float(Cp[0, 2, 0, 2]),
        "probe_relaxed": bool(mod["probe_relaxed"]),
        "probe_energy_ratio": float(mod["probe_energy_ratio"]),
        "time_s": time.perf_counter() - t0,
    }
    print("s3d dem_moduli", out["dem_moduli"], flush=True)
    return out


def swapped_yz(sim):
    """The prepared state ``sim`` mirrored through y = z (coordinates (x, z, y)): what
    :meth:`Driver._tiled` needs of it, so that an S pulse along y shears the original z."""
    from types import SimpleNamespace

    perm = [0, 2, 1]
    return SimpleNamespace(
        H=sim.H[perm][:, perm],
        positions=sim.positions[:, perm],
        radius=sim.radius,
        mass=sim.mass,
        origin=np.asarray(sim.origin)[perm],
    )


def tiled_scene(base, sim, copies: int, damped: bool = False):
    """``sim``'s packing repeated ``copies`` times along x: a Scene, its contacts undamped
    (the wave's) or with the scene's restitution (``damped``, for minimising)."""
    cfg = {**base, "type": "wave", "copies": copies, "relax": 1.0 if damped else 0.0}
    return Driver(parse(cfg))._tiled(sim)


def growth(scene, tc_count: float = 400.0, kick: float = 1e-9, seed: int = 0) -> dict:
    """Stability of a state at rest: ``scene`` (undamped) with random velocities of
    ``kick`` [m/s] run ``tc_count`` t_c; the kinetic energy every 50 t_c [J] and the largest
    particle displacement at the end over the mean diameter. A stable state keeps its
    kinetic energy; an unstable one (a saddle of the energy) grows it exponentially."""
    from dem.simulation import Simulation

    sim = Simulation(scene)
    sim.v[:] = kick * np.random.default_rng(seed).standard_normal(sim.v.shape)
    x0 = sim.positions.copy()
    n = round(50.0 * sim.t_c / sim.dt)
    ek = [float(sim.kinetic_energy())]
    for _ in range(max(1, round(tc_count / 50.0))):
        sim.run(n, chunk=n)
        ek.append(float(sim.kinetic_energy()))
    dx = sim.positions - x0
    dx -= np.diag(sim.H) * np.round(dx / np.diag(sim.H))
    d_mean = float(2 * np.mean(sim.radius))
    return {
        "kinetic_energy": ek,
        "growth": ek[-1] / ek[0],
        "max_displacement_over_d": float(np.abs(dx).max() / d_mean),
    }


def probe_history(sim, components, max_steps: int, amp: float = 1e-5) -> dict:
    """C_abab [Pa] of ``sim`` by +-``amp`` probes (:func:`relaxation_history`) at 20k, 50k
    and 100k steps of relaxation (up to ``max_steps``), with the final energy ratio."""
    ref = sim.copy_state()
    out = {}
    for name, (a, b) in components.items():
        e = np.zeros((3, 3))
        e[a, b] = e[b, a] = amp
        runs = [relaxation_history(sim, ref, sg * e, max_steps=max_steps) for sg in (1, -1)]
        steps = runs[0][0]
        dsig = (runs[0][1] - runs[1][1]) / (2 * amp * (2 if a != b else 1))  # C_ij,ab
        C = dsig[:, a, b]
        marks = [m for m in (10000, 20000, 50000, 100000, 200000, 400000) if m <= steps[-1]]
        out[name] = {str(m): float(C[np.searchsorted(steps, m)]) for m in marks}
        out[name]["final_energy_ratio"] = float(max(runs[0][2][-1], runs[1][2][-1]))
        out[name]["C_ij_final"] = dsig[-1].tolist()  # C_ij,ab for every ij at the end
    return out


def s3d_wave(scene, base, copies, pol, dur, nout, amp, work, length, d_mean, t_c):
    """One pulse through the sample ``scene`` (``None``: the protocol's own sample, prepared,
    tiled and relaxed by ``base``; ``length``, ``d_mean`` then from its attrs): mode speeds
    1-4 [m/s] of the slab-mean displacement along the pulse, each mode's amplitude per unit
    ``amplitude`` [m] and the other components' share of it."""
    cfg = {**base, "copies": copies, "polarisation": pol, "duration": dur, "outputs": nout}
    cfg["amplitude"] = amp
    t0 = time.perf_counter()
    ds, traj = run_on(scene, cfg, work) if scene is not None else run_on_fresh(cfg, work)
    if scene is None:
        length = float(ds.attrs["sample_length"])
        d_mean = float(ds.attrs["chain_speed"]) / math.sqrt(K2 / float(ds.attrs["mean_mass"]))
    u = layer_displacement(traj, int(round(length / d_mean)))
    t, x = u["time"].values, u["x"].values
    along = "x" if pol == "P" else "y"
    modes = (1, 2, 3, 4)
    row = {"copies": copies, "polarisation": pol, "duration_tc": dur, "outputs": nout}
    row["amplitude"] = amp
    row["wavelength_diameters"] = [length / d_mean / n for n in modes]
    c_max = 300.0 if pol == "S" else 600.0
    row["speed_modes"] = mode_speeds(u.sel(spatial=along).values, t, x, modes, c_max)
    # the slab-mean velocity: its spectrum is the displacement's times omega^2, so the
    # packing's slow (soft, non-affine) motion does not outweigh the wave
    vel = np.gradient(u.sel(spatial=along).values, t, axis=0)
    row["speed_modes_velocity"] = mode_speeds(vel, t, x, modes, c_max)
    k = 2 * np.pi * np.asarray(modes) / length
    phase = np.exp(-1j * np.outer(x - x[0], k))
    amps = {c: np.abs(u.sel(spatial=c).values @ phase).max(0) for c in "xyz"}
    # linear in the pulse for a sample at rest: the same for every amplitude
    row["mode_amplitude_per_amplitude"] = (amps[along] / amp).tolist()
    for c in "xyz":
        if c != along:
            row[f"mode_share_{c}"] = (amps[c] / amps[along]).tolist()
    row["periods_mode1"] = float(t[-1] * row["speed_modes"][0] / length)
    row["coordination_min"] = float(ds["coordination_number"].values.min())
    row["source_particles"] = int(ds.attrs["source_particles"])
    row["source_rattlers_left_out"] = int(ds.attrs["source_rattlers_left_out"])
    for k in ("relaxed_force_imbalance", "relaxed_energy_ratio", "relax_quenches"):
        if k in ds.attrs:  # the protocol's own relaxation
            row[k] = float(ds.attrs[k])
    row["time_s"] = time.perf_counter() - t0
    if KEEP is not None:  # the slab displacements, for a closer look
        name = f"s3d_{copies}_{pol}_{int(dur)}_{amp:g}_{len(list(KEEP.iterdir()))}.npz"
        np.savez(KEEP / name, t=t, x=x, u=u.values, t_c=t_c, L=length)
    print("s3d wave", row, flush=True)
    return row


def part_s3d_waves(work, quick):
    """Why the 3D packing's S wave ran at half the probed speed: the tiled sample is not
    at rest. The prepared cell (quenched 200 t_c, then minimised 800 t_c) is stable alone
    but its copies 2 and 4 along x are unstable (``growth``: a kick of 1e-9 m/s grows
    exponentially); minimised as a whole (1500 t_c), the 4- and 8-copy samples are stable.
    On them: the probed C_xxxx, C_xyxy, C_xzxz of the 4-copy sample, and P and S pulses
    (S along y, and along z on the sample mirrored through y = z) with mode speeds 1-4;
    a 1000 times weaker pulse checks that the sample is at rest (the same amplitudes per
    unit pulse)."""
    from dem.simulation import Simulation

    base, drv, sim, rec = prepared_3d(quick)
    out = {"quenched": rec, "minimised_cell": minimised_3d(sim)}
    d_mean = float(2 * np.mean(sim.radius))
    length_cell = float(sim.H[0, 0])
    rho = float(np.sum(sim.mass) / sim.volume)
    out.update(bulk_density=rho, t_c=float(sim.t_c), cell_length_diameters=length_cell / d_mean)
    out["density_times_phi"] = drv.spec.density * drv.info["prepared_volume_fraction"]
    tc_run = 200.0 if quick else 400.0
    out["growth_of_copies"] = {}
    for copies in (1, 2) if quick else (1, 2, 4):
        g = growth(tiled_scene(base, sim, copies), tc_run)
        out["growth_of_copies"][str(copies)] = g
        print(
            "s3d growth, cell copies", copies, g["growth"], g["max_displacement_over_d"], flush=True
        )
    tc_min, tc_max = (300.0, 1500.0) if quick else (500.0, 5000.0)
    samples = (2,) if quick else (4,)
    out["samples"] = {}
    for copies in samples:
        t0 = time.perf_counter()
        big = Simulation(tiled_scene(base, sim, copies, damped=True))
        big.v[:] = 1e-9 * np.random.default_rng(1).standard_normal(big.v.shape)  # a seed
        row = {"minimise_tc": 0.0, "minimise_quenches": 0}
        while row["minimise_tc"] < tc_max:  # blocks of tc_min until in force balance
            row["minimise_quenches"] += minimise(big, tc_min)["quenches"]
            row["minimise_tc"] += tc_min
            row.update(at_rest(big))
            print("s3d minimising", copies, row, flush=True)
            # in force balance can still be a saddle the seed has not left yet: 3 blocks
            # at least, and stable when kicked
            if row["force_imbalance"] < 1e-9 and row["minimise_tc"] >= 3 * tc_min:
                row["growth_after"] = growth(tiled_scene(base, big, 1), tc_run)
                if row["growth_after"]["growth"] < 10.0:
                    break
        scene = tiled_scene(base, big, 1)
        row["time_minimise_s"] = time.perf_counter() - t0
        print("s3d sample", copies, row, flush=True)
        length = copies * length_cell
        rho_s = float(np.sum(big.mass) / big.volume)
        if copies == samples[0]:
            t0 = time.perf_counter()
            comps = {"xyxy": (0, 1), "xzxz": (0, 2), "xxxx": (0, 0)}
            row["probe"] = probe_history(big, comps, 20000 if quick else 100000)
            row["probe_time_s"] = time.perf_counter() - t0
            last = str(100000 if not quick else 20000)
            cp = {k: v[last] for k, v in row["probe"].items()}
            row["predicted_speed"] = {
                f"{pol}_{c}": math.sqrt(cp[c] / rho_s) if cp[c] > 0 else float("nan")
                for pol, c in (("P", "xxxx"), ("S", "xyxy"), ("S", "xzxz"))
            }
            # Christoffel's y-z block for k along x: [[C_xyxy, C_xyxz], [C_xzxy, C_xzxz]]
            cyz = 0.5 * (
                row["probe"]["xyxy"]["C_ij_final"][0][2] + row["probe"]["xzxz"]["C_ij_final"][0][1]
            )
            block = np.array([[cp["xyxy"], cyz], [cyz, cp["xzxz"]]])
            lam, vec = np.linalg.eigh(block)
            row["christoffel_yz"] = block.tolist()
            row["predicted_speed"]["S_eigen"] = [
                math.sqrt(v / rho_s) if v > 0 else float("nan") for v in lam
            ]
            row["S_eigen_polarisation_angle_deg"] = [
                float(np.degrees(np.arctan2(v[1], v[0]))) for v in vec.T
            ]
            print("s3d probe", copies, row["probe"], row["predicted_speed"], flush=True)
        args = (work, length, d_mean, sim.t_c)
        dur = 300.0 if quick else 1200.0
        # amplitude 1e-6: the S strain v_0 / c_S is 7.5e-6 (1e-4: 7.5e-4, near the mean
        # overlap over d, 9e-4: contacts open)
        row["waves"] = [s3d_wave(scene, base, copies, "S", dur, 600, 1e-6, *args)]
        row["waves"].append(s3d_wave(scene, base, copies, "S", dur, 600, 1e-4, *args))
        mirrored = tiled_scene(base, swapped_yz(big), 1)
        row["waves"].append(s3d_wave(mirrored, base, copies, "S", dur, 600, 1e-6, *args))
        row["waves"][-1]["shear_axis"] = "z"
        row["waves"].append(s3d_wave(scene, base, copies, "P", 150.0, 600, 1e-6, *args))
        out["samples"][str(copies)] = row
    return out


def part_s3d_protocol(work, quick):
    """The 3D packing of ``s3d_waves`` through the wave protocol as a user runs it:
    ``geometry = "packing"``, 4 copies, ``relax = 1500`` (the protocol's minimiser on the
    tiled sample as a whole; no private quench or minimisation), amplitude 1e-6; an S pulse
    along y (1200 t_c) and a P pulse (150 t_c), mode speeds of the slab-mean velocity, and
    each run's relaxation attrs (force imbalance, energy ratio, quenches). Each run
    prepares and relaxes its own sample (the same input: the same sample). First the
    relaxed sample's stability (``growth``: kicked with 1e-9 m/s, run undamped 400 t_c)."""
    copies = 2 if quick else 4
    base = dict(dimension=3, N=150 if quick else 300, mu=0.0, seed=1, geometry="packing")
    base.update(distribution="uniform", ratio=1.2, relax=300.0 if quick else 1500.0)
    out = {"copies": copies, "relax_tc": base["relax"], "waves": []}
    sample = Driver(parse({**base, "type": "wave", "copies": copies})).start()
    out["growth"] = growth(sample.scene, 200.0 if quick else 400.0)
    print("s3d protocol, relaxed sample kicked", out["growth"], flush=True)
    for pol, dur in (("S", 300.0 if quick else 1200.0), ("P", 150.0)):
        t0 = time.perf_counter()
        row = s3d_wave(None, base, copies, pol, dur, 600, 1e-6, work, None, None, None)
        row["time_total_s"] = time.perf_counter() - t0
        out["waves"].append(row)
        print("s3d protocol", pol, row["speed_modes_velocity"], row["relaxed_force_imbalance"])
    return out


# ------------------------------------------------------------------------ 2D S-wave gap
def part_sgap(work, quick):
    """The 2D frictionless packing of ``packing``: what sets the S speed's gap to the probed
    C_xyxy. The probe's relaxation and amplitude, rattlers in rho, and the S speed by
    mode_frequency (no FFT bin) against the wavenumber (copies 2, 4, 8) and amplitude."""
    from micromacro.app.probes import dem_strain_probe

    N = 100 if quick else 400
    base = dict(dimension=2, N=N, mu=0.0, seed=1, geometry="packing")
    drv = Driver(parse({**base, "type": "wave"}))
    sim, _ = drv.prepare()
    vol = sim.volume
    c = sim.contacts()
    pair = (c["j"] >= 0) & (c["overlap"] > 0)
    I, J = c["i"][pair], c["j"][pair]
    ratt = np.zeros(sim.N, bool)
    while True:  # rattlers: fewer than d + 1 = 3 contacts with non-rattlers, iterated
        live = ~ratt[I] & ~ratt[J]
        cnt = np.bincount(I[live], minlength=sim.N) + np.bincount(J[live], minlength=sim.N)
        new = ratt | (cnt < 3)
        if new.sum() == ratt.sum():
            break
        ratt = new
    out = {
        "rho": float(np.sum(sim.mass) / vol),
        "rho_nonrattler": float(np.sum(sim.mass[~ratt]) / vol),
        "rattler_fraction": float(ratt.mean()),
        "stress": sim.stress().tolist(),
        "prepared_ek_over_el": float(
            (sim.kinetic_energy() + sim.rotational_energy()) / sim.energies()["elastic"]
        ),
    }
    ref = sim.copy_state()

    def probe(amp, **kw):
        ap = dem_strain_probe(sim, **kw)
        res = {}
        for name, (a, b) in {"C_xyxy": (0, 1), "C_xxxx": (0, 0)}.items():
            e = np.zeros((2, 2))
            e[a, b] = e[b, a] = amp
            ds_ = ap(e) - ap(-e)
            res[name] = float(ds_[a, b] / (2 * amp * (2 if a != b else 1)))
        sim.restore_state(ref)
        return res

    out["probe"] = []
    tight = dict(tol=1e-12, max_steps=400000)
    settings = [(1e-5, {})] if quick else [(1e-5, {}), (1e-5, tight), (1e-6, tight), (1e-4, tight)]
    for amp, kw in settings:
        t0 = time.perf_counter()
        out["probe"].append({"amplitude": amp, **kw, **probe(amp, **kw)})
        out["probe"][-1]["time_s"] = time.perf_counter() - t0
        print("sgap probe", out["probe"][-1], flush=True)
    runs = (
        [(4, 1e-4, 600.0)]
        if quick
        else [(4, 1e-4, 600.0), (2, 1e-4, 400.0), (4, 1e-5, 600.0), (8, 1e-4, 1000.0)]
    )
    out["waves"] = []
    scenes = {}
    length_cell = float(sim.H[0, 0])
    d_mean = float(2 * np.mean(sim.radius))
    for copies, amp, dur in runs:
        if copies not in scenes:
            scenes[copies] = Driver(parse({**base, "type": "wave", "copies": copies}))._tiled(sim)
        cfg = {**base, "copies": copies, "polarisation": "S", "amplitude": amp}
        cfg.update(duration=dur, outputs=int(dur))
        t0 = time.perf_counter()
        ds, traj = run_on(scenes[copies], cfg, work)
        n_slabs = int(round(copies * length_cell / d_mean))
        u = layer_displacement(traj, n_slabs)
        t, x = u["time"].values, u["x"].values
        speeds = mode_speeds(u.sel(spatial="y").values, t, x, (1, 2, 3, 4), 4.0)
        row = {"copies": copies, "amplitude": amp, "duration_tc": dur}
        row["wavelength_cells"] = [copies / n for n in (1, 2, 3, 4)]
        row["S_speed_modes"] = speeds
        row["coordination_min"] = float(ds["coordination_number"].values.min())
        row["coordination_max"] = float(ds["coordination_number"].values.max())
        row["time_s"] = time.perf_counter() - t0
        out["waves"].append(row)
        print("sgap wave", row, flush=True)
    return out


def part_sgap_relax(work, quick):
    """The S wave of ``sgap`` (copies 4) on a sample quenched before the pulse (``relax``:
    the tiled packing's residual motion removed), against the unrelaxed one."""
    N = 100 if quick else 400
    base = dict(dimension=2, N=N, mu=0.0, seed=1, geometry="packing", copies=4)
    rows = []
    for relax in (200.0,) if not quick else (20.0,):
        cfg = {**base, "polarisation": "S", "amplitude": 1e-5, "relax": relax}
        cfg.update(duration=600.0, outputs=600)
        t0 = time.perf_counter()
        out = work / f"run{len(list(work.iterdir()))}"
        drv = Driver(parse({**cfg, "type": "wave", "trajectory": True}), out_dir=out)
        ds = drv.run()
        d_mean = ds.attrs["mean_diameter"]
        n_slabs = int(round(ds.attrs["sample_length"] / d_mean))
        u = layer_displacement(out / "trajectory.nc", n_slabs)
        t, x = u["time"].values, u["x"].values
        row = {"relax_tc": relax, "amplitude": 1e-5, "copies": 4}
        row["relaxed_energy_ratio"] = ds.attrs.get("relaxed_energy_ratio")
        row["S_speed_modes"] = mode_speeds(u.sel(spatial="y").values, t, x, (1, 2, 3, 4), 4.0)
        row["coordination_min"] = float(ds["coordination_number"].values.min())
        row["coordination_max"] = float(ds["coordination_number"].values.max())
        row["kinetic_energy_start"] = float(ds["kinetic_energy"].values[0])
        row["time_s"] = time.perf_counter() - t0
        rows.append(row)
        print("sgap relax", row, flush=True)
    return rows


# --------------------------------------------------------------------------- polydispersity
def part_poly(work, quick):
    deltas = (0.0, 0.002) if quick else (0.0, 0.0005, 0.001, 0.002, 0.005)
    layers, dur, nout = (24, 30.0, 120) if quick else (64, 80.0, 400)
    rows, spectra = [], []
    for da in deltas:
        cfg = dict(geometry="lattice", layers=layers, cross=3, duration=dur, outputs=nout)
        cfg.update(mu=0.0, dimension=2, distribution="monodisperse", polydispersity=da)
        cfg.update(relax=50.0 if da > 0 else 0.0, wave_restitution=1.0)
        ds, f, _ = run_wave(cfg, work)
        m = ds.attrs["mean_mass"]
        w_cut = math.sqrt(K2 / m)  # half of the chain's largest frequency 2 sqrt(k/m)
        fracs, above = [], []
        for station in (layers // 8, layers // 4, 3 * layers // 8):
            s = power_spectrum(component(f, "P")[:, 2 * station], f["time"].values)
            w = s["angular_frequency"].values
            above.append(float(s.values[w > w_cut].sum()))
            fracs.append(float(s.values[w > w_cut].sum() / s.values[w > 0].sum()))
        spectra.append((da, w / w_cut, s.values))
        rows.append(
            {
                "polydispersity": da,
                "station_layers": [layers // 8, layers // 4, 3 * layers // 8],
                "power_fraction_above_cut": fracs,
                "power_above_cut": above,
                "cut_omega_over_sqrt_k_over_m": 1.0,
                "relaxed_energy_ratio": ds.attrs.get("relaxed_energy_ratio", 0.0),
                "coordination_min": float(ds["coordination_number"].values.min()),
                "coordination_mean": float(ds["coordination_number"].values.mean()),
            }
        )
        print(rows[-1], flush=True)
    return rows, spectra


def plot_poly(rows, spectra, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    for da, w, p in spectra:
        ax[0].semilogy(w, p, lw=0.8, label=f"Delta a = {da:g}")
    ax[0].axvline(1.0, color="k", lw=0.5)
    ax[0].set(xlabel="omega / sqrt(k_n/m)", ylabel="PSD of sigma_xx at the station")
    ax[0].legend(fontsize=8)
    da = [r["polydispersity"] for r in rows]
    for k in range(3):
        ref = rows[0]["power_above_cut"][k]
        pw = [r["power_above_cut"][k] / ref for r in rows]
        ax[1].semilogy(da, pw, "o-", label=f"station {rows[0]['station_layers'][k]} layers")
    ax[1].legend(fontsize=8)
    ax[1].set(xlabel="Delta a", ylabel="power above sqrt(k_n/m) / its value at Delta a = 0")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def md_table(columns, rows) -> list[str]:
    """A markdown table's lines: the header of ``columns``, then each row's cells (str())."""
    out = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    return out + ["| " + " | ".join(map(str, r)) + " |" for r in rows]


def write_md(res, path):
    lines = ["# Sound propagation checks (benchmarks/bench_waves.py)", ""]
    if "chain" in res:
        c = res["chain"]
        lines += [
            "## Chain",
            "",
            f"{c['layers']} disks, {c['duration_tc']} t_c, {c['frames']} frames: ridge error "
            f"max {c['ridge_error_max_over_bin']:.3f} frequency bin "
            f"({c['ridge_error_max_over_omega_max']:.2e} of omega_max; bin "
            f"{c['frequency_bin_over_omega_max']:.3f} omega_max); travel time "
            f"{c['travel_time_per_layer_over_tc']:.3f} t_c per layer (sqrt(m/k) = "
            f"{c['travel_time_per_layer_expected_over_tc']:.3f} t_c).",
            "",
        ]
    if "lattice" in res:
        lines += [
            "## Lattices: long-wavelength speeds / (a sqrt(k_n/m))",
            "",
            "| lattice | pol | closed form | affine (toolkit) | ridge k1, k2, k3 | front "
            "| bin/omega(k1) |",
            "|---|---|---|---|---|---|---|",
        ]
        for r in res["lattice"]:
            ks = ", ".join(f"{v:.4f}" for v in r["speed_ridge_over_c0"])
            lines.append(
                f"| {r['lattice']} {r['dimension']}D | {r['polarisation']} | "
                f"{r['speed_closed_form_over_c0']:.4f} | {r['speed_affine_over_c0']:.4f} | "
                f"{ks} | {r['front_speed_over_c0']:.3f} | "
                f"{r['frequency_bin_over_omega_k1']:.3f} |"
            )
        lines.append("")
    if "packing" in res:
        p = res["packing"]
        pr = p["predicted_speed"]
        lines += [
            "## Disordered packing (2D, frictionless)",
            "",
            f"N = {p['particles_cell']} x {p['copies']} copies, phi = "
            f"{p['volume_fraction']:.4f}, p = {p['pressure']:.4g} N/m; K probe "
            f"{p['K_probe']:.4g}, G probe {p['G_probe']:.4g}, K affine {p['K_affine']:.4g}, "
            f"G affine {p['G_affine']:.4g} N/m.",
            "",
            "| wave | ridge k1, k2, k3 [m/s] | bin/omega(k1) | probed (K+G or G) "
            "| probed C_xxxx / C_xyxy | affine |",
            "|---|---|---|---|---|---|",
        ]
        for pol, iso, dirn, aff in PREDICTIONS:
            ks = ", ".join(f"{v:.4g}" for v in p[f"{pol}_speed_ridge"])
            lines.append(
                f"| {pol} | {ks} | "
                f"{p[pol + '_frequency_bin_over_omega_k1']:.3f} | {pr[iso]:.4g} | "
                f"{pr[dirn]:.4g} | {pr[aff]:.4g} |"
            )
        lines.append("")
    if "poly" in res:
        lines += [
            "## Polydispersity (triangular lattice, compression 1e-3)",
            "",
            "| Delta a | power above sqrt(k_n/m) / Delta a = 0's, at the stations "
            "| fraction of the power above sqrt(k_n/m) | Z min | Z mean "
            "| E_kin/E_el after relax |",
            "|---|---|---|---|---|---|",
        ]
        ref = res["poly"][0]["power_above_cut"]
        for r in res["poly"]:
            lines.append(
                f"| {r['polydispersity']:g} | "
                + ", ".join(
                    f"{v / v0:.3f}" for v, v0 in zip(r["power_above_cut"], ref, strict=True)
                )
                + f" | {', '.join(f'{v:.4f}' for v in r['power_fraction_above_cut'])} | "
                f"{r['coordination_min']:.3f} | {r['coordination_mean']:.3f} | "
                f"{r['relaxed_energy_ratio']:.2e} |"
            )
        lines.append("")
    if "transmission" in res:
        tr = res["transmission"]
        st = tr["chain"][0]["stations"]
        lines += [
            "## Transmission (vibrating source)",
            "",
            "Chain: lock-in amplitude of site n over the source's (closed form in brackets: 1 "
            "below omega_max, exp(-kappa n) above), and the phase lag per site (closed form "
            "2 arcsin(omega/omega_max)).",
            "",
            "| omega/omega_max | " + " | ".join(f"site {n}" for n in st) + " | phase/site |",
            "|---" * (len(st) + 2) + "|",
        ]
        for r in tr["chain"]:
            ph = r.get("phase_per_site")
            phs = f"{ph:.4f} ({r['phase_per_site_closed_form']:.4f})" if ph else "-"
            lines.append(
                f"| {r['omega_over_omega_max']:g} | "
                + " | ".join(
                    f"{a:.3g} ({c:.3g})"
                    for a, c in zip(r["amplitude"], r["closed_form"], strict=True)
                )
                + f" | {phs} |"
            )
        xs = tr["packing"][0]["stations_diameters"]
        lines += [
            "",
            f"Disordered 2D packing ({tr['packing_particles']} disks, P): slab-mean u_x "
            "amplitude over the source's, f over the chain's cut-off of the mean mass "
            f"({tr['packing_f_chain_hz']:.4g} Hz).",
            "",
            "| f/f_max | " + " | ".join(f"x = {X} d" for X in xs) + " |",
            "|---" * (len(xs) + 1) + "|",
        ]
        for r in tr["packing"]:
            lines.append(
                f"| {r['f_over_f_chain']:g} | "
                + " | ".join("-" if a is None else f"{a:.3g}" for a in r["amplitude"])
                + " |"
            )
        lines.append("")
    if "packing3d" in res:
        p = res["packing3d"]
        pr = p["predicted_speed"]
        lines += [
            "## Disordered packing (3D, frictionless, weakly polydisperse)",
            "",
            f"N = {p['particles_cell']} x {p['copies']} copies ({p['distribution']}), phi = "
            f"{p['volume_fraction']:.4f}, p = {p['pressure']:.4g} Pa; K probe {p['K_probe']:.4g}, "
            f"G probe {p['G_probe']:.4g}, K affine {p['K_affine']:.4g}, G affine "
            f"{p['G_affine']:.4g} Pa; C_xxxx, C_xyxy, C_xzxz probed {p['C_probe_xxxx']:.4g}, "
            f"{p['C_probe_xyxy']:.4g}, {p['C_probe_xzxz']:.4g} Pa ({p['probe']}; quenched to "
            f"E_kin/E_el {p['quenched_energy_ratio']:.2g}); rho {p['bulk_density']:.4g} kg/m^3.",
            "",
            "| wave | modes k1, k2, k3 [m/s] | ridge k1, k2, k3 | probed, isotropic "
            "| probed C_xxxx / C_xyxy | affine, isotropic |",
            "|---|---|---|---|---|---|",
        ]
        for pol, iso, dirn, aff in PREDICTIONS:
            ms = ", ".join(f"{v:.4g}" for v in p[f"{pol}_speed_modes"])
            rs = ", ".join(f"{v:.4g}" for v in p[f"{pol}_speed_ridge"])
            lines.append(
                f"| {pol} | {ms} | {rs} | {pr[iso]:.4g} | {pr[dirn]:.4g} | {pr[aff]:.4g} |"
            )
        lines.append("")
    if "sgap" in res:
        g = res["sgap"]
        lines += [
            "## The 2D S-wave gap",
            "",
            f"rho {g['rho']:.5g} kg/m^2 (without the {100 * g['rattler_fraction']:.1f} % "
            f"rattlers {g['rho_nonrattler']:.5g}); prepared E_kin/E_el "
            f"{g['prepared_ek_over_el']:.2g}.",
            "",
            "| probe amplitude | tol | max steps | C_xyxy | C_xxxx | S speed sqrt(C_xyxy/rho) "
            "| time [s] |",
            "|---|---|---|---|---|---|---|",
        ]
        for q in g["probe"]:
            lines.append(
                f"| {q['amplitude']:g} | {q.get('tol', 1e-8):g} | {q.get('max_steps', 20000)} | "
                f"{q['C_xyxy']:.5g} | {q['C_xxxx']:.5g} | "
                f"{math.sqrt(q['C_xyxy'] / g['rho']):.4g} | {q['time_s']:.0f} |"
            )
        cols = ("copies", "amplitude", "duration [t_c]", "S speed of modes 1-4 [m/s]")
        cols += ("wavelengths [cells]", "Z min, max")
        lines += [""] + md_table(
            cols,
            [
                (
                    w["copies"],
                    f"{w['amplitude']:g}",
                    f"{w['duration_tc']:g}",
                    ", ".join(f"{v:.4g}" for v in w["S_speed_modes"]),
                    ", ".join(f"{v:.3g}" for v in w["wavelength_cells"]),
                    f"{w['coordination_min']:.3f}, {w['coordination_max']:.3f}",
                )
                for w in g["waves"]
            ],
        )
        lines.append("")
    if "s3d_waves" in res:
        g = res["s3d_waves"]
        lines += [
            "## The 3D S wave: the tiled sample's stability",
            "",
            f"Quenched cell: force imbalance {g['quenched']['force_imbalance']:.2g}, released "
            f"E_kin/E_el {g['quenched']['released_energy_ratio']:.2g}; minimised cell: "
            f"{g['minimised_cell']['force_imbalance']:.2g}, "
            f"{g['minimised_cell']['released_energy_ratio']:.2g}. A kick of 1e-9 m/s, "
            "undamped: kinetic energy growth and the largest displacement / d:",
            "",
            "| sample | growth | max displacement / d |",
            "|---|---|---|",
        ]
        for c, q in g["growth_of_copies"].items():
            lines.append(
                f"| minimised cell x {c} | {q['growth']:.3g} | {q['max_displacement_over_d']:.2g} |"
            )
        for c, q in g["samples"].items():
            ga = q["growth_after"]
            lines.append(
                f"| {c} copies minimised as a whole ({q['minimise_tc']:g} t_c) | "
                f"{ga['growth']:.3g} | {ga['max_displacement_over_d']:.2g} |"
            )
        lines += [""]
        for c, q in g["samples"].items():
            if "probe" in q:
                lines.append(
                    f"Probed ({c} copies, minimised): "
                    + "; ".join(
                        f"C_{k} "
                        + ", ".join(f"{m}: {v:.4g}" for m, v in h.items() if m.isdigit())
                        + f" (final E_kin/E_el {h['final_energy_ratio']:.2g})"
                        for k, h in q["probe"].items()
                    )
                    + "; predicted "
                    + ", ".join(
                        f"{k} {np.round(v, 2).tolist() if isinstance(v, list) else round(v, 2)} m/s"
                        for k, v in q["predicted_speed"].items()
                    )
                )
                lines.append("")
        lines += [
            "| copies | wave | amplitude | duration [t_c] | modes 1-4 [m/s] "
            "| modes 1-4, of the velocity | wavelengths [d] | amplitude per amplitude "
            "| source (rattlers left out) |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for c, q in g["samples"].items():
            for w in q["waves"]:
                lines.append(
                    f"| {c} | {w['polarisation']}{w.get('shear_axis', '')} | {w['amplitude']:g} | "
                    f"{w['duration_tc']:g} | "
                    + " | ".join(
                        ", ".join(format(v, fmt) for v in w[key])
                        for key, fmt in (
                            ("speed_modes", ".4g"),
                            ("speed_modes_velocity", ".4g"),
                            ("wavelength_diameters", ".3g"),
                            ("mode_amplitude_per_amplitude", ".3g"),
                        )
                    )
                    + f" | {w['source_particles']} ({w['source_rattlers_left_out']}) |"
                )
        lines.append("")
    if "s3d_probe" in res:
        g = res["s3d_probe"]
        lines += ["## The 3D probe against its relaxation (the quenched cell)", ""]
        for k, h in g["components"].items():
            lines.append(
                f"- C_{k}: "
                + ", ".join(f"{m} steps {v:.5g}" for m, v in h["C_at"].items())
                + f"; energy ratio below 1e-8 after {h['first_below_1e-08']} steps"
            )
        dm = g["dem_moduli"]
        lines += [
            f"- dem_moduli (tol {dm['tol']:g}, max_steps {dm['max_steps']}): C_xyxy "
            f"{dm['C_xyxy']:.5g}, C_xzxz {dm['C_xzxz']:.5g}, probe_relaxed "
            f"{dm['probe_relaxed']}, energy ratio {dm['probe_energy_ratio']:.2g}",
            "",
        ]
    if "s3d_protocol" in res:
        g = res["s3d_protocol"]
        lines += [
            "## The 3D packing through the protocol alone (`relax` minimises the tiled sample)",
            "",
            f"{g['copies']} copies, relax = {g['relax_tc']:g} t_c, amplitude 1e-6. The relaxed "
            f"sample kicked with 1e-9 m/s, undamped: kinetic energy x {g['growth']['growth']:.3g}"
            f", largest displacement {g['growth']['max_displacement_over_d']:.2g} d.",
            "",
        ]
        cols = ("wave", "duration [t_c]", "modes 1-4, of the velocity [m/s]")
        cols += ("force imbalance", "E_kin/E_el", "quenches", "Z min", "time [s]")
        lines += md_table(
            cols,
            [
                (
                    w["polarisation"],
                    f"{w['duration_tc']:g}",
                    ", ".join(f"{v:.4g}" for v in w["speed_modes_velocity"]),
                    f"{w['relaxed_force_imbalance']:.2g}",
                    f"{w['relaxed_energy_ratio']:.2g}",
                    f"{w['relax_quenches']:g}",
                    f"{w['coordination_min']:.3f}",
                    f"{w['time_total_s']:.0f}",
                )
                for w in g["waves"]
            ],
        )
        lines.append("")
    path.write_text("\n".join(lines))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--parts",
        nargs="+",
        default=[
            "chain",
            "lattice",
            "packing",
            "poly",
            "transmission",
            "packing3d",
            "sgap",
            "sgap_relax",
            "s3d_waves",
        ],
    )
    ap.add_argument("--quick", action="store_true", help="toy sizes")
    ap.add_argument("--out", default=str(RESULTS))
    ap.add_argument("--keep", default=None, help="save raw arrays (s3d_waves) in this folder")
    args = ap.parse_args(argv)
    global KEEP
    KEEP = None if args.keep is None else Path(args.keep)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    tag = "_quick" if args.quick else ""
    res_path = out / f"waves{tag}.json"
    res = json.loads(res_path.read_text()) if res_path.exists() else {}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        if "chain" in args.parts:
            res["chain"], data = part_chain(work, args.quick)
            plot_chain(data, out / f"waves_chain{tag}.png")
            print(res["chain"], flush=True)
        if "lattice" in args.parts:
            res["lattice"] = part_lattice(work, args.quick)
        if "packing" in args.parts:
            res["packing"] = part_packing(work, args.quick)
        if "poly" in args.parts:
            res["poly"], spectra = part_poly(work, args.quick)
            plot_poly(res["poly"], spectra, out / f"waves_polydispersity{tag}.png")
        if "transmission" in args.parts:
            res["transmission"] = part_transmission(work, args.quick)
            plot_transmission(res["transmission"], out / f"waves_transmission{tag}.png")
        plain = {"packing3d": part_packing3d, "sgap": part_sgap, "sgap_relax": part_sgap_relax}
        plain.update(s3d_probe=part_s3d_probe, s3d_waves=part_s3d_waves)
        plain.update(s3d_protocol=part_s3d_protocol)
        for name, part in plain.items():  # the parts without a figure, in this order
            if name in args.parts:
                res[name] = part(work, args.quick)
    res_path.write_text(json.dumps(res, indent=1))
    write_md(res, out / f"waves{tag}.md")
    print((out / f"waves{tag}.md").read_text())


if __name__ == "__main__":
    main()
