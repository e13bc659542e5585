"""Coarse-graining: exact identities and analytic fields (Weinhart et al. 2012 self-tests)."""

import numpy as np
import pytest

from micromacro.averages import volume_average
from micromacro.cg import CGWidthWarning, CoarseGrainer, Grid, Kernel, coarse_grain, integrate
from micromacro.trajectory import TrajectoryBuilder

KERNELS = ["gaussian", "lucy", "heaviside"]


def random_frame(dim=2, n=60, L=8.0, seed=3):
    rng = np.random.default_rng(seed)
    b = TrajectoryBuilder(
        np.full(n, 0.5), rng.uniform(1, 2, n), dim=dim, cell=np.eye(dim) * L, periodic=[1] * dim
    )
    c = 2 * n
    ci = rng.integers(0, n, c)
    cj = (ci + 1 + rng.integers(0, n - 1, c)) % n
    return b.add_frame(
        0.0,
        rng.uniform(0, L, (n, dim)),
        rng.normal(size=(n, dim)),
        contact_i=ci,
        contact_j=cj,
        contact_force=rng.normal(size=(c, dim)),
    )


def sums(frame):
    v = frame.velocity
    m = frame.mass
    return {
        "density": m.sum(),
        "momentum": (m[:, None] * v).sum(0),
        "contact_stress": -(frame.contact_force[:, :, None] * frame.contact_branch[:, None, :]).sum(
            0
        ),
    }


@pytest.mark.parametrize("kernel", KERNELS)
def test_integral_equals_volume_sum_converges(kernel):
    """Midpoint-rule integral of each field -> the particle/contact sum under refinement."""
    frame = random_frame()
    exact = sums(frame)
    ns = [16, 32, 64, 128]
    res = {k: [] for k in exact}
    for n in ns:
        ds = coarse_grain(frame, Grid.for_cell(frame, n), kernel, 1.0)
        for k in exact:
            res[k].append(np.abs(integrate(ds, k) - exact[k]).max() / np.abs(exact[k]).max())
    for k, r in res.items():
        rate = -np.polyfit(np.log(ns), np.log(r), 1)[0]
        # midpoint rule on a periodic grid: the rate is set by the kernel's smoothness
        # (jump at the cutoff: ~h^1.5 in 2D; Lucy, C^2: h^(3 + 3/2))
        minimum = {"gaussian": 1.2, "heaviside": 1.2, "lucy": 3.5}[kernel]
        assert rate > minimum, (k, r, rate)
        assert r[-1] < {"gaussian": 1e-3, "heaviside": 2e-2, "lucy": 1e-6}[kernel], (k, r)


def test_integral_round_off_for_smooth_gaussian():
    """With the cutoff where exp(-c^2/2w^2) is below round-off, the periodic midpoint rule
    integrates the Gaussian exactly (spectral accuracy): residual at round-off."""
    frame = random_frame()
    exact = sums(frame)
    ds = coarse_grain(frame, Grid.for_cell(frame, 32), "gaussian", 0.45, cutoff=8.6 * 0.45)
    for k in exact:
        err = np.abs(integrate(ds, k) - exact[k]).max() / np.abs(exact[k]).max()
        assert err < 1e-12, (k, err)


def test_cg_stress_equals_volume_averaged_virial_3d():
    frame = random_frame(dim=3, n=40, L=6.0)
    avg = volume_average(frame)
    ds = coarse_grain(frame, Grid.for_cell(frame, 24), "lucy", 0.9)
    mean = integrate(ds, "contact_stress") / frame.cell_volume
    np.testing.assert_allclose(mean, avg["contact_stress"].values, atol=1e-5 * np.abs(mean).max())


