"""The variables of the file contracts 1-3: name, dims, units in 2D and 3D, long name.

Units follow from one physical convention for both dimensions. Forces are newtons and masses
kilograms in 2D as in 3D (Newton's law, ``f = m a``, holds in every dimension); only the
measure of a region changes: its "volume" is an area (m2) in 2D. A disk of radius r and
density rho (kg m-2, mass per area) has the mass ``rho pi r^2`` [kg] and the moment of inertia
``m r^2 / 2`` [kg m2]. Hence, with d the dimension:

* density: mass / volume = kg m-d (kg m-2 in 2D);
* stress: force x length / volume = N m^(1-d) (the virial ``sum f l / V``): Pa in 3D,
  N m-1 in 2D;
* energy: force x length = J in every dimension (``m v^2 / 2``, ``k delta^2 / 2``,
  ``sigma : eps V``): a 2D energy is **not** J m-1.

Equivalently, a 2D system is a slab of unit thickness (1 m) whose density, mass, force and
energy are those of the slab and whose stress is the slab's stress times its thickness
(hence N m-1). Before this table the 2D time series labelled its energies "J m-1" while the
trajectory (correctly) said "J"; :data:`LEGACY_UNITS` lists such old labels, which readers
accept with a :class:`ContractWarning` since the numbers were the same.
"""

from __future__ import annotations

from dataclasses import dataclass, field

#: quantity -> (units in 2D, units in 3D); each follows from the convention above
QUANTITIES: dict[str, tuple[str, str]] = {
    "dimensionless": ("1", "1"),
    "index": ("1", "1"),
    "time": ("s", "s"),
    "length": ("m", "m"),
    "volume": ("m2", "m3"),
    "mass": ("kg", "kg"),
    "inertia": ("kg m2", "kg m2"),
    "density": ("kg m-2", "kg m-3"),
    "velocity": ("m s-1", "m s-1"),
    "angular_velocity": ("rad s-1", "rad s-1"),
    "rate": ("s-1", "s-1"),
    "force": ("N", "N"),
    "stress": ("N m-1", "Pa"),
    "energy": ("J", "J"),
    "momentum_density": ("kg m-1 s-1", "kg m-2 s-1"),
    "force_density": ("N m-2", "N m-3"),
}


@dataclass(frozen=True)
class Variable:
    """One variable of a contract.

    Attributes
    ----------
    name : str
        Variable name in the file.
    dims : tuple of str
        Its dims (for contracts 2 and 3 the trailing dims: a campaign adds sweep dims in
        front, a field its grid dims).
    quantity : str
        Key of :data:`QUANTITIES`, which gives the units in 2D and 3D.
    long_name : str
        The ``long_name`` attribute writers set.
    required : bool
        Every file of the contract holds it (writers always write it).
    dims_2d : tuple of str or None
        Dims in 2D where they differ (a 2D rotation is a scalar in contract 3).
    alt_dims : tuple of tuples
        Other accepted dims (``wall_position`` as an offset along the wall normal).
    """

    name: str
    dims: tuple[str, ...]
    quantity: str
    long_name: str
    required: bool = False
    dims_2d: tuple[str, ...] | None = None
    alt_dims: tuple[tuple[str, ...], ...] = field(default=())

    def __post_init__(self):
        if self.quantity not in QUANTITIES:
            raise ValueError(f"{self.name}: unknown quantity {self.quantity!r}")

    def units(self, dim: int) -> str:
        """The ``units`` attribute in dimension ``dim`` (2 or 3)."""
        if dim not in (2, 3):
            raise ValueError(f"dim: must be 2 or 3, got {dim!r}")
        return QUANTITIES[self.quantity][dim - 2]

    def dims_for(self, dim: int) -> tuple[str, ...]:
        """The dims in dimension ``dim``."""
        return self.dims_2d if (dim == 2 and self.dims_2d is not None) else self.dims

    def attrs(self, dim: int) -> dict[str, str]:
        """``{"units": ..., "long_name": ...}`` for a writer in dimension ``dim``."""
        return {"units": self.units(dim), "long_name": self.long_name}


