"""``type = "die"``: uniaxial compaction between fixed side walls (the die), loaded and unloaded."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dem.protocols.config import Protocol
from dem.protocols.drivers import recorder_state, register, restore_recorder
from dem.protocols.walled import WalledBiaxialDriver
from dem.timeseries import Recorder


@dataclass(frozen=True)
class Die(Protocol):
    """Die compaction: the walled sample (prepared as for ``walled_biaxial``) between fixed
    side walls (2D: two, 3D: four) and a fixed bottom wall, the top wall driven down, then
    back up (unloading).

    ``control = "strain"``: the box height follows the cosine law of ``walled_biaxial``,
    from ``z0`` to ``z0 (1 - strain)`` over half a period with the peak rate ``r`` (the
    axial rate whose ``sqrt(2 dev D : dev D)`` is the target strain rate of
    ``inertial_number``), stopping early when given ``stress`` [Pa; N/m in 2D] is reached
    by the top wall; the unloading follows the same law back towards ``z0``.
    ``control = "stress"``: the top wall is a force servo (the walled box's gain) whose
    target ramps linearly from the initial top-wall stress to ``stress`` (required) over
    ``strain / r``, and back down.

    Unloading removes the fraction ``unload`` of the loading's axial stress increment (1:
    back to the initial stress; 0: no unloading). The walls have the particles' contact law,
    friction included (``wall_friction = true``, the default: the Janssen die), or the
    normal law alone (``wall_friction = false``: the walls carry principal stresses and the
    top and bottom wall stresses are equal). The engine's walls take the particles' friction
    coefficient: a separate wall coefficient is not available.

    Stresses are compression positive: ``axial_stress`` (top wall force over its area),
    ``bottom_stress`` (the bottom wall's), ``lateral_stress`` (mean over the side walls),
    ``stress_ratio`` = lateral / axial (K0 during loading), ``side_wall_shear`` (the axial
    force the side walls carry, over the top area: by force balance ``axial_stress -
    bottom_stress`` up to the particles' inertia) and ``side_wall_friction`` (``sum |f_t| /
    sum f_n`` over the side-wall contacts, the mobilised wall friction).
    """

    type: str = "die"
    strain: float = 0.01
    stress: float | None = None
    control: str = "strain"
    unload: float = 1.0
    wall_friction: bool = True


def wall_push(s, k: int) -> float:
    """Normal force [N; N/m in 2D] of the particles on wall ``k`` (positive: pushed)."""
    return float(-s.wall_f[k] @ s.wall_n[k])


class _DieWalls:
    """The die's measurements on the walled box ``box`` (a :class:`walled._WallBox`): wall
    ``2a`` is the low face of axis a, ``2a + 1`` the high one; the last axis is axial."""

    def __init__(self, box, d):
        self.box, self.d, self.ax = box, d, d - 1

    def areas(self, s):
        e = self.box.edges(s)
        return e, np.array([float(np.prod(np.delete(e, a))) for a in range(self.d)])

    def measure(self, s) -> dict:
        d, ax = self.d, self.ax
        e, area = self.areas(s)
        top = wall_push(s, 2 * ax + 1) / area[ax]
        bottom = wall_push(s, 2 * ax) / area[ax]
        side = [k for a in range(d - 1) for k in (2 * a, 2 * a + 1)]
        lat = float(np.mean([wall_push(s, k) / area[k // 2] for k in side]))
        # the axial force the side walls take from the particles (their friction), over A_ax
        shear = -float(sum(s.wall_f[k][ax] for k in side)) / area[ax]
        c = s.contacts()
        w = -1 - c["j"][c["j"] < 0]
        f = c["force"][c["j"] < 0]
        on_side = np.isin(w, side)
        nw = s.wall_n[w[on_side]]
        fs = f[on_side]
        fn = np.einsum("ca,ca->c", fs, nw)
        ft = np.linalg.norm(fs - fn[:, None] * nw, axis=1)
        mob = float(ft.sum() / fn.sum()) if fn.sum() > 0 else float("nan")
        return {
            "axial_stress": top,
            "bottom_stress": bottom,
            "lateral_stress": lat,
            "stress_ratio": lat / top if top > 0 else float("nan"),
            "side_wall_shear": shear,
            "side_wall_friction": mob,
            "box_height": float(e[ax]),
            "box_width": float(np.mean(e[:ax])),
        }


@register
class DieDriver(WalledBiaxialDriver):
    """Die compaction on the walled sample of :meth:`WalledBiaxialDriver.prepare_walled`."""

    config = Die

    def drive(self, sample):
        """Load and unload the die (see :class:`Die`); returns ``(ws, rec)``.

        Under strain control the box height follows the cosine law of ``walled_biaxial`` in
        each phase, ``h(t) = h_a + (h_b - h_a) (1 - cos w t) / 2`` over half a period
        (``w = 2 r / strain``: peak rate r; the wall's speed is set every 50 steps so that
        the height is on the law at the chunk's end), so the wall starts and stops at rest.
        (A constant speed with a linear ramp over a tenth of the phase, tried first, rang the
        box's acoustic mode at N = 3200: top and bottom wall stresses then differed by
        +-10-15 % through the loading, against 0.5 % at N = 800.)"""
        ws, box = sample
        prot, d = self.prot, self.d
        ax = d - 1
        units = "Pa" if d == 3 else "N m-1"
        die = _DieWalls(box, d)
        extra = {
            "axial_stress": (units, "top wall normal force over its area (compression positive)"),
            "bottom_stress": (units, "bottom wall normal force over its area"),
            "lateral_stress": (units, "mean side wall normal force over area"),
            "stress_ratio": ("1", "lateral over axial (top wall) stress"),
            "side_wall_shear": (units, "axial force on the side walls over the top wall area"),
            "side_wall_friction": ("1", "sum |f_t| / sum f_n over the side wall contacts"),
            "box_height": ("m", "distance between the bottom and the top wall"),
            "box_width": ("m", "mean distance between opposite side walls"),
        }
        rec = Recorder(ws, box=box.edges, density=self.spec.density, extra=extra)
        resumed = self.resumed_state("die")  # continuing from a checkpoint of a phase
        out = self._sampler(rec, die.measure)
        if resumed is None:
            for a in range(d):  # the die: every wall fixed but the top one
                ws.set_wall(2 * a + 1, velocity=np.zeros(d))
            rec.observe(ws, **die.measure(ws))
            z0 = float(box.edges(ws)[ax])
            s0 = die.measure(ws)["axial_stress"]
            area = die.areas(ws)[1]
        else:
            restore_recorder(rec, resumed["recorder"])
            z0, s0 = float(resumed["z0"]), float(resumed["s0"])
            area = np.array(resumed["area"], float)
        r = self.rate / math.sqrt(2.0 * (d - 1) / d)  # sqrt(2 dev D : dev D) = rate
        t_load = prot.strain / r  # the stress ramp's duration
        omega = 2.0 * r / prot.strain
        t_phase = math.pi / omega
        steps = max(1, round(t_phase / ws.dt))
        chunk = 50
        n_out = max(1, prot.outputs // 2)
        gain = z0 / (box.M * area[ax] * box.tau_test)

        def phase(sign, start, end, bar):
            """One phase: the top wall down (sign +1) or up (-1), from stress ``start``
            towards ``end``; stops at ``end`` (or after ``steps``)."""
            at = resumed if resumed is not None and resumed["sign"] == sign else None
            if at is None:
                t1 = ws.time
                h_a = float(box.edges(ws)[ax])
                k0, done, stop = 0, 0, None
            else:  # the walls are the checkpoint's
                t1, h_a = float(at["t1"]), float(at["h_a"])
                k0, done, stop = int(at["k"]), int(at["done"]), int(at["stop"])
            h_b = z0 * (1.0 - prot.strain) if sign > 0 else z0
            where = {}  # the output block running (for a checkpoint)

            def state():
                return {
                    "recorder": recorder_state(rec),
                    "box": box.state(),
                    **{"z0": z0, "s0": s0, "area": area, "sign": sign},
                    **{"start": start, "end": end, "t1": t1, "h_a": h_a, **where},
                }

            def drive_wall(s):
                bar(s)
                t = s.time - t1
                if prot.control == "stress":
                    frac = min(1.0, t / t_load)
                    tgt = max(0.0, start + frac * (end - start))
                    s.set_wall(
                        2 * ax + 1,
                        target_force=tgt * area[ax],
                        gain=gain,
                        max_velocity=box.v_test,
                    )
                    return
                t_next = min(t + chunk * s.dt, t_phase)
                h = h_a + (h_b - h_a) * 0.5 * (1.0 - math.cos(omega * t_next))
                v = np.zeros(d)
                v[ax] = (h - float(box.edges(s)[ax])) / (chunk * s.dt)
                s.set_wall(2 * ax + 1, velocity=v)

            def control(s):
                drive_wall(s)
                self.maybe_checkpoint(s, "die", state)

            if at is None:
                drive_wall(ws)
            for k in range(k0, n_out):
                n = round(steps * (k + 1) / n_out) - done
                if stop is None:
                    stop = ws.step_count + n  # the block's last step
                where.update(k=k, done=done, stop=stop)
                ws.run(stop - ws.step_count, callback=control, chunk=chunk)
                stop = None
                out.write(ws)
                done += n
                if sign * (rec.last["axial_stress"] - end) >= 0:
                    break
            return done

        with self.progress_bar(2 * steps, ws) as bar:
            target = prot.stress if prot.stress is not None else math.inf
            if resumed is None or resumed["sign"] > 0:
                self.info["loading_steps"] = phase(1.0, s0, target, bar)
                peak = rec.last["axial_stress"]
            else:  # resumed in the unloading
                peak = float(resumed["start"])
            if prot.unload > 0:
                stop = peak - prot.unload * (peak - s0)
                self.info["unloading_steps"] = phase(-1.0, peak, stop, bar)
        ws.set_wall(2 * ax + 1, velocity=np.zeros(d))
        self.info["axial_rate"] = r
        self.info["initial_axial_stress"] = float(s0)
        return ws, rec

    @classmethod
    def results(cls, ds, cfg, late):
        """K0 (tangent and secant), the loading and unloading stiffnesses, the wall stress
        transmission and the Janssen prediction of it (see :func:`die_results`)."""
        return die_results(ds, cfg.scene.dimension)


def _slope(x, y):
    if x.size < 2 or np.ptp(x) == 0:
        return float("nan")
    return float(np.polyfit(x, y, 1)[0])


def compaction_results(axial_strain, axial_stress, lateral_stress) -> dict:
    """K0 and the stiffnesses of a loading-unloading curve of uniaxial compaction.

    Parameters
    ----------
    axial_strain : array_like
        Axial strain [1], compression positive; the loading is the samples up to its
        largest value, the unloading those after.
    axial_stress, lateral_stress : array_like
        Axial and lateral stress [Pa; N/m in 2D], compression positive.

    Returns
    -------
    dict
        ``k0_tangent``: slope of lateral against axial stress over the loading's second
        half in stress (where the sample has left its start); ``k0_secant``: their ratio at
        the end of loading; ``loading_stiffness``: slope of axial stress against axial
        strain over the same samples; ``unloading_stiffness``: the same over the first half
        (in stress) of the unloading (NaN with fewer than three samples there) [Pa; N/m in
        2D]; ``peak_axial_strain``, ``peak_axial_stress``.
    """
    ea = np.asarray(axial_strain, float)
    top = np.asarray(axial_stress, float)
    lat = np.asarray(lateral_stress, float)
    k = int(np.argmax(ea))
    s0, sp = top[0], top[k]
    half = np.flatnonzero(top[: k + 1] >= s0 + 0.5 * (sp - s0))
    un = k + np.flatnonzero(top[k:] >= sp - 0.5 * (sp - s0))
    return {
        "peak_axial_strain": float(ea[k]),
        "peak_axial_stress": float(sp),
        "k0_tangent": _slope(top[half], lat[half]),
        "k0_secant": float(lat[k] / sp),
        "loading_stiffness": _slope(ea[half], top[half]),
        "unloading_stiffness": _slope(ea[un], top[un]) if un.size > 2 else float("nan"),
    }


def die_results(ds, d: int) -> dict:
    """Scalar results of a die time series ``ds`` (the ``die`` protocol's variables):
    :func:`compaction_results` of the top-wall and lateral stresses against the axial
    strain, and ``transmission``: bottom over top wall stress at the end of loading;
    ``janssen_transmission``: ``exp(-mu' K H P / A)`` from the measured side-wall friction
    mu' and ``K`` = lateral over the mean of top and bottom stress at that sample (P / A:
    the side-wall perimeter over the cross-section, ``2 (d - 1) / W`` for a box of width
    W); ``side_wall_friction_end``: that mu'.
    """
    ea = ds["strain"].values[:, d - 1, d - 1]
    top = ds["axial_stress"].values
    lat = ds["lateral_stress"].values
    out = compaction_results(ea, top, lat)
    k = int(np.argmax(ea))
    sp = top[k]
    bot = ds["bottom_stress"].values[k]
    out["transmission"] = float(bot / sp)
    H, W = float(ds["box_height"].values[k]), float(ds["box_width"].values[k])
    K = lat[k] / (0.5 * (sp + bot))
    mu = float(ds["side_wall_friction"].values[k])
    out["janssen_transmission"] = float(math.exp(-mu * K * H * 2.0 * (d - 1) / W))
    out["side_wall_friction_end"] = mu
    return out