def lattice_frame(shear=0.0, n=10, jitter=0.0, seed=0):
    """2D square lattice (spacing 1) in a box, velocities v = L x."""
    rng = np.random.default_rng(seed)
    x, y = np.meshgrid(np.arange(n) + 0.5, np.arange(n) + 0.5, indexing="ij")
    pos = np.stack([x.ravel(), y.ravel()], 1) + jitter * rng.uniform(-1, 1, (n * n, 2))
    grad = np.array([[0.1, shear], [-0.3, -0.05]])
    b = TrajectoryBuilder(
        np.full(n * n, 0.5), np.ones(n * n), dim=2, cell=np.eye(2) * n, periodic=[0, 0]
    )
    return b.add_frame(0.0, pos, pos @ grad.T + [1.0, -2.0]), grad


def affine_error(kernel, w, jitter=0.0):
    frame, grad = lattice_frame(shear=0.7, n=16, jitter=jitter)
    grid = Grid.box([6.5, 6.5], [9.5, 9.5], 7, centred=False)
    L = coarse_grain(frame, grid, kernel, w)["velocity_gradient"].values
    return np.abs(L - grad).max() / np.abs(grad).max()


def test_affine_flow_gives_imposed_velocity_gradient():
    # Heaviside (finite differences of u on the grid): exact on a lattice
    assert affine_error("heaviside", 1.2) < 1e-12
    # Lucy (exact kernel gradients): lattice discreteness error, vanishing as w grows
    assert affine_error("lucy", 2.0) < 5e-3
    assert affine_error("lucy", 2.0, jitter=0.2) < affine_error("lucy", 1.2, jitter=0.2)
    # truncated Gaussian: kernel gradients miss the jump at 3w; a ~7 % bias (documented)
    assert 0.02 < affine_error("gaussian", 2.0) < 0.1


def test_uniform_density_error_shrinks_with_width():
    rng = np.random.default_rng(5)
    n, L = 4000, 20.0
    b = TrajectoryBuilder(np.full(n, 0.1), np.ones(n), dim=2, cell=np.eye(2) * L, periodic=[1, 1])
    frame = b.add_frame(0.0, rng.uniform(0, L, (n, 2)))
    rho0 = n / L**2
    errs = []
    for w in (0.5, 1.0, 2.0):
        ds = coarse_grain(frame, Grid.for_cell(frame, 40), "lucy", w)
        errs.append(ds["density"].std().item() / rho0)
        # Poisson statistics: var(rho) = rho0 int phi^2; Lucy 2D: int phi^2 = 55/(21 pi c^2)
        expected = np.sqrt(rho0 * 55.0 / (21.0 * np.pi * (2 * w) ** 2)) / rho0
        assert 0.85 < errs[-1] / expected < 1.15, (w, errs[-1], expected)
    assert errs[0] > errs[1] > errs[2]


def stacked_lattice(nx=4, ny=5, g=9.81, p_side=3.0, m=1.0, r=0.5, periodic_x=False):
    """2D square lattice of disks on a floor between two side walls, in exact balance.

    Vertical contacts carry the weight above, horizontal contacts a uniform compression
    p_side, which the side walls supply. Walls: 0 floor (y = 0, normal +y), 1 left (x = 0,
    normal +x), 2 right (x = 2 r nx, normal -x).
    """
    d = 2 * r
    idx = np.arange(nx * ny).reshape(nx, ny)
    x, y = np.meshgrid((np.arange(nx) + 0.5) * d, (np.arange(ny) + 0.5) * d, indexing="ij")
    pos = np.stack([x.ravel(), y.ravel()], 1)
    W = nx * d
    H = 30.0
    b = TrajectoryBuilder(
        np.full(nx * ny, r),
        np.full(nx * ny, m),
        dim=2,
        cell=np.diag([W, H]),
        periodic=[periodic_x, 0],
        wall_normal=[[0, 1.0], [1.0, 0], [-1.0, 0]],
    )
    ci, cj, f = [], [], []
    for a in range(nx):
        for k in range(ny):
            p = idx[a, k]
            above = ny - 1 - k
            if k + 1 < ny:  # contact with the particle above: force on p is downward
                ci.append(p), cj.append(idx[a, k + 1]), f.append([0.0, -above * m * g])
            else:
                pass
            if a + 1 < nx:  # horizontal contact, compressive
                ci.append(p), cj.append(idx[a + 1, k]), f.append([-p_side, 0.0])
            if k == 0:
                ci.append(p), cj.append(-1), f.append([0.0, ny * m * g])
            if a == 0:
                ci.append(p), cj.append(-2), f.append([p_side, 0.0])
            if a == nx - 1:
                ci.append(p), cj.append(-3), f.append([-p_side, 0.0])
    wall_pos = [[0, 0], [0, 0], [W, 0]]
    frame = b.add_frame(
        0.0, pos, contact_i=ci, contact_j=cj, contact_force=f, wall_position=wall_pos
    )
    # exact balance of every particle: sum of contact forces on it + m g = 0
    net = np.zeros_like(pos)
    fc = np.asarray(f)
    np.add.at(net, np.asarray(ci), fc)
    cjp = np.asarray(cj)
    np.add.at(net, cjp[cjp >= 0], -fc[cjp >= 0])
    net[:, 1] -= m * g
    assert np.abs(net).max() < 1e-12
    return frame, np.array([0.0, -g])


