"""mhe-qp: moving horizon estimation of PMSM rotor position and speed.

The core: motor parameters, the estimator model and its discretisations, the QP and
solution types, the solver backends and their registry, the formulation Protocol, the
streaming estimator, the EKF, the drive simulation, C code generation and the CLI.
"""

from mhe_qp.errors import (
    FormulationNotFoundError,
    InvalidDataError,
    InvalidParameterError,
    MheQpError,
    MotorFileError,
    SolverNotFoundError,
)
from mhe_qp.estimators.formulation import CasadiQpFormulation, QpFormulation, Window
from mhe_qp.model.discrete import discretise, discretise_sx
from mhe_qp.model.motor import MotorParams, omega_e_to_rpm, rpm_to_omega_e
from mhe_qp.qp import Ccs, Qp, QpKind, Solution, Status
from mhe_qp.version import VERSION

#: The same string as :data:`mhe_qp.version.VERSION` (import that one inside the project).
__version__ = VERSION

__all__ = [
    "CasadiQpFormulation",
    "Ccs",
    "FormulationNotFoundError",
    "InvalidDataError",
    "InvalidParameterError",
    "MheQpError",
    "MotorFileError",
    "MotorParams",
    "Qp",
    "QpFormulation",
    "QpKind",
    "Solution",
    "SolverNotFoundError",
    "Status",
    "Window",
    "__version__",
    "discretise",
    "discretise_sx",
    "omega_e_to_rpm",
    "rpm_to_omega_e",
]
