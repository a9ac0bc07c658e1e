"""The C99 of a speed-state MHE kernel, written from its CasADi algorithm (:func:`kernel_c`).

The operations of CasADi's generated C of a Function of :mod:`mhe_qp.codegen.speed_kernels`,
in its order and with its constants, written as one ``const`` per value (see :func:`kernel_c`).
"""

from __future__ import annotations

import math
import re

import casadi as ca

__all__ = ["RUNTIME_INPUT", "kernel_c"]

#: The input of the run-time weights kernels that holds (q_0 … q_{nx−1}, r): last of all
#: the parameters :func:`kernel_c` writes (after the outputs and ``w``).
RUNTIME_INPUT = "prm"

_C_BINARY = {ca.OP_ADD: "+", ca.OP_SUB: "-", ca.OP_MUL: "*", ca.OP_DIV: "/"}
_C_CALL = {ca.OP_SIN: "sin", ca.OP_COS: "cos", ca.OP_EXP: "exp", ca.OP_SQRT: "sqrt"}


def kernel_c(
    fn: ca.Function,
    name: str,
    outputs: list[str],
    *,
    f: str = "",
    restrict: bool = False,
    reload: bool = False,
    work: bool = False,
    qualifier: str = "",
) -> str:
    """C99 of ``fn``'s algorithm as ``static void name(inputs, outputs[, w])`` (type real_t).

    The operations of CasADi's generated C, in its order, with the same constants (so the
    same results bit for bit), written so that gcc allocates registers better: an input is
    read where it is used (on x86-64 a memory operand, not a variable kept live), every value
    a ``const`` of its own. ``outputs`` orders the output parameters (names of ``fn``); an
    output named ``w_*`` is not one: its values go into ``w`` (in order) as they are formed
    and are read from there. ``reload``: a value written to an output is read back from it
    too. ``restrict``: the inputs are ``const real_t *restrict`` (their reads may then be
    merged: fewer loads where there are registers enough). ``work``: the ``w`` parameter even
    without ``w_*`` outputs. ``qualifier``: written before ``void`` (e.g. a macro that keeps
    the compiler from inlining it). ``f``: the libm suffix ("f" for float). An input named
    :data:`RUNTIME_INPUT` is the last parameter of all.
    """
    g = ca.Function("g", fn.sx_in(), fn.call(fn.sx_in()), {"live_variables": False})
    in_names = fn.name_in()
    out_names = fn.name_out()
    offset = _work_offsets(fn)
    if sorted(outputs) != sorted(n for n in out_names if not n.startswith("w_")):
        raise ValueError(f"outputs {outputs} are not {fn.name()}'s")
    body = _kernel_body(g, fn, _output_stores(g, out_names, offset), reload=reload, f=f)
    qual = "*restrict " if restrict else "*"
    head = [n for n in in_names if n != RUNTIME_INPUT]
    params = [f"const real_t {qual}{n}" for n in head] + [f"real_t *{n}" for n in outputs]
    if offset or work:
        params.append("real_t *w")
    if RUNTIME_INPUT in in_names:  # the run-time weights last: the calls append them
        params.append(f"const real_t {qual}{RUNTIME_INPUT}")
    text = "\n".join(body)
    names = [*in_names, *(["w"] if offset or work else [])]
    unused = "".join(f"    (void){n};\n" for n in names if not re.search(rf"\b{n}\[", text))
    return f"static {qualifier}void {name}({', '.join(params)})\n{{\n{unused}{text}\n}}\n"


def _work_offsets(fn: ca.Function) -> dict[int, int]:
    """The first index in ``w`` of each output named ``w_*`` (by output number), in order."""
    offset, k = {}, 0
    for i, n in enumerate(fn.name_out()):
        if n.startswith("w_"):
            offset[i] = k
            k += fn.nnz_out(i)
    return offset


def _output_stores(
    g: ca.Function, out_names: list[str], offset: dict[int, int]
) -> dict[int, list[str]]:
    """The C destinations (``name[k]`` or ``w[k]``) of each work variable of ``g`` written out."""
    stores: dict[int, list[str]] = {}
    for j in range(g.n_instructions()):
        if g.instruction_id(j) == ca.OP_OUTPUT:
            oi, nz = g.instruction_output(j)
            dest = f"w[{offset[oi] + nz}]" if oi in offset else f"{out_names[oi]}[{nz}]"
            stores.setdefault(g.instruction_input(j)[0], []).append(dest)
    return stores


def _operation_c(
    g: ca.Function, j: int, home: dict[int, str], fn: ca.Function, f: str
) -> str | None:
    """The C expression of instruction ``j`` of ``g`` (``fn``'s algorithm; operands from ``home``).

    None for an input or a constant: its C (``in[k]``, ``(real_t)c``) is put in ``home``.
    """
    op, o, i = g.instruction_id(j), g.instruction_output(j), g.instruction_input(j)
    if op == ca.OP_INPUT:
        home[o[0]] = f"{fn.name_in(i[0])}[{i[1]}]"
        return None
    if op == ca.OP_CONST:
        c = float(g.instruction_constant(j))
        if not math.isfinite(c):
            raise ValueError(f"{fn.name()}: a non-finite constant")
        home[o[0]] = f"(real_t){c!r}"
        return None
    if op in _C_BINARY:
        return f"{home[i[0]]} {_C_BINARY[op]} {home[i[1]]}"
    if op == ca.OP_NEG:
        return f"-{home[i[0]]}"
    if op == ca.OP_INV:  # 1/x (the smoothed sign's derivative, inverter_model)
        return f"(real_t)1 / {home[i[0]]}"
    if op == ca.OP_SQ:
        return f"{home[i[0]]} * {home[i[0]]}"
    if op == ca.OP_TWICE:
        return f"{home[i[0]]} + {home[i[0]]}"
    if op in _C_CALL:
        return f"{_C_CALL[op]}{f}({home[i[0]]})"
    raise ValueError(f"{fn.name()}: operation {op} has no C here")


def _kernel_body(
    g: ca.Function, fn: ca.Function, stores: dict[int, list[str]], *, reload: bool, f: str
) -> list[str]:
    """The statements of :func:`kernel_c`: one ``const`` (or a store) per operation of ``g``."""
    home: dict[int, str] = {}
    body = []
    for j in range(g.n_instructions()):
        if g.instruction_id(j) == ca.OP_OUTPUT:
            continue
        o = g.instruction_output(j)
        expr = _operation_c(g, j, home, fn, f)
        dests = stores.get(o[0], [])
        if expr is None:  # an input or a constant written out as it is
            body += [f"    {d} = {home[o[0]]};" for d in dests]
            continue
        first = next((d for d in dests if reload or d.startswith("w[")), None)
        if first is not None:
            body.append(f"    {first} = {expr};")
            home[o[0]] = first
        else:
            body.append(f"    const real_t t{o[0]} = {expr};")
            home[o[0]] = f"t{o[0]}"
        body += [f"    {d} = {home[o[0]]};" for d in dests if d != first]
    return body
