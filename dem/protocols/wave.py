"""``type = "wave"``: a pulse or a vibrating wall at x = 0 of a long sample (sound propagation).

The sample is long along x and periodic along every axis it fills: a pre-compressed chain
(``geometry = "chain"``: a row of disks or spheres along x, free across), a regular lattice
(``"lattice"``: triangular rows of disks along x in 2D, a face-centred cubic crystal with
its cube axes along x, y, z in 3D), or the periodic packing of the scene repeated ``copies``
times along x (``"packing"``: prepared as for the element tests, so its size distribution is
the scene's). Chain and lattice sit on the lattice of spacing ``a = d (1 - compression)``
(d the scene's diameter ``2 radius``), so every neighbour pair overlaps by ``compression d``;
``polydispersity`` = Delta a draws the radii as ``radius (1 + Delta a u)``, u uniform in
[-1, 1], at the same positions (Mouraille's weakly polydisperse lattices: the masses vary
and contacts with ``Delta a`` above ``compression`` may open).

At t = 0 the source, the particles of the first layer (centres within a quarter diameter
of x = 0, the cell's origin, across the periodic boundary; the slab of one mean diameter
above it in a packing, without its rattlers), get the velocity
``v_0 = amplitude d_mean sqrt(k2 / m_mean)`` along x (``polarisation = "P"``) or along y
(``"S"``); the pulse (a delta in time: a broad band of frequencies) runs both ways along x
from x = 0 and meets itself at x = L/2. ``amplitude`` is about the strain the pulse carries
(``v_0 / c`` with ``c = d sqrt(k2/m)`` the chain's speed): below ``compression`` no contact
of a chain or lattice opens. The contacts then have the restitution ``wave_restitution``
(1: no dashpot); ``relax`` > 0 first minimises the final sample (the tiled packing as a
whole, or the lattice) for that many contact durations with the scene's restitution by
quenched dynamics (:func:`minimise`: the velocities are set to zero whenever the kinetic
energy fell over the last quarter t_c; a polydisperse lattice is not in equilibrium as
built, and a tiled packing is not where its cell was), and ends at rest. A tiled packing
is first given random velocities of ``1e-12 d_mean sqrt(k2 / m_mean)`` (the scene's
seed): its copies are identical, and an exactly periodic state can be a saddle of the
energy that symmetric motion never leaves. The largest net force on a particle over the
mean contact force at the end is the attr ``relaxed_force_imbalance``.

``source = "vibrating"`` drives the same source layer instead as a vibrating wall: its
particles move rigidly with the prescribed displacement
``u(t) = (v_0 / omega) s(t / T_r) sin(omega t)`` along x (P) or y (S), omega = 2 pi
``frequency``, where s is the C-infinity smooth step from 0 to 1 over the ramp
``T_r = ramp / frequency`` (``s(x) = g(x) / (g(x) + g(1 - x))``, ``g(x) = exp(-1/x)``): its
spectrum falls off faster than any power of omega - omega_0, so the ramp launches no
broadband transient and a source above a cut-off launches no propagating wave. ``v_0`` is
the same velocity as the pulse's (``amplitude``): the peak velocity once ramped up, about
the strain the wave carries. The source particles' velocities (their rotation held at zero)
are those of the displacement's secant over every chunk of at most 1/32 period, so the
displacement is exact at the chunks' ends. A steady monochromatic wave then runs both ways
from x = 0; below the chain's cut-off ``omega_max = 2 sqrt(k/m)`` it travels with the phase
speed of ``omega = omega_max |sin(k a / 2)|``, above it decays from site to site
(``cosh(kappa / 2) = omega / omega_max``). :func:`micromacro.waves.lock_in` reads the
amplitude and phase of a station's signal at the source frequency.

The test writes ``outputs`` equally spaced frames over ``duration`` contact durations: the
contract-2 time series of the whole sample, and with ``trajectory = true`` the contract-1
trajectory (one frame per sample by default) that :func:`micromacro.waves.line_fields`
coarse-grains onto stations along x. A station signal's time-FFT and the space-time FFT of
the line (:mod:`micromacro.waves`) give the power spectrum and the dispersion relation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from dem.protocols import build
from dem.protocols.config import Protocol, ProtocolError
from dem.protocols.drivers import Driver, recorder_state, register, restore_recorder
from dem.scene import Domain, Particles, Scene
from dem.simulation import Simulation
from dem.timeseries import Recorder


@dataclass(frozen=True)
class Wave(Protocol):
    """A pulse through a long periodic sample (see the module text).

    Parameters
    ----------
    geometry : {"chain", "lattice", "packing"}
    layers : int
        Chain: particles along x; lattice: layers along x (triangular: particles per row;
        fcc: atomic planes, even, spacing ``a / sqrt 2``).
    cross : int
        Lattice only: the cross-section (triangular: ``2 cross`` rows; fcc: ``cross`` cubic
        cells per axis).
    copies : int
        Packing only: the prepared periodic cell repeated along x.
    compression : float
        Chain, lattice: overlap of the neighbour contacts over the diameter.
    polydispersity : float
        Chain, lattice: Delta a of the radii ``radius (1 + Delta a u)``.
    polarisation : {"P", "S"}
        The source's velocity along x (longitudinal) or y (transverse).
    source : {"pulse", "vibrating"}
        A velocity pulse at t = 0 or a wall vibrating at ``frequency`` (module text).
    frequency : float, optional
        Vibrating source: its frequency f [Hz] (omega = 2 pi f); required for it.
    ramp : float
        Vibrating source: cycles of its smooth ramp-up ``T_r f``.
    amplitude : float
        Source velocity over ``d_mean sqrt(k2 / m_mean)`` (about the pulse's strain; the
        vibrating source's peak velocity).
    duration : float
        Length of the run after the pulse [contact durations t_c].
    wave_restitution : float
        Normal restitution of the contacts during the run (1: undamped; the scene's
        ``restitution`` is that of the preparation and of ``relax``).
    relax : float
        Contact durations of relaxation of the final sample before the pulse (scene
        restitution, quenched dynamics: :func:`minimise`); 0: none. Attrs: the kinetic over
        elastic energy at its end ``relaxed_energy_ratio``, the largest net force over the
        mean contact force ``relaxed_force_imbalance`` and the quenches ``relax_quenches``.
    """

    type: str = "wave"
    geometry: str = "lattice"
    layers: int = 64
    cross: int = 3
    copies: int = 4
    compression: float = 1e-3
    polydispersity: float = 0.0
    polarisation: str = "P"
    source: str = "pulse"
    frequency: float | None = None
    ramp: float = 3.0
    amplitude: float = 1e-4
    duration: float = 100.0
    wave_restitution: float = 1.0
    relax: float = 0.0
    outputs: int = 400
    trajectory_every: int = 1


def lattice_sites(geometry: str, dim: int, layers: int, cross: int, a: float):
    """Sites [m] and the rectangular periodic cell edges [m] of the chain or lattice of
    nearest-neighbour distance ``a`` (see :class:`Wave`); chain: the cell is 4a wide across
    (periodic, but no particle meets its image).

    Returns ``(positions (N, d), edges (d,), periodic (d,))``. The fcc lattice (3D) has
    ``layers // 2`` cubic cells along x: an even ``layers`` is a rule of the run's schema
    (:data:`dem.protocols.schema.RUN_RULES`)."""
    if geometry == "chain":
        x = np.zeros((layers, dim))
        x[:, 0] = a * np.arange(layers)
        x[:, 1:] = 2.0 * a
        edges = np.full(dim, 4.0 * a)
        edges[0] = layers * a
        return x, edges, (True,) * dim
    if dim == 2:  # triangular: rows along x, 2 cross rows (periodic across)
        rows = 2 * cross
        h = a * math.sqrt(3.0) / 2.0
        n, j = np.meshgrid(np.arange(layers), np.arange(rows), indexing="ij")
        x = np.stack([a * (n + 0.5 * (j % 2)), h * j], axis=-1).reshape(-1, 2)
        return x, np.array([layers * a, rows * h]), (True, True)
    A = a * math.sqrt(2.0)  # cube edge
    basis = np.array([[0, 0, 0], [0.5, 0.5, 0], [0.5, 0, 0.5], [0, 0.5, 0.5]])
    cells = np.stack(
        np.meshgrid(np.arange(layers // 2), np.arange(cross), np.arange(cross), indexing="ij"),
        axis=-1,
    ).reshape(-1, 3)
    x = (A * (cells[:, None, :] + basis[None, :, :])).reshape(-1, 3)
    return x, np.array([layers // 2 * A, cross * A, cross * A]), (True, True, True)


def smooth_step(x):
    """The C-infinity step from 0 (x <= 0) to 1 (x >= 1): ``g(x) / (g(x) + g(1 - x))`` with
    ``g(x) = exp(-1/x)`` for x > 0, else 0 (every derivative is 0 at both ends)."""
    x = np.clip(np.asarray(x, float), 0.0, 1.0)
    with np.errstate(divide="ignore"):
        g0 = np.where(x > 0, np.exp(-1.0 / np.where(x > 0, x, 1.0)), 0.0)
        g1 = np.where(x < 1, np.exp(-1.0 / np.where(x < 1, 1.0 - x, 1.0)), 0.0)
    return g0 / (g0 + g1)


def vibrating_displacement(t, velocity: float, frequency: float, ramp: float):
    """The vibrating source's displacement [m] at times ``t`` [s]:
    ``(v_0 / omega) s(t f / ramp) sin(omega t)``, omega = 2 pi f (see the module text)."""
    t = np.asarray(t, float)
    omega = 2.0 * math.pi * frequency
    return velocity / omega * smooth_step(t * frequency / ramp) * np.sin(omega * t)


def minimise(sim, tc_count: float, check: float = 0.25, state=None, callback=None) -> dict:
    """Quenched dynamics: run ``sim`` for ``tc_count`` contact durations in chunks of
    ``check`` t_c and set the velocities (and spins) to zero whenever the kinetic energy
    fell over the last chunk (past a maximum of the motion along the forces).

    Unlike zeroing the velocities at fixed intervals whatever the motion, the soft modes
    accelerate freely between quenches, so the state reaches force balance (see
    :func:`force_imbalance`). The damping is the scene's.

    Parameters
    ----------
    sim : Simulation
        Minimised in place.
    tc_count : float
        Total length [contact durations t_c]: ``round(tc_count / check)`` chunks.
    check : float
        Chunk length [t_c] between two looks at the kinetic energy.
    state : dict, optional
        A previous call's returned state to continue from (a resumed checkpoint): the
        chunks done, the kinetic energy at the end of the last one and the quenches.
    callback : callable, optional
        ``callback(sim, state)`` after every chunk (a checkpoint's hook).

    Returns
    -------
    dict
        ``{"chunks": int, "previous_kinetic_energy": float [J], "quenches": int}``.
    """
    if not (tc_count >= 0 and check > 0):
        raise ValueError(f"minimise: tc_count = {tc_count!r} must be >= 0, check = {check!r} > 0")
    n = max(1, round(check * sim.t_c / sim.dt))
    st = {"chunks": 0, "previous_kinetic_energy": 0.0, "quenches": 0}
    if state is not None:
        st = {k: type(v)(state[k]) for k, v in st.items()}
    for _ in range(st["chunks"], int(round(tc_count / check))):
        sim.run(n, chunk=n)
        ek = float(sim.kinetic_energy() + sim.rotational_energy())
        if ek < st["previous_kinetic_energy"]:
            sim.v[:] = 0.0
            sim.w[:] = 0.0
            st["quenches"] += 1
            ek = 0.0
        st["previous_kinetic_energy"] = ek
        st["chunks"] += 1
        if callback is not None:
            callback(sim, dict(st))
    return st


def force_imbalance(sim) -> float:
    """The largest net contact force on a particle of ``sim`` over the mean contact force
    (dimensionless; 0 in a static state; NaN without contacts). Contact forces only: no
    body force acts in a periodic sample."""
    c = sim.contacts()
    pair = (c["j"] >= 0) & (c["overlap"] > 0)
    if not np.any(pair):
        return float("nan")
    net = np.zeros((sim.N, sim.dim))
    np.add.at(net, c["i"][pair], c["force"][pair])
    np.add.at(net, c["j"][pair], -c["force"][pair])
    mean = np.mean(np.linalg.norm(c["force"][pair], axis=1))
    return float(np.max(np.linalg.norm(net, axis=1)) / mean)


class _Vibrator:
    """Moves the source particles (prescribed: ``sim.fixed``) with the vibrating
    displacement, the secant velocity over each coming chunk (a callback of
    :meth:`Driver.run_steps` between chunks; the next chunk's length follows
    :meth:`Simulation.run`'s rule: at most ``chunk`` steps, ending at the sampling every
    ``every`` steps and at the end)."""

    def __init__(self, sim, source, axis, velocity, frequency, ramp, chunk, every, pulse):
        self.source, self.axis, self.chunk, self.every = source, axis, chunk, every
        self.args = (velocity, frequency, ramp)
        self.t0, self.end = pulse["t0"], int(pulse["end"])  # the source's start, the run's end
        sim.fixed[source] = 1
        sim.v[source] = 0.0
        sim.w[source] = 0.0
        self(sim)

    def __call__(self, sim):
        k = sim.step_count
        n = min(self.chunk, self.every - k % self.every, self.end - k)
        if n <= 0:
            return
        t = sim.time - self.t0
        u0, u1 = vibrating_displacement([t, t + n * sim.dt], *self.args)
        sim.v[self.source, self.axis] = (u1 - u0) / (n * sim.dt)


@register
class WaveDriver(Driver):
    """Builds the long sample (:meth:`start`), kicks the source and records the run
    (:meth:`drive`).

    Checkpoints (``checkpoint_every``): the packing's preparation (phase ``"prepare"``), the
    chunks of ``relax`` (``"relax"``: the state of :func:`minimise`), the sample at rest
    (``"started"``) and the run after the pulse (``"wave"``: the source particles, the
    pulse's start time and step, the sampling interval, the end step and the series so far).
    A source acts from the pulse's start on: its state at a resume is the elapsed time
    ``sim.time - t0`` (and step), so a source that acts over time needs nothing more."""

    config = Wave
    checkpointable = True
    sheared = False  # no imposed rate: no achieved inertial number
    preparation_phases = ("prepare", "relax")

    def _contact(self, restitution):
        return build.contact_law(replace(self.spec, restitution=restitution))

    def start(self):
        """The long sample at rest (relaxed when ``relax`` > 0): a :class:`Simulation`."""
        prot, spec, d = self.prot, self.spec, self.d
        at = self.resumed_state("relax")  # resumed between two chunks of the minimiser
        if at is not None:
            scene = None
        elif prot.geometry == "packing":
            sim, _ = self.prepare()
            scene = self._tiled(sim)
            if self.traj is not None:  # the preparation's: the wave's replaces it (drive)
                self.traj.close()
                self.traj = None
        else:
            a = 2.0 * spec.radius * (1.0 - prot.compression)
            x, edges, per = lattice_sites(prot.geometry, d, prot.layers, prot.cross, a)
            rng = np.random.default_rng(spec.seed)
            r = np.full(len(x), spec.radius)
            if prot.polydispersity > 0:
                r = spec.radius * (1.0 + prot.polydispersity * rng.uniform(-1, 1, len(x)))
            lo = np.zeros(d)
            scene = Scene(
                Particles(r, x, density=spec.density),
                self._contact(prot.wave_restitution if prot.relax == 0 else spec.restitution),
                Domain(lo=tuple(lo), hi=tuple(lo + edges), periodic=per),
                track_energy=True,
                seed=spec.seed,
            )
            self.info["layer_spacing"] = a
        if prot.relax > 0:
            sim = Simulation(scene) if at is None else self._resumed_sim
            if at is None and prot.geometry == "packing":  # off an exactly periodic saddle
                m, r = float(np.mean(sim.mass)), float(np.mean(sim.radius))
                v = 1e-12 * 2.0 * r * math.sqrt(spec.k2 / m)
                sim.v[:] = v * np.random.default_rng(spec.seed).standard_normal(sim.v.shape)
            st = minimise(
                sim,
                prot.relax,
                state=at,
                callback=lambda s, st: self.maybe_checkpoint(s, "relax", lambda: st),
            )
            ek = sim.kinetic_energy() + sim.rotational_energy()
            self.info["relaxed_energy_ratio"] = ek / max(sim.energies()["elastic"], 1e-300)
            self.info["relax_quenches"] = st["quenches"]
            sim.v[:] = 0.0
            sim.w[:] = 0.0
            scene = build.rebuild(sim, contact=self._contact(prot.wave_restitution))
        out = Simulation(scene)
        if prot.relax > 0:  # of the sample handed to the pulse (at rest: no dashpot force)
            self.info["relaxed_force_imbalance"] = force_imbalance(out)
        return out

    def _tiled(self, sim) -> Scene:
        """The prepared periodic packing ``sim`` repeated ``copies`` times along x, at rest."""
        H = sim.H
        if np.max(np.abs(H - np.diag(np.diag(H)))) > 1e-12 * np.max(np.abs(H)):
            raise RuntimeError("wave: the prepared cell is not rectangular")
        n = self.prot.copies
        x0 = sim.positions
        x = np.concatenate([x0 + c * H[:, 0] for c in range(n)])
        cell = H.copy()
        cell[:, 0] *= n
        return Scene(
            Particles(np.tile(sim.radius, n), x, mass=np.tile(sim.mass, n)),
            self._contact(
                self.prot.wave_restitution if self.prot.relax == 0 else self.spec.restitution
            ),
            Domain(lo=tuple(sim.origin), cell=tuple(map(tuple, cell))),
            track_energy=True,
            seed=self.spec.seed,
        )

    def drive(self, sim):
        """Kick the source and run ``duration`` t_c, sampling ``outputs`` times."""
        prot = self.prot
        at = self.resumed_state("wave")  # resumed in the run after the pulse
        self._open_traj(sim)  # (a resumed run's is open: the file so far, continued)
        d_mean = 2.0 * float(np.mean(sim.radius))
        m_mean = float(np.mean(sim.mass))
        v0 = prot.amplitude * d_mean * math.sqrt(self.spec.k2 / m_mean)
        length = float(sim.H[0, 0])
        s = sim.positions[:, 0] - sim.origin[0]
        left_out = 0  # rattlers of the source slab, not kicked
        if at is not None:
            source = np.asarray(at["source"], dtype=np.int64)
            left_out = int(at.get("rattlers_left_out", 0))
        elif prot.geometry == "packing":
            # the slab without its rattlers: a kicked rattler flies on at v_0 (a drift of
            # its slab's mean displacement that grows as v_0 t), not carried by the wave
            slab, rat = s < d_mean, self._rattlers(sim)
            source = np.flatnonzero(slab & ~rat)
            left_out = int(np.count_nonzero(slab & rat))
        else:  # the sites at x = 0, whichever side of the boundary relaxation moved them to
            s = (s + 0.5 * length) % length - 0.5 * length
            source = np.flatnonzero(np.abs(s) < 0.25 * d_mean)
        if source.size == 0:
            raise RuntimeError("wave: no particle in the source layer at x = 0")
        rec = Recorder(sim, density=self.spec.density)
        axis = 0 if prot.polarisation == "P" else 1
        if at is None:
            steps = max(prot.outputs, round(prot.duration * sim.t_c / sim.dt))
            every = max(1, steps // prot.outputs)
            chunk = None
            if prot.source == "pulse":
                sim.v[source, axis] += v0
            else:
                chunk = min(self._vibrating_chunk(sim), every)
                while every % chunk:  # a divisor of the sampling interval: chunks of equal length
                    chunk -= 1
            pulse = {"t0": sim.time, "step0": sim.step_count, "every": every, "chunk": chunk}
            pulse["end"] = sim.step_count + every * prot.outputs
        else:  # the source's start, the sampling and the series are the checkpoint's
            pulse = {k: at[k] for k in ("t0", "step0", "every", "end", "chunk")}
            restore_recorder(rec, at["recorder"])
        every, chunk = int(pulse["every"]), pulse["chunk"]
        vib = None
        if prot.source == "vibrating":
            f, ramp = prot.frequency, prot.ramp
            # from the source's start time and end step alone: a resumed run moves the
            # source layer exactly as the uninterrupted one does from the same step on
            vib = _Vibrator(sim, source, axis, v0, f, ramp, int(chunk), every, pulse)
            self.info.update(
                {
                    "source_frequency": f,
                    "source_displacement_amplitude": v0 / (2.0 * math.pi * f),
                    "ramp_time": ramp / f,
                }
            )

        def state():
            out = {"source": source, "rattlers_left_out": left_out, **pulse}
            return {**out, "recorder": recorder_state(rec)}

        def control(s):
            if vib is not None:
                vib(s)
            self.maybe_checkpoint(s, "wave", state)

        with self.progress_bar(pulse["end"] - pulse["step0"], sim) as bar:
            self.run_steps(
                sim,
                pulse["end"] - sim.step_count,
                rec,
                every,
                callback=control,
                chunk=chunk,
                bar=bar,
            )
        self.info.update(
            {
                "source_particles": int(source.size),
                "source_rattlers_left_out": left_out,
                "source_velocity": v0,
                "sample_length": length,
                "sample_particles": int(sim.N),
                "mean_mass": m_mean,
                "sample_interval": every * sim.dt,
                "chain_speed": d_mean * math.sqrt(self.spec.k2 / m_mean),
                "chain_cutoff_frequency": math.sqrt(self.spec.k2 / m_mean) / math.pi,
                "source": prot.source,
            }
        )
        return sim, rec

    def _rattlers(self, sim) -> np.ndarray:
        """Rattler mask of ``sim``'s contact network (:func:`dem.timeseries.rattlers`:
        fewer than d + 1 contacts frictionless, 2 frictional, iterated); the count is the
        attr ``source_rattlers_left_out`` (those of the source slab)."""
        from dem.timeseries import is_frictional, rattlers

        c = sim.contacts()
        pair = (c["j"] >= 0) & (c["overlap"] > 0)
        fric = is_frictional(sim.scene.contact)
        return rattlers(c["i"][pair], c["j"][pair], sim.N, sim.dim, frictional=fric)

    def _vibrating_chunk(self, sim) -> int:
        """Steps per velocity update of the vibrating source (at most 1/32 period); refuses a
        frequency the time step does not resolve (fewer than 10 steps per period)."""
        period = 1.0 / self.prot.frequency
        if period < 10.0 * sim.dt:
            raise ProtocolError(
                f"protocol.frequency = {self.prot.frequency!r}: the period is fewer than 10 "
                f"time steps (dt = {sim.dt:.4g} s): at most {0.1 / sim.dt:.4g} Hz"
            )
        return max(1, int(period / (32.0 * sim.dt)))