@dataclass(frozen=True)
class Contract:
    """A file contract: its variables and how their dims may be extended.

    Attributes
    ----------
    key : str
        ``"trajectory"``, ``"timeseries"`` or ``"fields"``.
    number : int
        Its number in the docs (1, 2, 3).
    title : str
    variables : dict of str -> Variable
    leading_dims : bool
        Extra dims in front of the listed ones are allowed (campaign sweeps, grid axes).
    dim_aliases : dict of str -> tuple of str
        Names a listed dim may have in a file (a campaign's ``record`` for ``time``).
    """

    key: str
    number: int
    title: str
    variables: dict[str, Variable]
    leading_dims: bool = False
    dim_aliases: dict[str, tuple[str, ...]] = field(default_factory=dict)

    def __getitem__(self, name: str) -> Variable:
        try:
            return self.variables[name]
        except KeyError:
            raise KeyError(
                f"{name}: not a variable of contract {self.number} ({self.key})"
            ) from None

    def __contains__(self, name) -> bool:
        return name in self.variables

    def __iter__(self):
        return iter(self.variables)

    @property
    def required(self) -> tuple[str, ...]:
        """Names of the required variables."""
        return tuple(n for n, v in self.variables.items() if v.required)

    def attrs(self, name: str, dim: int) -> dict[str, str]:
        """``units`` and ``long_name`` of variable ``name`` in dimension ``dim``."""
        return self[name].attrs(dim)


def _table(*rows: Variable) -> dict[str, Variable]:
    out = {}
    for v in rows:
        if v.name in out:
            raise ValueError(f"{v.name}: listed twice")
        out[v.name] = v
    return out


_V = Variable
_F, _P, _S, _C, _W = ("frame",), ("particle",), ("spatial",), ("contact",), ("wall",)
_FT = ("frame", "i", "j")
HISTORY = (
    "contact_tangential_spring",
    "contact_max_overlap",
    "contact_rolling_spring",
    "contact_torsion_spring",
)

TRAJECTORY = Contract(
    "trajectory",
    1,
    "trajectory (dem -> micromacro)",
    _table(
        _V("time", _F, "time", "time", True),
        _V("particle_id", _P, "index", "index of the particle in the scene"),
        _V("radius", _P, "length", "particle radius", True),
        _V("mass", _P, "mass", "particle mass (2D: disk of density [kg m-2] times area)", True),
        _V("inertia", _P, "inertia", "moment of inertia (2/5 m r^2 spheres, 1/2 m r^2 disks)"),
        _V("species", _P, "index", "particle species index"),
        _V("position", _F + _P + _S, "length", "particle centre, wrapped into the cell", True),
        _V(
            "velocity",
            _F + _P + _S,
            "velocity",
            "particle velocity (lab frame unless the attribute reference says otherwise)",
            True,
        ),
        _V("angular_velocity", _F + _P + ("rotational",), "angular_velocity", "angular velocity"),
        _V("cell", _FT, "length", "periodic cell matrix (columns are cell vectors)", True),
        _V("cell_origin", _S, "length", "origin of the cell"),
        _V("velocity_gradient", _FT, "rate", "imposed velocity gradient of the cell (dH/dt = L H)"),
        _V("periodic", _S, "index", "periodicity flag of each cell vector", True),
        _V(
            "stress",
            _FT,
            "stress",
            "virial stress of the cell, kinetic + contact (compression positive)",
        ),
        _V("contact_count", _F, "index", "number of contacts in each frame", True),
        _V("contact_i", _C, "index", "index of particle i", True),
        _V("contact_j", _C, "index", "index of particle j (j < 0: wall -1-j)", True),
        _V("contact_force", _C + _S, "force", "contact force on i from j", True),
        _V(
            "contact_branch",
            _C + _S,
            "length",
            "branch vector centre i -> centre j (minimum image; walls: -> contact point, doubled)",
            True,
        ),
        _V("contact_overlap", _C, "length", "contact overlap"),
        _V("contact_tangential_spring", _C + _S, "length", "tangential spring elongation"),
        _V("contact_max_overlap", _C, "length", "maximum overlap reached (Luding law history)"),
        _V("contact_rolling_spring", _C + _S, "length", "rolling spring elongation"),
        _V("contact_torsion_spring", _C, "length", "torsion spring elongation"),
        _V(
            "wall_normal",
            _W + _S,
            "dimensionless",
            "unit normal of the planar wall, into the domain",
        ),
        _V(
            "wall_position",
            _F + _W + _S,
            "length",
            "a point on the planar wall (dims frame, wall: its offset along the normal)",
            alt_dims=(_F + _W,),
        ),
        _V("wall_force", _F + _W + _S, "force", "force of the particles on the wall"),
        _V("kinetic_energy", _F, "energy", "translational kinetic energy (peculiar velocities)"),
        _V("rotational_energy", _F, "energy", "rotational kinetic energy"),
        _V("elastic_energy", _F, "energy", "elastic energy stored in the contacts"),
        _V("dissipated_energy", _F, "energy", "energy dissipated since the start of the run"),
        _V("work_walls", _F, "energy", "work done by the walls on the particles"),
        _V("work_cell", _F, "energy", "work done by the cell deformation"),
        _V("work_gravity", _F, "energy", "work done by gravity"),
        _V("work_prescribed", _F, "energy", "work done by particles with prescribed velocity"),
    ),
)

