"""Exceptions of the C code generator and of the compiler driver."""

from __future__ import annotations

from mhe_qp.errors import MheQpError

__all__ = ["CodegenError", "CompileError"]


class CodegenError(MheQpError):
    """C code generation failed for a reason the user can act on."""


class CompileError(CodegenError, RuntimeError):
    """The system C compiler is missing or rejected the generated code."""
