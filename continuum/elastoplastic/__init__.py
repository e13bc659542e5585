"""Quasi-static small-strain elasto-plasticity (plane strain and axisymmetric) on scikit-fem.

Internally tension positive (mechanics); the problem drivers and their datasets report
stresses and loads positive in compression, as the rest of the project does.
"""

from continuum.assembly import csr_pattern
from continuum.elastoplastic.fem import (
    AUTO_DIRECT_MAX,
    Discretisation,
    Loading,
    Result,
    SolverFailure,
    State,
    StepControl,
    linear_solve,
    rigid_body_modes,
    solve,
    solve_linear,
)
from continuum.elastoplastic.material import (
    DruckerPrager,
    LinearElastic,
    MohrCoulomb,
    elastic_moduli,
    isotropic_stiffness,
    model_from_card,
)

__all__ = [
    "AUTO_DIRECT_MAX",
    "Discretisation",
    "DruckerPrager",
    "LinearElastic",
    "Loading",
    "MohrCoulomb",
    "Result",
    "SolverFailure",
    "State",
    "StepControl",
    "csr_pattern",
    "elastic_moduli",
    "isotropic_stiffness",
    "linear_solve",
    "model_from_card",
    "rigid_body_modes",
    "solve",
    "solve_linear",
]