_T, _TT = ("time",), ("time", "i", "j")
TIMESERIES = Contract(
    "timeseries",
    2,
    "element-test time series (dem -> constitutive)",
    _table(
        _V("time", _T, "time", "time", True),
        _V(
            "stress",
            _TT,
            "stress",
            "virial stress tensor, kinetic + contact (compression positive)",
            True,
        ),
        _V(
            "strain",
            _TT,
            "dimensionless",
            "Hencky strain tensor of the cell since the start (compression positive)",
            True,
        ),
        _V("pressure", _T, "stress", "pressure tr(sigma)/d", True),
        _V(
            "volumetric_strain",
            _T,
            "dimensionless",
            "volumetric strain -ln(V/V0) (compression positive)",
            True,
        ),
        _V(
            "deviatoric_strain",
            _T,
            "dimensionless",
            "deviatoric strain e1 - e_d (principal strains)",
            True,
        ),
        _V(
            "deviatoric_stress",
            _T,
            "stress",
            "deviatoric stress s1 - s_d (principal stresses)",
            True,
        ),
        _V(
            "deviatoric_stress_fraction",
            _T,
            "dimensionless",
            "deviatoric stress fraction s_D = (s1 - s_d)/tr sigma",
            True,
        ),
        _V(
            "volume_fraction",
            _T,
            "dimensionless",
            "volume (2D: area) fraction of the particles",
            True,
        ),
        _V(
            "coordination_number",
            _T,
            "dimensionless",
            "coordination number 2C/N (force-carrying contacts)",
            True,
        ),
        _V(
            "coordination_number_nonrattler",
            _T,
            "dimensionless",
            "coordination number without rattlers",
            True,
        ),
        _V(
            "rattler_fraction", _T, "dimensionless", "fraction of particles that are rattlers", True
        ),
        _V(
            "fabric",
            _TT,
            "dimensionless",
            "fabric tensor <n n> over all force-carrying contacts (trace 1)",
            True,
        ),
        _V(
            "anisotropy", _T, "dimensionless", "fabric anisotropy 2 (F1 - F_d)/tr F of fabric", True
        ),
        _V(
            "fabric_nonrattler",
            _TT,
            "dimensionless",
            "fabric tensor <n n> over the contacts of the non-rattler network (trace 1)",
            True,
        ),
        _V(
            "anisotropy_nonrattler",
            _T,
            "dimensionless",
            "fabric anisotropy 2 (F1 - F_d)/tr F of fabric_nonrattler",
            True,
        ),
        _V(
            "kinetic_energy",
            _T,
            "energy",
            "translational kinetic energy (peculiar velocities)",
            True,
        ),
        _V("rotational_energy", _T, "energy", "rotational kinetic energy", True),
        _V("elastic_energy", _T, "energy", "elastic energy stored in the contacts", True),
        _V("dissipated_energy", _T, "energy", "energy dissipated since the start of the run", True),
        _V(
            "inertial_number",
            _T,
            "dimensionless",
            "inertial number gamma_dot d_mean sqrt(rho/p)",
            True,
        ),
        _V(
            "strain_rate",
            _T,
            "rate",
            "shear rate sqrt(2 dev D : dev D) over the output interval",
            True,
        ),
        _V("volume", _T, "volume", "volume (2D: area) of the cell or walled box", True),
        # written by some protocols only
        _V("servo_target", _T, "stress", "lateral servo target"),
        _V("shear_strain", _T, "dimensionless", "shear strain gamma = integral of L_xy dt"),
        _V("stress_ratio", _T, "dimensionless", "effective friction -sigma_xy / sigma_yy"),
        _V("shear_stress", _T, "stress", "shear stress -sigma_xy (compression positive sigma)"),
        _V(
            "wall_stress",
            _TT,
            "stress",
            "boundary stress -(1/V) sum over wall contacts of f (x) x_c (compression positive)",
        ),
        _V(
            "wall_normal_stress",
            _TT,
            "stress",
            "normal wall force over wall area F_a / A_a (diagonal)",
        ),
        _V(
            "wall_tangential_ratio",
            _T,
            "dimensionless",
            "sum of |tangential| over sum of normal wall contact forces",
        ),
        _V(
            "core_stress",
            _TT,
            "stress",
            "virial stress of the core (farther than 2 mean diameters from every wall)",
        ),
    ),
    leading_dims=True,
    dim_aliases={"time": ("time", "record")},
)