def divergence_residual(frame, gvec, kernel, width, points, h=1e-4, **kw):
    """max |div sigma - rho g - t| over points, by central differences of the CG fields."""
    out = []
    for p in points:
        axes = [p[a] + h * np.arange(-1, 2) for a in range(2)]
        ds = coarse_grain(frame, Grid(tuple(axes)), kernel, width, **kw)
        s = ds["stress"].values
        div = np.array(
            [
                (s[2, 1, i, 0] - s[0, 1, i, 0]) / (2 * h)
                + (s[1, 2, i, 1] - s[1, 0, i, 1]) / (2 * h)
                for i in range(2)
            ]
        )
        rhs = ds["density"].values[1, 1] * gvec + ds["interaction_force_density"].values[1, 1]
        out.append(np.abs(div - rhs).max())
    return np.array(out)


def test_momentum_balance_static_packing_between_walls():
    frame, g = stacked_lattice()
    rng = np.random.default_rng(1)
    pts = np.column_stack([rng.uniform(0.0, 4.0, 25), rng.uniform(0.0, 5.0, 25)])
    scale = frame.mass.sum() * 9.81 / 4.0  # rho g magnitude, per unit area
    res = divergence_residual(frame, g, "lucy", 0.8, pts)
    assert res.max() < 1e-5 * scale, res.max() / scale
    # The contact-point approximation violates it at O(l/w)
    res_cp = divergence_residual(frame, g, "lucy", 0.8, pts, contact_point=True)
    assert res_cp.max() > 1e-2 * scale


def grid_divergence_residual(frame, g, kernel, w, h):
    """RMS of div sigma - rho g - t with div by np.gradient on a grid of spacing h."""
    xs, ys = np.arange(0.5, 3.5 + 1e-9, h), np.arange(0.5, 4.5 + 1e-9, h)
    ds = coarse_grain(frame, Grid((xs, ys)), kernel, w)
    s = ds["stress"].values
    div = np.gradient(s[..., 0], xs, axis=0) + np.gradient(s[..., 1], ys, axis=1)
    rhs = ds["density"].values[..., None] * g + ds["interaction_force_density"].values
    return np.sqrt(((div - rhs)[1:-1, 1:-1] ** 2).mean())


def test_momentum_balance_on_grid_lucy_converges_gaussian_jump_does_not():
    """On a grid, Lucy's residual is the O(h^2) of the central differences; the truncated
    Gaussian's jump at 3w puts a surface term in div sigma that no refinement removes at
    that rate (measured: 1.6e-3, 7.3e-4, 4.5e-4 of rho g for h = 0.1, 0.05, 0.025 and
    w = 0.4 d, against 6.6e-4, 1.6e-4, 4.1e-5 for Lucy with w = 0.8 d)."""
    frame, g = stacked_lattice()
    scale = frame.mass.sum() * 9.81 / 4.0
    hs = np.array([0.1, 0.05, 0.025])
    lucy = [grid_divergence_residual(frame, g, "lucy", 0.8, h) / scale for h in hs]
    gauss = [grid_divergence_residual(frame, g, "gaussian", 0.4, h) / scale for h in hs]
    rate_l = np.polyfit(np.log(hs), np.log(lucy), 1)[0]
    rate_g = np.polyfit(np.log(hs), np.log(gauss), 1)[0]
    assert rate_l > 1.9, lucy
    assert rate_g < 1.2 and gauss[-1] > 5 * lucy[-1], gauss


