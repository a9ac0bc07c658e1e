"""Riccati recursion of an OCP-structured equality QP, written out as C for fixed sizes (issue 10).

The QP is the one the formulation's CasADi Functions generate, min ½zᵀPz + qᵀz s.t. Az = l,
with z = [x_0; …; x_N] (``fullspace``, ``paper``) or z = [x_0; …; x_N; ξ_0; …; ξ_{N−1}]
(``noise``), x_i ∈ R⁴. :func:`extract_stages` checks — symbolically for the sparsity, at random
parameter values for the numbers — that it has the stage structure

    rows of stage i:  x_{i+1} − A_d x_i (− ξ_i) = b_i            (the same A_d for every i)
    cost:             Σ_i ½x_iᵀQ_i x_i + q_iᵀx_i + Σ_i ½ξ_iᵀR_iξ_i + r_iᵀξ_i   (no cross terms)

and returns the blocks. Eliminating the equality constraints stage by stage (x_{i+1} is fixed
by x_i and ξ_i) leaves an unconstrained problem in (x_0, ξ_0, …, ξ_{N−1}); the backward
recursion of its cost-to-go V_i(x) = ½xᵀP_i x + p_iᵀx is

    V_N:   P = Q_N, p = q_N
    ξ_i:   S = P + R_i = LDLᵀ, K_i = S⁻¹P, k_i = S⁻¹(p + r_i)
           P ← P − P K_i,  p ← p − P k_i     (ξ_i = −(K_i v + k_i), v = A_d x_i + b_i)
    x_i:   P ← Q_i + A_dᵀ P A_d,  p ← q_i + A_dᵀ(P b_i + p)

then x_0 = −P_0⁻¹p_0 (an LDLᵀ of a 4×4) and a forward pass x_{i+1} = A_d x_i + b_i (+ ξ_i).
Without ξ (``fullspace``) this is the condensed problem in x_0 built by the cost-to-go
recursion. Every step is the exact minimiser of the same strictly convex problem, so the result
is the KKT solution (to rounding); the tests check it against the banded LDLᵀ and Python.

:func:`riccati_code` writes the stage update as straight-line C with the sparsity of A_d and b_i
known at generation time (an entry that is a constant is a literal, a zero is skipped), inside
a loop over the N stages with constant bounds.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from mhe_qp.codegen.errors import CodegenError

__all__ = ["RiccatiStructureError", "Stages", "extract_stages", "riccati_code"]

NX = 4


class RiccatiStructureError(CodegenError, ValueError):
    """The QP does not have the stage-wise structure the Riccati kernel needs."""


@dataclass
class Stages:
    """The stage blocks of the QP (SX, functions of the window's parameters)."""

    horizon: int
    with_xi: bool
    A_d: ca.SX  # NX × NX
    Q: list  # N + 1 blocks NX × NX
    R: list  # N blocks (with_xi)
    x_index: list  # z index of x_i[j]: x_index[i][j]
    xi_index: list  # z index of ξ_i[j]


def _block(M: ca.SX, rows: list[int], cols: list[int]) -> ca.SX:
    return M[rows, cols]


def extract_stages(P: ca.SX, A: ca.SX, params: list, horizon: int) -> Stages:
    """Check the stage structure of (P, A) and return its blocks.

    Parameters
    ----------
    P, A : SX
        Hessian and equality matrix of the QP (functions of ``params``).
    params : list of SX
        The symbols they depend on (evaluated at random values for the numeric checks).
    horizon : int
        N.

    Raises
    ------
    RiccatiStructureError
        With the first property that fails.
    """
    N = horizon
    n_z, m = P.size1(), A.size1()
    if m != NX * N:
        raise RiccatiStructureError(f"{m} equality rows, expected {NX * N} (4 per stage)")
    if n_z == NX * (N + 1):
        with_xi = False
    elif n_z == NX * (N + 1) + NX * N:
        with_xi = True
    else:
        raise RiccatiStructureError(
            f"{n_z} variables: neither X = [x_0..x_N] ({NX * (N + 1)}) nor [X; Ξ] "
            f"({NX * (2 * N + 1)})"
        )
    xi = [[NX * i + j for j in range(NX)] for i in range(N + 1)]
    ξi = [[NX * (N + 1) + NX * i + j for j in range(NX)] for i in range(N)] if with_xi else []
    # structural sparsity: A only in its stage blocks, P only in the diagonal blocks
    allowed_a = set()
    for i in range(N):
        rows = range(NX * i, NX * i + NX)
        cols = xi[i] + xi[i + 1] + (ξi[i] if with_xi else [])
        allowed_a |= {(r, c) for r in rows for c in cols}
    allowed_p = set()
    for blk in xi + ξi:
        allowed_p |= {(r, c) for r in blk for c in blk}
    for M, allowed, what in ((A, allowed_a, "A"), (P, allowed_p, "P")):
        sp = M.sparsity()
        cols = np.repeat(np.arange(sp.size2()), np.diff(np.asarray(sp.colind())))
        for r, c in zip(sp.row(), cols, strict=True):
            if (int(r), int(c)) not in allowed:
                raise RiccatiStructureError(
                    f"{what}[{r}, {c}] couples stages (not an OCP-structured QP)"
                )
    A_d = -_block(A, list(range(NX)), xi[0])
    eye = ca.DM.eye(NX)
    checks = []
    for i in range(N):
        rows = list(range(NX * i, NX * i + NX))
        checks.append((_block(A, rows, xi[i + 1]), eye, f"the x_{i + 1} block of stage {i}"))
        checks.append((-_block(A, rows, xi[i]), A_d, f"A_d of stage {i}"))
        if with_xi:
            checks.append((_block(A, rows, ξi[i]), -eye, f"the ξ_{i} block of stage {i}"))
    f = ca.Function("chk", params, [ca.densify(ca.vertcat(*(ca.vec(a) for a, _, _ in checks)))])
    g = ca.Function("chk2", params, [ca.densify(ca.vertcat(*(ca.vec(b) for _, b, _ in checks)))])
    rng = np.random.default_rng(0)
    for _ in range(2):
        args = [rng.normal(size=p.shape) for p in params]
        a = np.asarray(f(*args), dtype=float).ravel()
        b = np.asarray(g(*args), dtype=float).ravel()
        if not np.allclose(a, b, rtol=1e-12, atol=1e-12):
            bad = int(np.argmax(np.abs(a - b) > 1e-12)) // (NX * NX)
            raise RiccatiStructureError(f"{checks[bad][2]} is not the stage pattern")
    Q = [_block(P, xi[i], xi[i]) for i in range(N + 1)]
    R = [_block(P, ξi[i], ξi[i]) for i in range(N)] if with_xi else []
    return Stages(N, with_xi, A_d, Q, R, xi, ξi)


# --------------------------------------------------------------------------- C writing
def _u(a: int, b: int) -> int:
    """Index of (a, b) in the packed upper triangle of a symmetric NX × NX matrix."""
    a, b = min(a, b), max(a, b)
    return a * NX - a * (a - 1) // 2 + (b - a)


def _sum(terms: list[str]) -> str:
    if not terms:
        return "0"
    out = terms[0]
    for t in terms[1:]:
        out += (" - " + t[1:]) if t.startswith("-") else (" + " + t)
    return out


def _mul(coef: str | None, var: str) -> str:
    """coef·var; coef None means 1, '-' means −1."""
    if coef is None:
        return var
    if coef == "-":
        return "-" + var
    return f"{coef} * {var}"


class _Entries:
    """Entries of SX expressions as C: a literal, skipped when zero, or a window output."""

    def __init__(self, lit, name: str, state: str = "s") -> None:
        self.lit = lit
        self.name = name
        self.state = state
        self.exprs: list = []

    def entry(self, e: ca.SX) -> str | None:
        """None for a zero, 'one' for 1, else the C expression."""
        if e.is_zero():
            return None
        if e.is_constant():
            v = float(ca.evalf(e))
            if v == 0.0:
                return None
            if v == 1.0:
                return "one"
            if v == -1.0:
                return "minus"
            return self.lit(v)
        for k, old in enumerate(self.exprs):
            if ca.is_equal(old, e, 2):
                return f"{self.state}->{self.name}[{k}]"
        self.exprs.append(e)
        return f"{self.state}->{self.name}[{len(self.exprs) - 1}]"


def _coef(c: str) -> str | None:
    return {"one": None, "minus": "-"}.get(c, c)


def _ldl(
    S: list[str],
    rhs: list[list[str]],
    out: list[list[str]],
    tag: str,
    const: dict[int, float] | None = None,
) -> list[str]:
    """Unrolled LDLᵀ of the packed symmetric S (names of its 10 entries), solves S X = rhs.

    Each rhs is a list of NX C expressions; out names the NX results. Fails (returns 1 from
    the enclosing function) on a pivot that is not positive (NaN included). ``const`` gives the
    value of the packed entries that are constants (their S names are literals): a zero entry
    drops the products it would enter (an exact 0 · finite adds nothing), so L keeps the
    sparsity of S where it can, and a pivot that is a positive constant is not tested (its
    reciprocal then folds at compile time).
    """
    const = const or {}
    L: dict[tuple[int, int], str] = {}
    zero: set[tuple[int, int]] = set()  # L_ik known to be 0
    dinv: list[str] = []
    lines = []

    def minus(head: str, terms: list[str]) -> str:
        return head + "".join(f" - {t}" for t in terms)

    for j in range(NX):
        # u_jk = L_jk d_k kept as t{tag}_jk, L_jk = u_jk / d_k
        terms = [f"{L[(j, k)]} * {tag}u{j}{k}" for k in range(j) if (j, k) not in zero]
        d = f"{tag}d{j}"
        lines.append(f"real_t {d} = {minus(S[_u(j, j)], terms)};")
        if terms or not const.get(_u(j, j), 0.0) > 0:
            lines.append(f"if (!({d} > 0)) return 1;")
        lines.append(f"real_t {tag}i{j} = 1 / {d};")
        dinv.append(f"{tag}i{j}")
        for i in range(j + 1, NX):
            acc = [
                f"{L[(i, k)]} * {tag}u{j}{k}"
                for k in range(j)
                if (i, k) not in zero and (j, k) not in zero
            ]
            if not acc and const.get(_u(i, j)) == 0.0:
                zero.add((i, j))
                continue
            lines.append(f"real_t {tag}u{i}{j} = {minus(S[_u(i, j)], acc)};")
            lines.append(f"real_t {tag}l{i}{j} = {tag}u{i}{j} * {tag}i{j};")
            L[(i, j)] = f"{tag}l{i}{j}"
    for b, x in zip(rhs, out, strict=True):
        # forward L y = b, y /= d, backward Lᵀ x = y (in place in the out names)
        for i in range(NX):
            acc = [f"{L[(i, k)]} * {x[k]}" for k in range(i) if (i, k) not in zero]
            lines.append(f"{x[i]} = {minus(b[i], acc)};")
        for i in range(NX):
            lines.append(f"{x[i]} *= {dinv[i]};")
        for i in range(NX - 1, -1, -1):
            acc = [f"{L[(k, i)]} * {x[k]}" for k in range(i + 1, NX) if (k, i) not in zero]
            if acc:
                lines.append(f"{x[i]} -= " + " + ".join(acc) + ";")
    return lines


def ldl_lines(
    S: list[str],
    rhs: list[list[str]],
    out: list[list[str]],
    const: dict[int, float] | None = None,
) -> list[str]:
    """Unrolled LDLᵀ solve S X = rhs of a packed symmetric 4×4 (see :func:`_ldl`)."""
    return _ldl(S, rhs, out, "c", const)


def _sym_entries(M: ca.SX, ent: _Entries) -> list[str | None]:
    """The packed upper triangle of the symmetric NX × NX block ``M`` as C entries."""
    return [ent.entry(M[a, b]) for a in range(NX) for b in range(a, NX)]


def _one(c: str, lit) -> str:
    """A C entry as a value: the literal 1 for ``'one'``."""
    return lit(1.0) if c == "one" else c


def _adds(M: ca.SX, ent: _Entries, target: str, lit) -> list[str]:
    """``target[k] += M_k;`` for each nonzero packed entry of ``M``."""
    return [
        f"{target}[{k}] += {_one(c, lit)};"
        for k, c in enumerate(_sym_entries(M, ent))
        if c is not None
    ]


def _cost_lines(st: Stages, lit, q_ref, qm: _Entries) -> dict[str, list[str]]:
    """The stage-cost additions, the terminal cost and the linear cost of stage ``i``.

    Returns ``ric_add`` (Q_1..Q_{N−1}, one set of literals: they must agree), ``ric_add0``
    (Q_0), ``ric_term`` (P = Q_N, p = q_N) and ``q_lines`` (p += q_i in the stage loop).
    """
    N = st.horizon
    mid = [st.Q[i] for i in range(1, N)]
    same = all(_equal_const(M, mid[0]) for M in mid) if mid else True
    if not same:
        raise RiccatiStructureError("the stage costs Q_1..Q_(N-1) differ; not supported")
    ric_add = _adds(mid[0], qm, "P", lit) if mid else []
    ric_add0 = _adds(st.Q[0], qm, "P", lit)
    ric_term = [
        f"P[{k}] = {'0' if c is None else _one(c, lit)};"
        for k, c in enumerate(_sym_entries(st.Q[N], qm))
    ]
    ric_term += [f"p[{j}] = {q_ref(st.x_index[N][j]) or '0'};" for j in range(NX)]
    # linear cost of stage i: q_z at z = 4 i + j (the loop's i)
    q_lines = []
    for j in range(NX):
        refs = [q_ref(st.x_index[i][j]) for i in range(N)]
        if any(r is not None for r in refs):
            q_lines.append(f"p[{j}] += s->q[{NX} * i + {j}];")
    return {"ric_add": ric_add, "ric_add0": ric_add0, "ric_term": ric_term, "q_lines": q_lines}


def _xi_lines(st: Stages, lit, q_ref) -> list[str]:
    """The elimination of ξ_i in the stage update: K_i, k_i, P ← P − P K_i, p ← p − P k_i."""
    N = st.horizon
    rm = _Entries(lit, "Rm")
    R_e = _sym_entries(st.R[0], rm)
    if not all(_equal_const(M, st.R[0]) for M in st.R):
        raise RiccatiStructureError("the noise costs R_i differ between stages")
    if rm.exprs:
        raise RiccatiStructureError("the noise cost R depends on the window data")
    r_any = any(q_ref(st.xi_index[i][j]) is not None for i in range(N) for j in range(NX))
    S = [f"P[{k}]" if c is None else f"(P[{k}] + {_one(c, lit)})" for k, c in enumerate(R_e)]
    rr = [
        f"p[{j}] + s->q[{NX * (N + 1)} + {NX} * i + {j}]" if r_any else f"p[{j}]" for j in range(NX)
    ]
    Pcol = [[f"P[{_u(r, c)}]" for r in range(NX)] for c in range(NX)]
    Kc = [[f"K[{NX * r + c}]" for r in range(NX)] for c in range(NX)]  # K row-major
    kk = [f"k[{r}]" for r in range(NX)]
    lines = [f"real_t *K = s->ric_K[i], *k = s->ric_k[i], Pt[{NX * (NX + 1) // 2}];"]
    lines += _ldl(S, [*Pcol, rr], [*Kc, kk], "x")
    # P ← P − P K, p ← p − P k (P K is symmetric: P S⁻¹ P)
    for a in range(NX):
        for b in range(a, NX):
            acc = " + ".join(f"P[{_u(a, c)}] * K[{NX * c + b}]" for c in range(NX))
            lines.append(f"Pt[{_u(a, b)}] = P[{_u(a, b)}] - ({acc});")
    for a in range(NX):
        acc = " + ".join(f"P[{_u(a, c)}] * k[{c}]" for c in range(NX))
        lines.append(f"p[{a}] -= {acc};")
    for t in range(NX * (NX + 1) // 2):
        lines.append(f"P[{t}] = Pt[{t}];")
    return lines


def _push_lines(A: list[list[str | None]], b_nz: list[int]) -> list[str]:
    """The cost-to-go pushed through the dynamics: P ← A_dᵀ P A_d, p ← A_dᵀ(P b_i + p)."""
    lines = []
    # t = P b + p
    for r in range(NX):
        terms = [f"P[{_u(r, j)}] * s->l[{NX} * i + {j}]" for j in b_nz]
        lines.append(f"real_t t{r} = " + _sum([f"p[{r}]", *terms]) + ";")
    # T = P A (columns with a nonzero of A)
    for r in range(NX):
        for c in range(NX):
            terms = [_mul(_coef(A[k][c]), f"P[{_u(r, k)}]") for k in range(NX) if A[k][c]]
            # read below for P[a, c], a ≤ c, when A[r][a] ≠ 0
            if terms and any(A[r][a] for a in range(c + 1)):
                lines.append(f"real_t T{r}{c} = {_sum(terms)};")
    # P = Aᵀ T (upper), p = Aᵀ t
    for a in range(NX):
        for b in range(a, NX):
            col_b = any(A[k][b] for k in range(NX))
            terms = [_mul(_coef(A[k][a]), f"T{k}{b}") for k in range(NX) if A[k][a] and col_b]
            lines.append(f"P[{_u(a, b)}] = {_sum(terms)};")
    for a in range(NX):
        terms = [_mul(_coef(A[k][a]), f"t{k}") for k in range(NX) if A[k][a]]
        lines.append(f"p[{a}] = {_sum(terms)};")
    return lines


def _forward_lines(st: Stages, A: list[list[str | None]], b_nz: list[int]) -> list[str]:
    """The forward pass of stage ``i``: v = A_d x + b_i (+ ξ_i), z's x_{i+1} (and ξ_i)."""
    N = st.horizon
    fwd = []
    for j in range(NX):
        terms = [_mul(_coef(A[j][c]), f"x[{c}]") for c in range(NX) if A[j][c]]
        if j in b_nz:
            terms.append(f"s->l[{NX} * i + {j}]")
        fwd.append(f"v[{j}] = {_sum(terms)};")
    if st.with_xi:
        for j in range(NX):
            acc = " + ".join(f"s->ric_K[i][{NX * j + c}] * v[{c}]" for c in range(NX))
            fwd.append(f"xi[{j}] = -({acc} + s->ric_k[i][{j}]);")
            fwd.append(f"z[{NX * (N + 1)} + {NX} * i + {j}] = xi[{j}];")
        for j in range(NX):  # after every ξ row has read v
            fwd.append(f"v[{j}] += xi[{j}];")
    for j in range(NX):
        fwd.append(f"z[{NX} * (i + 1) + {j}] = v[{j}];")
    return fwd


def riccati_code(st: Stages, lit, q_ref, l_ref) -> tuple[dict, list]:
    """C of the Riccati solve of :class:`Stages`.

    Parameters
    ----------
    st : Stages
    lit : callable
        float → C literal of ``real_t``.
    q_ref, l_ref : callable
        z index → C expression of q_z, constraint row → C expression of l_row.

    Returns
    -------
    solve : dict
        Template values: ``ric_stage`` (lines of the stage update, in a function of
        ``s``, ``i``, ``P``, ``p``), ``ric_term`` / ``ric_add`` / ``ric_add0`` (terminal cost
        and stage cost additions), ``ric_final`` (x_0 solve), ``ric_fwd`` (forward pass),
        ``ric_xi`` (bool).
    exprs : list of (name, list of SX)
        Window outputs the code reads (A_d and non-constant Q, R entries).
    """
    N = st.horizon
    ad = _Entries(lit, "Ad")
    A = [[ad.entry(st.A_d[r, c]) for c in range(NX)] for r in range(NX)]
    qm = _Entries(lit, "Qm")
    cost = _cost_lines(st, lit, q_ref, qm)
    # b_i: the constraint rows 4 i + j; a row that is zero in every stage is skipped
    b_nz = [j for j in range(NX) if any(l_ref(NX * i + j) is not None for i in range(N))]
    lines = _xi_lines(st, lit, q_ref) if st.with_xi else []
    lines += _push_lines(A, b_nz)
    lines += cost["q_lines"]
    # x_0 = −P⁻¹ p
    x0 = [f"z[{st.x_index[0][j]}]" for j in range(NX)]
    final = _ldl(
        [f"P[{k}]" for k in range(NX * (NX + 1) // 2)], [[f"-p[{j}]" for j in range(NX)]], [x0], "f"
    )
    solve = {
        "ric_stage": lines,
        "ric_term": cost["ric_term"],
        "ric_add": cost["ric_add"],
        "ric_add0": cost["ric_add0"],
        "ric_final": final,
        "ric_fwd": _forward_lines(st, A, b_nz),
        "ric_xi": st.with_xi,
    }
    exprs = [(name, ent.exprs) for name, ent in (("Ad", ad), ("Qm", qm)) if ent.exprs]
    return solve, exprs


def _equal_const(a: ca.SX, b: ca.SX) -> bool:
    """Whether the blocks are the same constant matrix, or structurally equal expressions."""
    if a.is_constant() and b.is_constant():
        return bool(np.array_equal(np.asarray(ca.evalf(a)), np.asarray(ca.evalf(b))))
    return all(ca.is_equal(a[k], b[k], 2) for k in range(a.numel()))
