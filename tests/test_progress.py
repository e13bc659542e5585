"""Progress bars count the work actually done (issue 18)."""

import pytest
import tqdm.auto

from dem.protocols import run_protocol


@pytest.fixture
def bars(monkeypatch):
    """The progress bars a run opens, recorded (``tqdm.auto.tqdm`` patched)."""
    opened = []

    class Recorded(tqdm.auto.tqdm):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            opened.append(self)

    monkeypatch.setattr(tqdm.auto, "tqdm", Recorded)
    return opened


def test_preparation_bar_ends_at_the_steps_it_took(bars):
    """N = 60 disks prepared with friction off while compressing, then on (two compressions):
    one bar covers both, named by stage, and it closes at 100 % with its total equal to the
    preparation's step count (before: a budget of 1.1e6 steps, left at a few per cent, and a
    second bar from 0 %)."""
    cfg = {"type": "prepare", "N": 60, "relax_ratio": 1e-2, "outputs": 10}
    ds = run_protocol(cfg, progress=True)
    steps = ds.attrs["preparation_steps"]
    assert steps > 0
    assert len(bars) == 1, [b.desc for b in bars]
    (bar,) = bars
    assert bar.n == bar.total == steps
    assert bar.desc == "prepare: relax, friction on"


def test_every_bar_of_a_strain_path_run_ends_at_100_percent(bars):
    """A biaxial test (preparation, then the strain path): every bar closes with n == total,
    the steps the run took. The strain path's total is planned from the path's length over
    r dt, and its segments are rounded to whole steps, so before this the bar ended at
    e.g. 6655/6654."""
    cfg = {"type": "biaxial", "N": 60, "relax_ratio": 1e-2, "strain": 0.01, "outputs": 5}
    run_protocol(cfg, progress=True)
    assert len(bars) == 2, [b.desc for b in bars]
    for bar in bars:
        assert bar.n == bar.total > 0, (bar.desc, bar.n, bar.total)
