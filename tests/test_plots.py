"""Plotting: no backend is forced, every public plot function returns its Figure and draws
on the Axes it is given (so plots work inline in notebooks and inside a user's figure)."""

import os
import subprocess
import sys
from pathlib import Path

import matplotlib
import matplotlib.pyplot as plt
import numpy as np
import pytest
import xarray as xr
from matplotlib.figure import Figure

from constitutive import fits
from constitutive.incremental import StrainPathTest, fit_incremental, integrate
from dem import plots
from micromacro.app import report

ROOT = Path(__file__).resolve().parent.parent


def test_importing_and_plotting_do_not_change_the_backend(tmp_path):
    """Library code used to call matplotlib.use("Agg") (dem.plots on import, the fit and
    report plots on call), which replaced a notebook's inline backend. In a fresh
    interpreter with another backend chosen ("svg", off-screen like Agg), importing every
    package that plots and drawing a plot leaves that backend in place."""
    code = f"""
import matplotlib
before = matplotlib.get_backend()
import dem.plots, constitutive.fitting, constitutive.incremental, micromacro.app.report
import numpy as np
from constitutive import fits
after_import = matplotlib.get_backend()
r = fits.fit_friction_saturation([0.1, 0.2, 0.4, 0.8], [0.3, 0.4, 0.45, 0.47])
r.plot({str(tmp_path / "f.svg")!r})
print(before, after_import, matplotlib.get_backend())
"""
    env = dict(os.environ, MPLBACKEND="svg", PYTHONPATH=str(ROOT))
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
    )
    assert out.stdout.split() == ["svg", "svg", "svg"]


def timeseries():
    """A contract-2 time series with the variables the DEM plots read (2D)."""
    n = 20
    e = np.linspace(0, 0.1, n)
    sig = np.zeros((n, 2, 2))
    sig[:, 0, 0], sig[:, 1, 1] = 1e3 * (1 + e), 1e3
    return xr.Dataset(
        {
            "deviatoric_strain": ("time", e),
            "stress": (("time", "i", "j"), sig, {"units": "N m-1"}),
            "pressure": ("time", np.trace(sig, axis1=1, axis2=2) / 2),
            "volumetric_strain": ("time", -0.1 * e),
            "deviatoric_stress_fraction": ("time", e / (2 + e)),
            "anisotropy": ("time", 0.3 * e),
            "coordination_number_nonrattler": ("time", 3.5 - e),
        },
        coords={"i": ["x", "y"], "j": ["x", "y"]},
        attrs={"protocol": "biaxial", "dimension": 2, "particles": 100},
    )


def campaign(mus, pressures):
    """A contract-2 campaign (mu x confining_pressure x seed x time) for the report plots."""
    n = 10
    e = np.linspace(0, 0.05, n)
    strain = np.zeros((len(mus), len(pressures), 1, n, 2, 2))
    strain[..., 1, 1] = e
    shape = (len(mus), len(pressures), 1, n)
    dims = ("mu", "confining_pressure", "seed", "time")
    return xr.Dataset(
        {
            "strain": ((*dims, "i", "j"), strain),
            "deviatoric_stress_fraction": (dims, np.broadcast_to(e / (0.1 + e), shape)),
            "volumetric_strain": (dims, np.broadcast_to(-0.2 * e, shape)),
        },
        coords={
            "mu": mus,
            "confining_pressure": pressures,
            "seed": [0],
            "i": ["x", "y"],
            "j": ["x", "y"],
        },
    )


def fields():
    x = np.linspace(0, 1e-2, 6)
    stress = np.ones((6, 6, 2, 2)) * 1e3
    return xr.Dataset(
        {
            "volume_fraction": (("x", "y"), np.full((6, 6), 0.8)),
            "stress": (("x", "y", "i", "j"), stress, {"units": "N m-1"}),
        },
        coords={"x": x, "y": x, "i": ["x", "y"], "j": ["x", "y"]},
        attrs={"kernel": "lucy", "width": 1e-3},
    )


def friction_inputs():
    mu = np.array([0.0, 0.1, 0.2, 0.4, 0.8])
    phi = np.radians([20.0, 24.0, 27.0, 30.0, 31.5])
    mc = xr.Dataset(
        {
            "friction_angle": ("mu", phi),
            "friction_angle_stderr": ("mu", np.full(5, 0.01)),
        },
        coords={"mu": mu},
    )
    return mc, fits.fit_friction_saturation(mu, phi)


