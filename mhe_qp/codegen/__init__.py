"""C code generation of the streaming MHE, its ctypes binding and the C benchmark.

:func:`generate_c` writes a self-contained C99 estimator (``<prefix>.h``, ``<prefix>.c``, the
CasADi-generated window function, a Makefile, a CMakeLists.txt, an example and a README)
for a built formulation; :func:`make_c_estimator` compiles it at run time and returns an
object with the :class:`mhe_qp.estimator.Estimator` interface.
"""

from mhe_qp.codegen.binding import CEstimator, CompileError, make_c_estimator
from mhe_qp.codegen.generator import (
    CodegenError,
    GeneratedCode,
    UnsupportedFormulationError,
    generate_c,
)

__all__ = [
    "CEstimator",
    "CodegenError",
    "CompileError",
    "GeneratedCode",
    "UnsupportedFormulationError",
    "generate_c",
    "make_c_estimator",
]