def test_hydrostatic_profile_of_column():
    """Square lattice under gravity on a floor, periodic in x: the x-averaged sigma_yy is the
    hydrostatic rho g (H - y); the lattice's staircase is smoothed out as w grows."""
    nx, ny, g = 10, 30, 9.81
    frame, _ = stacked_lattice(nx=nx, ny=ny, p_side=0.0, periodic_x=True)
    rho = 1.0  # one unit mass per unit cell
    ys = np.linspace(6.0, 24.0, 37)
    xs = np.linspace(0.0, nx, 20, endpoint=False)
    errs = []
    for w in (0.5, 1.0, 2.0):
        ds = coarse_grain(frame, Grid((xs, ys)), "lucy", w)
        syy = ds["stress"].sel(i="y", j="y").mean("x").values
        errs.append(np.abs(syy - rho * g * (ny - ys)).max() / (rho * g * ny))
        assert np.abs(ds["stress"].sel(i="x", j="x").values).max() < 1e-12
    assert errs[0] < 1e-2 and errs[1] < 5e-4 and errs[2] < 2e-5, errs


def test_width_below_quarter_diameter_warns():
    frame = random_frame()
    with pytest.warns(CGWidthWarning, match="quarter"):
        coarse_grain(frame, Grid.for_cell(frame, 8), "lucy", 0.2)


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="kernel"):
        Kernel("box", 1.0, 2)
    with pytest.raises(ValueError, match="width"):
        Kernel("lucy", -1.0, 2)
    frame = random_frame()
    with pytest.raises(ValueError, match="grid: 2D grid for a 3D frame"):
        coarse_grain(random_frame(dim=3, n=10), Grid.for_cell(frame, 8), "lucy", 1.0)
    # a general (non-triangular) cell has no box-shaped fundamental domain: name it
    frame.cell = np.array([[8.0, 1.0], [1.0, 8.0]])
    with pytest.raises(ValueError, match="give the grid box explicitly"):
        Grid.for_cell(frame, 8)


def test_kernel_line_integral_matches_quadrature():
    from scipy.integrate import quad

    rng = np.random.default_rng(2)
    for name in KERNELS:
        for dim in (2, 3):
            k = Kernel(name, 0.7, dim)
            for _ in range(5):
                a, b = rng.normal(size=dim) * 0.6, rng.normal(size=dim)
                f = lambda s, k=k, a=a, b=b: k(np.linalg.norm(a + s * b))
                num = quad(f, 0, 1, limit=400, epsabs=1e-13)[0]
                assert abs(k.line_integral(a, b) - num) < 1e-8 * k.norm


def test_time_average_and_threads_agree():
    frame = random_frame()
    grid = Grid.for_cell(frame, 12)
    one = CoarseGrainer(grid, "lucy", 1.0, threads=1).compute(frame).fields
    two = CoarseGrainer(grid, "lucy", 1.0, threads=2).compute(frame).fields
    np.testing.assert_allclose(one["stress"].values, two["stress"].values, atol=1e-12)
    cg = CoarseGrainer(grid, "lucy", 1.0)
    frame2 = random_frame(seed=9)
    cg.compute(frame).compute(frame2, reset=False)
    b = CoarseGrainer(grid, "lucy", 1.0).compute(frame2).fields
    np.testing.assert_allclose(
        cg.fields["density"].values, 0.5 * (one["density"].values + b["density"].values)
    )