_I, _IJ = ("i",), ("i", "j")
FIELDS = Contract(
    "fields",
    3,
    "coarse-grained fields (micromacro -> anyone)",
    _table(
        _V("density", (), "density", "mass density", True),
        _V("volume_fraction", (), "dimensionless", "volume fraction", True),
        _V("momentum", _I, "momentum_density", "momentum density", True),
        _V("velocity", _I, "velocity", "velocity (momentum / density)", True),
        _V("velocity_gradient", _IJ, "rate", "velocity gradient L_ij = du_i/dx_j", True),
        _V("strain_rate", _IJ, "rate", "strain rate -(L + L^T)/2, positive in compression"),
        _V("kinetic_stress", _IJ, "stress", "kinetic stress, positive in compression", True),
        _V("contact_stress", _IJ, "stress", "contact stress, positive in compression", True),
        _V("stress", _IJ, "stress", "stress, positive in compression", True),
        _V("fabric", _IJ, "dimensionless", "fabric tensor sum V_p phi sum_c n n", True),
        _V("coordination_number", (), "dimensionless", "coordination number (pair contacts)", True),
        _V(
            "spin_density",
            _I,
            "angular_velocity",
            "spin density sum V_p omega_p phi",
            True,
            dims_2d=(),
        ),
        _V(
            "eigen_rotation",
            _I,
            "angular_velocity",
            "eigen-rotation mean spin - curl(u)/2",
            True,
            dims_2d=(),
        ),
        _V(
            "interaction_force_density",
            _I,
            "force_density",
            "wall interaction force density on the particles",
        ),
    ),
    leading_dims=True,
)

CONTRACTS: dict[str, Contract] = {c.key: c for c in (TRAJECTORY, TIMESERIES, FIELDS)}

#: (contract, dimension, variable) -> unit labels of older files, accepted with a warning
LEGACY_UNITS: dict[tuple[str, int, str], tuple[str, ...]] = {
    ("timeseries", 2, name): ("J m-1",)
    for name in ("kinetic_energy", "rotational_energy", "elastic_energy", "dissipated_energy")
}
