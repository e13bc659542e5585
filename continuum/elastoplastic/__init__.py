"""Quasi-static small-strain elasto-plasticity (plane strain and axisymmetric) on scikit-fem.

Internally tension positive (mechanics); the problem drivers and their datasets report
stresses and loads positive in compression, as the rest of the project does.
"""

from continuum.assembly import csr_pattern
from continuum.elastoplastic.fem import (
    AUTO_DIRECT_MAX,
    KRYLOV_NEWTON_MIN,
    Discretisation,
    Loading,
    NewtonKrylov,
    Result,
    SolverFailure,
    State,
    StepControl,
    forcing_term,
    linear_solve,
    rigid_body_modes,
    sa_preconditioner,
    solve,
    solve_linear,
)
from continuum.elastoplastic.material import (
    MODELS,
    STATE_COLUMNS,
    DruckerPrager,
    Frictional,
    LinearElastic,
    MohrCoulomb,
    PlasticState,
    elastic_moduli,
    isotropic_stiffness,
    model_from_card,
)
from continuum.elastoplastic.point import BoxIncremental, PointPath, Step, drive

__all__ = [
    "AUTO_DIRECT_MAX",
    "KRYLOV_NEWTON_MIN",
    "MODELS",
    "STATE_COLUMNS",
    "BoxIncremental",
    "Discretisation",
    "DruckerPrager",
    "Frictional",
    "LinearElastic",
    "Loading",
    "MohrCoulomb",
    "NewtonKrylov",
    "PlasticState",
    "PointPath",
    "Result",
    "SolverFailure",
    "State",
    "Step",
    "StepControl",
    "csr_pattern",
    "drive",
    "elastic_moduli",
    "forcing_term",
    "isotropic_stiffness",
    "linear_solve",
    "model_from_card",
    "rigid_body_modes",
    "sa_preconditioner",
    "solve",
    "solve_linear",
]
