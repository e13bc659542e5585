"""Plots of an element-test time series (contract 2).

Every function draws into a new figure, or into an existing Axes given as ``ax=``, and
returns the :class:`matplotlib.figure.Figure`; with ``path`` it also writes a PNG there (and
closes a figure it made itself, so batch runs do not pile figures up). The module does not
choose a matplotlib backend: scripts and CI set ``MPLBACKEND=Agg``, notebooks keep theirs.

>>> from dem.plots import plot_all, plot_sD
>>> plot_all(ds, "out/")          # stress_strain.png, volumetric_strain.png, sD.png, fabric.png
>>> fig = plot_sD(ds)             # a Figure, e.g. shown inline in a notebook
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from contracts.atomic import save_figure_atomic


def _axes(ax, figsize=(5, 3.6)):
    """(figure, axes, made_here) for ``ax`` (None: a new pyplot figure)."""
    if ax is not None:
        return ax.figure, ax, False
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=figsize)
    return fig, ax, True


def _finish(fig, path, made_here):
    """Save to ``path`` if given (closing a figure made here) and return the figure."""
    if path is not None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        if made_here:
            fig.tight_layout()
        save_figure_atomic(fig, path, dpi=120)
        if made_here:
            import matplotlib.pyplot as plt

            plt.close(fig)
    return fig


def _title(ds):
    a = ds.attrs
    return f"{a.get('protocol', '')}, {a.get('dimension', '')}D, N = {a.get('particles', '')}"


def plot_stress_strain(ds, path=None, *, ax=None):
    """Principal stresses and pressure (compression positive) against the deviatoric strain.

    Parameters
    ----------
    ds : xarray.Dataset
        Contract-2 time series.
    path : path-like, optional
        Write a PNG there.
    ax : matplotlib.axes.Axes, optional
        Draw on this Axes (default: a new figure).

    Returns
    -------
    matplotlib.figure.Figure
    """
    fig, ax, made = _axes(ax)
    e = ds["deviatoric_strain"].values
    sig = ds["stress"].values
    ev = np.linalg.eigvalsh(0.5 * (sig + np.swapaxes(sig, 1, 2)))
    u = ds["stress"].attrs.get("units", "")
    ax.plot(e, ev[:, -1], label="sigma_1")
    ax.plot(e, ev[:, 0], label="sigma_d")
    ax.plot(e, ds["pressure"].values, "k--", label="p")
    ax.set_xlabel("deviatoric strain e1 - e_d")
    ax.set_ylabel(f"stress [{u}] (compression +)")
    ax.set_title(_title(ds))
    ax.legend()
    return _finish(fig, path, made)


def plot_volumetric_strain(ds, path=None, *, ax=None):
    """Volumetric strain (compression positive) against the deviatoric strain.

    Parameters and return as :func:`plot_stress_strain`.
    """
    fig, ax, made = _axes(ax)
    ax.plot(ds["deviatoric_strain"].values, ds["volumetric_strain"].values)
    ax.set_xlabel("deviatoric strain e1 - e_d")
    ax.set_ylabel("volumetric strain -ln(V/V0) (compression +)")
    ax.set_title(_title(ds))
    return _finish(fig, path, made)


def plot_sD(ds, path=None, *, ax=None):
    """Deviatoric stress fraction s_D = dev sigma / tr sigma against e_D.

    Parameters and return as :func:`plot_stress_strain`.
    """
    fig, ax, made = _axes(ax)
    ax.plot(ds["deviatoric_strain"].values, ds["deviatoric_stress_fraction"].values)
    for key, style in (("friction_angle_peak_deg", "r:"), ("friction_angle_residual_deg", "g:")):
        if key in ds.attrs and ds.attrs.get("dimension") == 2:
            ax.axhline(np.sin(np.radians(ds.attrs[key])), ls=style[1], c=style[0], label=key)
    ax.set_xlabel("deviatoric strain e1 - e_d")
    ax.set_ylabel("s_D = dev sigma / tr sigma")
    ax.set_title(_title(ds))
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7)
    return _finish(fig, path, made)


def plot_fabric(ds, path=None, *, ax=None):
    """Fabric anisotropy (left axis) and non-rattler coordination number (right axis, a
    twin of ``ax``) against the deviatoric strain.

    Parameters and return as :func:`plot_stress_strain`.
    """
    fig, ax, made = _axes(ax)
    e = ds["deviatoric_strain"].values
    ax.plot(e, ds["anisotropy"].values, label="anisotropy 2(F1-F_d)/tr F")
    ax2 = ax.twinx()
    ax2.plot(e, ds["coordination_number_nonrattler"].values, "k--", label="Z (no rattlers)")
    ax.set_xlabel("deviatoric strain e1 - e_d")
    ax.set_ylabel("fabric anisotropy")
    ax2.set_ylabel("coordination number")
    ax.set_title(_title(ds))
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, fontsize=7)
    return _finish(fig, path, made)


def plot_all(ds, out_dir=None) -> list:
    """The four plots, each in its own figure; with ``out_dir`` also the PNGs
    ``stress_strain.png``, ``volumetric_strain.png``, ``sD.png``, ``fabric.png`` there.

    Returns
    -------
    list of matplotlib.figure.Figure
        In that order.
    """
    out = None if out_dir is None else Path(out_dir)

    def at(name):
        return None if out is None else out / name

    return [
        plot_stress_strain(ds, at("stress_strain.png")),
        plot_volumetric_strain(ds, at("volumetric_strain.png")),
        plot_sD(ds, at("sD.png")),
        plot_fabric(ds, at("fabric.png")),
    ]
