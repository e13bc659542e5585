"""Protocol inputs: frozen, validated dataclasses that map to TOML tables.

A protocol file has a ``[protocol]`` table (``type`` and the parameters of that test) and a
``[scene]`` table of *flat* keys (dimension, N, size distribution, contact law parameters,
confining pressure, seed), so that a campaign can sweep any of them by name::

    [protocol]
    type = "biaxial"
    strain = 0.15
    inertial_number = 1e-3

    [scene]
    dimension = 2
    N = 400
    mu = 0.5

A flat dict works as well: scene and protocol keys have distinct names, so
``{"type": "biaxial", "mu": 0.3}`` is routed automatically. Every check runs when the object
is made, before any work; a :class:`ProtocolError` names the key and the value.

Units are SI (m, kg, s, N, Pa); in 2D stresses are N/m and densities kg/m^2.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path


class ProtocolError(ValueError):
    """Invalid protocol or scene input; the message names the key and the value."""


def _num(key, value, lo=None, hi=None, lo_open=False, integer=False):
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ProtocolError(f"{key} = {value!r}: must be a number")
    x = float(value)
    if integer and x != int(x):
        raise ProtocolError(f"{key} = {value!r}: must be an integer")
    if not math.isfinite(x):
        raise ProtocolError(f"{key} = {value!r}: must be finite")
    if lo is not None and (x <= lo if lo_open else x < lo):
        raise ProtocolError(f"{key} = {value!r}: must be {'>' if lo_open else '>='} {lo}")
    if hi is not None and x > hi:
        raise ProtocolError(f"{key} = {value!r}: must be <= {hi}")
    return x


DISTRIBUTIONS = ("monodisperse", "bidisperse", "uniform", "lognormal", "list")


@dataclass(frozen=True)
class SceneSpec:
    """The element-test sample, from flat keys.

    Parameters
    ----------
    dimension : 2 or 3
        Disks (2D, unit thickness) or spheres.
    N : int
        Number of particles.
    distribution : str
        ``monodisperse`` (all ``radius``), ``bidisperse`` (``radius`` and ``ratio * radius``,
        a fraction ``fraction`` of large ones), ``uniform`` (radii uniform in
        ``[radius, ratio * radius]``), ``lognormal`` (median ``radius``, log-width ``sigma``),
        ``list`` (the radii ``radii``, cycled to N).
    radius : float
        Reference (small) radius [m].
    density : float
        Particle material density [kg/m^3; kg/m^2 in 2D].
    k2 : float
        Normal stiffness [N/m]: the linear spring, or Luding's un/re-loading stiffness ``k2max``.
    k1_over_k2, kc_over_k2, phi_f : float
        Luding's loading stiffness, tensile stiffness and plasticity depth. With
        ``k1_over_k2 = 1`` and ``kc_over_k2 = 0`` the law is the linear spring-dashpot.
    restitution : float
        Normal restitution coefficient.
    mu : float
        Coulomb contact friction (0: frictionless; the friction kernel is still used).
    kt_over_k2 : float
        Tangential stiffness over k2.
    mu_r, kr_over_k2 : float
        Rolling resistance coefficient and stiffness (rolling is compiled in only if mu_r > 0).
    pressure : float or None
        Confining pressure [Pa; N/m in 2D] of the preparation and of the stress-controlled
        tests; default ``1e-3 k2 / d_mean^(d-2)`` (overlaps about 1e-3 of a diameter).
    phi0 : float or None
        Volume fraction of the initial random gas (default 0.45 in 2D, 0.3 in 3D).
    friction_off_while_compressing : bool
        Prepare with mu = 0 (dense states, default), switching friction on for the test.
    relax_ratio : float
        The preparation ends when kinetic / elastic energy is below this ratio.
    prepare_inertial_number : float
        Inertial number of the isotropic compression of the preparation.
    seed : int
        Seed of the random gas (the only random input).
    """

    dimension: int = 2
    N: int = 400
    distribution: str = "bidisperse"
    radius: float = 0.5e-3
    ratio: float = 1.4
    fraction: float = 0.5
    sigma: float = 0.2
    radii: tuple = ()
    density: float = 2000.0
    k2: float = 1.0e5
    k1_over_k2: float = 1.0
    kc_over_k2: float = 0.0
    phi_f: float = 0.05
    restitution: float = 0.5
    mu: float = 0.5
    kt_over_k2: float = 2.0 / 7.0
    mu_r: float = 0.0
    kr_over_k2: float = 0.1
    pressure: float | None = None
    phi0: float | None = None
    friction_off_while_compressing: bool = True
    relax_ratio: float = 1e-4
    prepare_inertial_number: float = 3e-2
    seed: int = 0

    def __post_init__(self):
        if self.dimension not in (2, 3) or isinstance(self.dimension, bool):
            raise ProtocolError(f"scene.dimension = {self.dimension!r}: must be 2 or 3")
        _num("scene.N", self.N, lo=2, integer=True)
        object.__setattr__(self, "N", int(self.N))
        if self.distribution not in DISTRIBUTIONS:
            raise ProtocolError(
                f"scene.distribution = {self.distribution!r}: must be one of {DISTRIBUTIONS}"
            )
        _num("scene.radius", self.radius, lo=0, lo_open=True)
        _num("scene.ratio", self.ratio, lo=1.0)
        _num("scene.fraction", self.fraction, lo=0.0, hi=1.0)
        _num("scene.sigma", self.sigma, lo=0.0, hi=2.0)
        radii = tuple(float(_num("scene.radii[]", r, lo=0, lo_open=True)) for r in self.radii)
        object.__setattr__(self, "radii", radii)
        if self.distribution == "list" and not radii:
            raise ProtocolError("scene.radii = []: distribution = 'list' needs radii")
        _num("scene.density", self.density, lo=0, lo_open=True)
        _num("scene.k2", self.k2, lo=0, lo_open=True)
        _num("scene.k1_over_k2", self.k1_over_k2, lo=0, hi=1.0, lo_open=True)
        _num("scene.kc_over_k2", self.kc_over_k2, lo=0.0)
        _num("scene.phi_f", self.phi_f, lo=0.0, hi=1.0)
        _num("scene.restitution", self.restitution, lo=0.0, hi=1.0, lo_open=True)
        _num("scene.mu", self.mu, lo=0.0)
        _num("scene.kt_over_k2", self.kt_over_k2, lo=0.0, lo_open=True)
        _num("scene.mu_r", self.mu_r, lo=0.0)
        _num("scene.kr_over_k2", self.kr_over_k2, lo=0.0, lo_open=True)
        if self.pressure is None:
            p = 1e-3 * self.k2 / self.mean_diameter ** (self.dimension - 2)
            object.__setattr__(self, "pressure", p)
        _num("scene.pressure", self.pressure, lo=0, lo_open=True)
        if self.phi0 is None:
            object.__setattr__(self, "phi0", 0.45 if self.dimension == 2 else 0.3)
        _num("scene.phi0", self.phi0, lo=0.01, hi=0.5 if self.dimension == 2 else 0.35)
        if not isinstance(self.friction_off_while_compressing, bool):
            raise ProtocolError(
                "scene.friction_off_while_compressing = "
                f"{self.friction_off_while_compressing!r}: must be true or false"
            )
        _num("scene.relax_ratio", self.relax_ratio, lo=0.0, lo_open=True)
        _num("scene.prepare_inertial_number", self.prepare_inertial_number, lo=0, lo_open=True)
        _num("scene.seed", self.seed, lo=0, integer=True)
        object.__setattr__(self, "seed", int(self.seed))

    @property
    def mean_diameter(self) -> float:
        """Expected mean diameter [m] of the size distribution."""
        r, q = self.radius, self.ratio
        mean_r = {
            "monodisperse": r,
            "bidisperse": r * (1 - self.fraction + self.fraction * q),
            "uniform": 0.5 * r * (1 + q),
            "lognormal": r * math.exp(0.5 * self.sigma**2),
            "list": sum(self.radii) / len(self.radii) if self.radii else r,
        }[self.distribution]
        return 2.0 * mean_r

    @property
    def luding(self) -> bool:
        return self.k1_over_k2 < 1.0 or self.kc_over_k2 > 0.0


# ------------------------------------------------------------------------------ protocols
@dataclass(frozen=True)
class Protocol:
    """Parameters shared by every protocol.

    Parameters
    ----------
    inertial_number : float
        Target inertial number ``I = gamma_dot d_mean sqrt(rho / p)`` that sets the strain rate
        (``gamma_dot = sqrt(2 dev D : dev D)``, D the cell's rate of deformation; p the scene's
        confining pressure). Default 1e-3.
    strain_rate : float or None
        Give ``gamma_dot`` [1/s] directly instead (overrides ``inertial_number``).
    outputs : int
        Number of output samples of the time series (plus the initial one).
    trajectory : bool
        Also write a contract-1 trajectory ``trajectory.nc`` (needs ``out_dir``).
    trajectory_every : int
        Write a trajectory frame every this many time-series samples.
    servo_tau : float
        Servo response time in contact durations t_c (see ``docs/element-tests.md``).
    """

    type: str = ""
    inertial_number: float = 1e-3
    strain_rate: float | None = None
    outputs: int = 100
    trajectory: bool = False
    trajectory_every: int = 10
    servo_tau: float = 10.0

    def __post_init__(self):
        t = TYPES.get(self.type)
        if t is None or not isinstance(self, t):
            raise ProtocolError(f"protocol.type = {self.type!r}: must be one of {list(TYPES)}")
        _num("protocol.inertial_number", self.inertial_number, lo=0, hi=1.0, lo_open=True)
        if self.strain_rate is not None:
            _num("protocol.strain_rate", self.strain_rate, lo=0, lo_open=True)
        _num("protocol.outputs", self.outputs, lo=1, integer=True)
        object.__setattr__(self, "outputs", int(self.outputs))
        _num("protocol.trajectory_every", self.trajectory_every, lo=1, integer=True)
        _num("protocol.servo_tau", self.servo_tau, lo=1.0)
        self.check()

    def check(self):
        """Type-specific checks (overridden)."""


def _path(key, path, allow_negative=False):
    if isinstance(path, int | float) and not isinstance(path, bool):
        path = (path,)
    try:
        out = tuple(float(_num(f"{key}[]", x)) for x in path)
    except TypeError:
        raise ProtocolError(f"{key} = {path!r}: must be a number or a list of numbers") from None
    if not out:
        raise ProtocolError(f"{key} = []: needs at least one target")
    prev = 0.0
    for x in out:
        if x == prev:
            raise ProtocolError(f"{key} = {list(out)}: successive targets must differ")
        if not allow_negative and x < 0:
            raise ProtocolError(f"{key} = {list(out)}: targets must be >= 0 (compression)")
        prev = x
    return out


@dataclass(frozen=True)
class Prepare(Protocol):
    """Only the preparation: random gas, isotropic compression to the scene pressure (or to
    ``volume_fraction``), relaxation. The time series covers the compression."""

    type: str = "prepare"
    volume_fraction: float | None = None

    def check(self):
        if self.volume_fraction is not None:
            _num("protocol.volume_fraction", self.volume_fraction, lo=0.05, hi=0.95)


@dataclass(frozen=True)
class _StrainPath(Protocol):
    """A strain-controlled test along ``path``: successive targets of the driving strain
    (compression positive), e.g. ``[0.05, 0.03, 0.1]`` loads to 5 %, unloads to 3 %, reloads to
    10 % (unloading/reloading branches). ``strain`` is the single target when ``path`` is
    not given."""

    strain: float = 0.1
    path: tuple = ()

    def check(self):
        _num("protocol.strain", self.strain)
        object.__setattr__(
            self, "path", _path("protocol.path", self.path or (self.strain,), self.allow_tension)
        )

    allow_tension = False


@dataclass(frozen=True)
class Isotropic(_StrainPath):
    """Mode 0: ``L = -(rate/d) 1``; the driving strain is the volumetric strain ``e_V``.

    ``start = "gas"`` compresses the random gas itself (the jamming test; ``path`` in e_V
    from the gas, or ``volume_fraction`` as the end point); ``"prepared"`` starts from the
    relaxed sample at the scene pressure. From the gas, ``fast_until`` (a volume fraction)
    is reached at the preparation rate before the test rate takes over (saves time below
    jamming)."""

    type: str = "isotropic"
    start: str = "prepared"
    volume_fraction: float | None = None
    fast_until: float | None = None

    def check(self):
        if self.fast_until is not None:
            _num("protocol.fast_until", self.fast_until, lo=0.05, hi=0.95)
        if self.start not in ("gas", "prepared"):
            raise ProtocolError(f"protocol.start = {self.start!r}: must be 'gas' or 'prepared'")
        if self.volume_fraction is not None:
            _num("protocol.volume_fraction", self.volume_fraction, lo=0.05, hi=0.95)
        super().check()

    allow_tension = True


@dataclass(frozen=True)
class Uniaxial(_StrainPath):
    """Mode 1: compression along the last axis, lateral strains zero (oedometric)."""

    type: str = "uniaxial"


@dataclass(frozen=True)
class Deviatoric(_StrainPath):
    """Mode 2: volume-conserving, ``L = rate diag(1/(d-1), ..., -1)``: compression along the
    last axis, extension of the others; the driving strain is the axial strain."""

    type: str = "deviatoric"


@dataclass(frozen=True)
class Biaxial(_StrainPath):
    """Mode 3: compression along the last axis at the set rate, the other axes held at the
    scene pressure by the cell servo (biaxial in 2D, triaxial in 3D)."""

    type: str = "biaxial"


@dataclass(frozen=True)
class Isobaric(_StrainPath):
    """Mode 4: compression along the last axis, the pressure ``tr(sigma)/d`` held at the scene
    pressure by servos on the other axes (their target is updated every ``control_every``
    steps so that ``(d p - sigma_axial)/(d - 1)`` holds)."""

    type: str = "isobaric"
    control_every: int = 100

    def check(self):
        _num("protocol.control_every", self.control_every, lo=1, integer=True)
        super().check()


@dataclass(frozen=True)
class SimpleShear(Protocol):
    """Simple shear of the periodic cell (Lees-Edwards), ``L = [[0, gamma_dot], [0, 0]]`` (x
    velocity grows along y; in 3D the x-y plane), to shear strain ``strain`` (gamma).

    ``pressure_control``: hold sigma_yy at the scene pressure by the cell servo (constant
    pressure); otherwise the volume is constant."""

    type: str = "simple_shear"
    strain: float = 1.0
    pressure_control: bool = True

    def check(self):
        _num("protocol.strain", self.strain, lo=0, lo_open=True)
        if not isinstance(self.pressure_control, bool):
            raise ProtocolError(
                f"protocol.pressure_control = {self.pressure_control!r}: must be true or false"
            )


@dataclass(frozen=True)
class Cyclic(Protocol):
    """Cyclic loading. ``mode = "axial"``: the notes' law on the cell height along the last
    axis, ``z(t) = z_f + (z0 - z_f)/2 (1 + cos w t)`` with ``z_f = z0 (1 - amplitude)``, the
    other axes stress controlled at the scene pressure; ``mode = "shear"``: cyclic simple
    shear ``gamma(t) = amplitude sin(w t)`` at constant pressure. ``cycles`` periods; the
    period follows from the peak strain rate of the target inertial number."""

    type: str = "cyclic"
    amplitude: float = 0.01
    cycles: float = 2.0
    mode: str = "axial"

    def check(self):
        _num("protocol.amplitude", self.amplitude, lo=0, hi=0.5, lo_open=True)
        _num("protocol.cycles", self.cycles, lo=0, lo_open=True)
        if self.mode not in ("axial", "shear"):
            raise ProtocolError(f"protocol.mode = {self.mode!r}: must be 'axial' or 'shear'")


@dataclass(frozen=True)
class Tension(_StrainPath):
    """Uniaxial tension / compression-tension of a (cohesive) sample: strain along the last
    axis following ``path`` (negative = extension), the other axes held at ``lateral_pressure``
    [Pa; N/m in 2D] by the servo (default 0: free). E.g. ``path = [0.02, -0.05]``."""

    type: str = "tension"
    strain: float = -0.05
    lateral_pressure: float = 0.0

    allow_tension = True

    def check(self):
        _num("protocol.lateral_pressure", self.lateral_pressure)
        super().check()


@dataclass(frozen=True)
class WalledBiaxial(Protocol):
    """The notes' walled biaxial box: 2d planar walls, the top wall strain controlled by
    ``z(t) = z_f + (z0 - z_f)/2 (1 + cos w t)`` with ``z_f = z0 (1 - strain)`` over half a
    period (``w t = pi``), the side walls stress controlled at the scene pressure (force
    servos); the period follows from the target inertial number at the peak strain rate
    ``(z0 - z_f) w / (2 z0)``, which is the periodic biaxial test's axial rate.

    The sample is prepared as the periodic one: compressed in a periodic cell (at mu = 0
    with ``friction_off_while_compressing``), cut by the walls, compressed back to the
    pressure in the box still at the preparation friction, then relaxed with friction on;
    its core then has the periodic sample's volume fraction (``core_volume_fraction``,
    ``boundary_layer_volume_fraction`` in the attrs). The walls are frictionless by default
    (``wall_friction = false``: the normal law alone, so the walls carry principal stresses
    and their force per area is the box's stress); ``wall_friction = true`` gives them the
    particles' law, friction included. The time series carries the wall stresses, the core
    stress and the wall friction mobilisation (see ``docs/element-tests.md``)."""

    type: str = "walled_biaxial"
    strain: float = 0.1
    wall_friction: bool = False

    def check(self):
        _num("protocol.strain", self.strain, lo=0, hi=0.5, lo_open=True)
        if not isinstance(self.wall_friction, bool):
            raise ProtocolError(
                f"protocol.wall_friction = {self.wall_friction!r}: must be true or false"
            )


TYPES: dict[str, type] = {
    "prepare": Prepare,
    "isotropic": Isotropic,
    "uniaxial": Uniaxial,
    "deviatoric": Deviatoric,
    "biaxial": Biaxial,
    "isobaric": Isobaric,
    "simple_shear": SimpleShear,
    "cyclic": Cyclic,
    "tension": Tension,
    "walled_biaxial": WalledBiaxial,
}
MODES = {0: "isotropic", 1: "uniaxial", 2: "deviatoric", 3: "biaxial", 4: "isobaric"}

SCENE_KEYS = frozenset(f.name for f in fields(SceneSpec))


@dataclass(frozen=True)
class Config:
    """A validated protocol with its scene."""

    protocol: Protocol
    scene: SceneSpec = field(default_factory=SceneSpec)

    def to_dict(self) -> dict:
        return {"protocol": _clean(asdict(self.protocol)), "scene": _clean(asdict(self.scene))}


def _clean(d):
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items() if v is not None}


def _build(cls, data: dict, prefix: str):
    names = {f.name for f in fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ProtocolError(f"{prefix}: unknown key(s) {unknown}; allowed: {sorted(names)}")
    try:
        return cls(**data)
    except TypeError as e:  # pragma: no cover - guarded by the key check
        raise ProtocolError(f"{prefix}: {e}") from None


def parse(config) -> Config:
    """A :class:`Config` from a Config, a Protocol, a nested dict (``protocol``/``scene``
    tables) or a flat dict; errors name the key and the value, before any work."""
    if isinstance(config, Config):
        return config
    if isinstance(config, Protocol):
        return Config(config, SceneSpec())
    if not isinstance(config, dict):
        raise ProtocolError(f"protocol config = {config!r}: must be a dict or a Protocol")
    config = dict(config)
    prot = config.pop("protocol", {})
    scene = config.pop("scene", {})
    if isinstance(prot, Protocol):
        prot = asdict(prot)
    if isinstance(scene, SceneSpec):
        scene = asdict(scene)
    if not isinstance(prot, dict) or not isinstance(scene, dict):
        raise ProtocolError("protocol config: 'protocol' and 'scene' must be tables")
    prot, scene = dict(prot), dict(scene)
    for k, v in config.items():  # flat keys
        (scene if k in SCENE_KEYS else prot)[k] = v
    if "mode" in prot and prot.get("type") in (None, "mode"):
        m = prot.pop("mode")
        if m not in MODES:
            raise ProtocolError(f"protocol.mode = {m!r}: must be one of {list(MODES)}")
        prot["type"] = MODES[m]
    typ = prot.get("type", "biaxial")
    if typ not in TYPES:
        raise ProtocolError(f"protocol.type = {typ!r}: must be one of {list(TYPES)}")
    prot["type"] = typ
    return Config(_build(TYPES[typ], prot, "protocol"), _build(SceneSpec, scene, "scene"))


def load(path) -> Config:
    """Read and validate a protocol TOML file."""
    path = Path(path)
    try:
        doc = tomllib.loads(path.read_text())
    except OSError as e:
        raise ProtocolError(f"cannot read protocol file {str(path)!r}: {e}") from None
    except tomllib.TOMLDecodeError as e:
        raise ProtocolError(f"protocol file {str(path)!r} is not valid TOML: {e}") from None
    if "protocol" not in doc:
        raise ProtocolError(f"protocol file {str(path)!r}: missing table [protocol]")
    unknown = sorted(set(doc) - {"protocol", "scene"})
    if unknown:
        raise ProtocolError(f"protocol file {str(path)!r}: unknown table(s) {unknown}")
    return parse(doc)


def default_config(dimension: int = 2, **overrides) -> Config:
    """The small default: a biaxial test of ~400 disks (2D) or 500 spheres (3D) at mu = 0.5."""
    scene = {"dimension": dimension}
    if dimension == 3:
        scene.update(N=500, distribution="monodisperse")
    prot = {"type": "biaxial", "strain": 0.1, "inertial_number": 1e-3, "outputs": 50}
    d = {"protocol": prot, "scene": scene}
    d.update(overrides)
    return parse(d)