def janssen_lattice(nx=8, ny=60, mu=0.5, K=0.4, m=1.0, g=9.81):
    """Square lattice of disks (d = 1) between two frictional side walls, on a floor, in
    exact balance. Row k carries a horizontal compression P_k = K sigma_k (sigma_k the mean
    vertical stress at its centres); the side walls hold it with friction mu P_k upward, and
    tangential forces on the horizontal contacts spread that friction over the row, so every
    column carries the same vertical force V_k through its contacts above row k (Janssen's
    assumption of a uniform vertical stress across the silo)."""
    idx = np.arange(nx * ny).reshape(nx, ny)
    x, y = np.meshgrid(np.arange(nx) + 0.5, np.arange(ny) + 0.5, indexing="ij")
    pos = np.stack([x.ravel(), y.ravel()], 1)
    b = TrajectoryBuilder(
        np.full(nx * ny, 0.5), np.full(nx * ny, m), dim=2, cell=np.diag([nx, ny + 10.0]),
        periodic=[0, 0], wall_normal=[[0, 1.0], [1.0, 0], [-1.0, 0]],
    )  # fmt: skip
    V = np.zeros(ny)  # V[k]: vertical force of each column's contact from row k to k + 1
    ci, cj, f = [], [], []
    for k in range(ny - 1, -1, -1):
        P = K * (V[k] + 0.5 * m * g)
        T = np.cumsum(np.full(nx, 2 * mu * P / nx)) - mu * P  # T[a]: on (a, k) from (a + 1, k)
        for a in range(nx):
            p = idx[a, k]
            if k + 1 < ny:
                ci.append(p), cj.append(idx[a, k + 1]), f.append([0.0, -V[k]])
            if a + 1 < nx:
                ci.append(p), cj.append(idx[a + 1, k]), f.append([-P, T[a]])
            if a == 0:
                ci.append(p), cj.append(-2), f.append([P, mu * P])
            if a == nx - 1:
                ci.append(p), cj.append(-3), f.append([-P, mu * P])
        below = V[k] + m * g - 2 * mu * P / nx
        if k > 0:
            V[k - 1] = below
        else:
            for a in range(nx):
                ci.append(idx[a, 0]), cj.append(-1), f.append([0.0, below])
    frame = b.add_frame(0.0, pos, contact_i=ci, contact_j=cj, contact_force=f,
                        wall_position=[[0, 0], [0, 0], [nx, 0]])  # fmt: skip
    net = np.zeros_like(pos)
    fc, cja = np.asarray(f), np.asarray(cj)
    np.add.at(net, np.asarray(ci), fc)
    np.add.at(net, cja[cja >= 0], -fc[cja >= 0])
    net[:, 1] -= m * g
    assert np.abs(net).max() < 1e-9 * m * g * ny  # every particle in balance
    return frame, V


def test_column_between_frictional_walls_gives_janssen_profile():
    """sigma_yy in the middle of a silo: the CG of the balanced network follows the Janssen
    law sigma = sigma_inf (1 - exp(-z / lambda)), lambda = W / (2 mu K), sigma_inf = rho g
    lambda, far below the hydrostatic rho g z it would have without wall friction."""
    nx, ny, mu, K, g = 8, 60, 0.5, 0.4, 9.81
    frame, V = janssen_lattice(nx, ny, mu, K, g=g)
    ks = np.arange(4, ny - 4)
    xs = nx / 2 - 0.5 + (np.arange(8) + 0.5) / 8  # one lattice period across the middle
    ds = coarse_grain(frame, Grid((xs, ks + 1.0)), "lucy", 1.0)
    syy = ds["stress"].sel(i="y", j="y").mean("x").values
    # CG = the network's vertical force per column width (smoothing error ~ (w/lambda)^2)
    np.testing.assert_allclose(syy, V[ks], rtol=5e-3)  # measured 2.5e-3
    lam = nx / (2 * mu * K)
    z = ny - (ks + 1.0)  # depth of the contact plane below the free surface
    janssen = g * lam * (1 - np.exp(-z / lam))
    np.testing.assert_allclose(syy, janssen, rtol=0.03)  # measured 2.0 %: rows, O(1/lambda)
    assert syy[0] < 0.4 * g * z[0]  # the walls carry most of the weight (measured 1/3)