def footing():
    s = np.linspace(0, 0.05, 8)
    return xr.Dataset(
        {"settlement": ("step", s), "pressure": ("step", 5.14e4 * (1 - np.exp(-s / 0.01)))},
        attrs={"prandtl_pressure": 5.14e4, "prandtl_nc": 5.14},
    )


def incremental_fit():
    truth = {"E": 2e5, "A": -1.5e4, "B": 1.2e5, "s_max": 0.3}
    n = 30
    tests = []
    for eV, eD, name in (
        (np.linspace(0, 0.02, n), np.zeros(n), "isotropic"),
        (np.zeros(n), np.linspace(0, 0.2, n), "deviatoric"),
    ):
        v, d = integrate(eV, eD, 1e4, 0.0, dim=2, substeps=4, **truth)
        tests.append(StrainPathTest(eV, eD, v, d, name))
    return fit_incremental(tests, dim=2)


def cases():
    """(name, call(ax=..., path=...), number of Axes it draws on) for every public plot."""
    ds = timeseries()
    mc, fr = friction_inputs()
    mu_i = fits.fit_mu_of_I(np.logspace(-3, 0, 8), 0.38 + 0.2 * np.logspace(-3, 0, 8) ** 0.5)
    inc = incremental_fit()
    fri, coh = campaign([0.1, 0.5], [1e3, 2e3]), campaign([0.5], [1e3]).isel(mu=0)
    return [
        ("dem.plot_stress_strain", lambda **k: plots.plot_stress_strain(ds, **k), 1),
        ("dem.plot_volumetric_strain", lambda **k: plots.plot_volumetric_strain(ds, **k), 1),
        ("dem.plot_sD", lambda **k: plots.plot_sD(ds, **k), 1),
        ("dem.plot_fabric", lambda **k: plots.plot_fabric(ds, **k), 1),
        ("FitResult.plot", lambda **k: mu_i.plot(**k), 2),
        ("IncrementalFit.plot", lambda **k: inc.plot(**k), 2),
        ("report.plot_stress_strain", lambda **k: report.plot_stress_strain(fri, coh, **k), 2),
        ("report.plot_cg_fields", lambda **k: report.plot_cg_fields(fields(), **k), 3),
        ("report.plot_friction", lambda **k: report.plot_friction(mc, fr, **k), 2),
        ("report.plot_footing", lambda **k: report.plot_footing(footing(), **k), 1),
        (
            "report.plot_headline",
            lambda **k: report.plot_headline(mc, fr, footing(), **k),
            3,
        ),
    ]


@pytest.fixture(scope="module")
def plot_cases():
    return cases()


def test_every_plot_returns_its_figure_and_draws_on_given_axes(plot_cases, tmp_path):
    """Without ``ax`` a new Figure comes back (left open for a notebook to show); with
    ``path`` it is written too; with ``ax`` the drawing lands on those Axes of the caller's
    figure, which is returned and stays open."""
    for name, call, n_axes in plot_cases:
        fig = call()
        assert isinstance(fig, Figure), name
        assert plt.fignum_exists(fig.number), f"{name}: the figure it made was closed"
        plt.close(fig)
        path = tmp_path / f"{name}.png"
        fig = call(path=path)
        assert isinstance(fig, Figure) and path.stat().st_size > 1000, name
        assert not plt.fignum_exists(fig.number), f"{name}: a figure written to file stays open"
        mine, axs = plt.subplots(1, n_axes)
        axs = list(np.atleast_1d(axs))
        got = call(ax=axs if n_axes > 1 else axs[0])
        assert got is mine, name
        assert all(a.has_data() for a in axs), f"{name}: drew nothing on a given Axes"
        assert plt.fignum_exists(mine.number), f"{name}: closed the caller's figure"
        plt.close(mine)


def test_fit_plot_on_one_axes_draws_data_and_model_only():
    mu_i = fits.fit_mu_of_I(np.logspace(-3, 0, 8), 0.38 + 0.2 * np.logspace(-3, 0, 8) ** 0.5)
    fig, ax = plt.subplots()
    assert mu_i.plot(ax=ax) is fig
    assert len(ax.lines) >= 2 and len(fig.axes) == 1  # data and model; no residual panel
    plt.close(fig)


def test_wrong_number_of_axes_names_ax():
    fig, ax = plt.subplots()
    mc, fr = friction_inputs()
    with pytest.raises(ValueError, match="ax: plot_friction draws on 2 Axes, got 1"):
        report.plot_friction(mc, fr, ax=[ax])
    plt.close(fig)


def test_backend_of_this_session_is_not_switched():
    before = matplotlib.get_backend()
    plots.plot_sD(timeseries(), path=None)
    plt.close("all")
    assert matplotlib.get_backend() == before
