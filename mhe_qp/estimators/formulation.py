"""What an MHE formulation is, seen from the core: the Protocol, the window, the CasADi machinery.

A formulation turns one estimation window into a numeric :class:`~mhe_qp.qp.Qp`. It is
written symbolically once (in ``formulations/``): a cost J(z; p) quadratic in the decision
z and linear constraints l(p) ≤ g(z; p) ≤ u(p), with parameters p = (y window, u window,
ω, x_prior, weights). :class:`CasadiQpFormulation` derives P = ∇²J, q = ∇J(0),
A = ∂g/∂z once, wraps them in CasADi Functions, and evaluates those through a CasADi
function buffer on every window (about a microsecond; no expression is rebuilt per window).

Window convention (DESIGN §3, §5): the window ending at sample k holds
y_{k−N}, …, y_k (currents, A, shape (N+1, 2)) and u_{k−N}, …, u_{k−1} (voltages, V,
shape (N, 2)), where u_i is the average voltage over [t_i, t_i + T_s); the dynamics are
x_{i+1} = A_d(ω) x_i + B_d u_i with ω the latest electrical speed estimate (rad/s);
x_prior is x̃_{k−N} = A_d x̂_{k−N−1|k−1} + B_d u_{k−N−1} (paper eq. 6).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import casadi as ca
import numpy as np

from mhe_qp.errors import InvalidDataError, InvalidParameterError
from mhe_qp.model.discrete import check_discretisation, check_ts, discretise_sx
from mhe_qp.model.motor import MotorParams
from mhe_qp.qp import Ccs, Qp

__all__ = [
    "MAX_HORIZON",
    "CasadiQpFormulation",
    "ParamLayout",
    "QpFormulation",
    "Symbols",
    "Weights",
    "Window",
    "built_or_build",
    "check_horizon",
]

#: Largest horizon accepted anywhere.
MAX_HORIZON = 500


def check_horizon(horizon: int) -> int:
    """Return ``horizon`` if it is an integer in [1, MAX_HORIZON], else raise.

    Raises
    ------
    InvalidParameterError
        If the horizon is not an integer between 1 and 500.
    """
    if isinstance(horizon, bool) or int(horizon) != horizon or not 1 <= horizon <= MAX_HORIZON:
        raise InvalidParameterError(
            f"horizon must be an integer between 1 and {MAX_HORIZON}, got {horizon!r}"
        )
    return int(horizon)


def check_positive(name: str, value: float) -> float:
    """Return ``value`` as float if it is finite and > 0, else raise InvalidParameterError."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InvalidParameterError(f"{name} must be a positive number, got {value!r}") from None
    if not (math.isfinite(v) and v > 0.0):
        raise InvalidParameterError(f"{name} must be positive and finite, got {value!r}")
    return v


def built_or_build(
    obj: Any,
    built_type: type,
    what: str,
    horizon: int,
    motor: MotorParams | None,
    ts: float,
    discretisation: str,
    weights: Mapping[str, object] | None,
    check: Callable[[int], int] | None = None,
) -> Any:
    """``obj`` itself if it is already a ``built_type``, else ``obj(horizon, …)`` built.

    The estimators take either a built formulation (model) or its builder
    ``build(horizon, motor=, ts=, discretisation=, **weights)``; ``what`` names it in errors,
    ``check`` (optional) validates the horizon handed to a builder.

    Raises
    ------
    InvalidParameterError
        On weights given with a built object, or an ``obj`` that is neither.
    """
    if isinstance(obj, built_type):
        if weights:
            raise InvalidParameterError(
                f"weights apply to a {what} builder; this {what} is already built"
            )
        return obj
    if callable(obj):
        return obj(
            horizon if check is None else check(horizon),
            motor=motor or MotorParams(),
            ts=ts,
            discretisation=discretisation,
            **dict(weights or {}),
        )
    raise InvalidParameterError(f"{what} must be a built {what} or a builder, got {obj!r}")


@dataclass(frozen=True)
class Window:
    """Data of one estimation window.

    Parameters
    ----------
    y : ndarray, shape (N+1, 2)
        Measured currents i_{α,β} at samples k−N … k (A).
    u : ndarray, shape (N, 2)
        Applied average voltages u_{α,β} over samples k−N … k−1 (V).
    omega_e : float
        Electrical speed used inside A_d (rad/s).
    x_prior : ndarray, shape (4,)
        Arrival prior x̃_{k−N} = [i_α, i_β, φ1, φ2] (A, A, rad/s, rad/s).
    """

    y: np.ndarray
    u: np.ndarray
    omega_e: float
    x_prior: np.ndarray

    def __post_init__(self) -> None:
        y = np.asarray(self.y, dtype=float)
        u = np.asarray(self.u, dtype=float)
        xp = np.asarray(self.x_prior, dtype=float).ravel()
        if y.ndim != 2 or y.shape[1] != 2 or y.shape[0] < 2:
            raise InvalidDataError(f"window y must have shape (N+1, 2) with N >= 1, got {y.shape}")
        if u.shape != (y.shape[0] - 1, 2):
            raise InvalidDataError(
                f"window u must have shape ({y.shape[0] - 1}, 2) to match y, got {u.shape}"
            )
        if xp.shape != (4,):
            raise InvalidDataError(f"x_prior must have 4 entries, got {xp.shape}")
        for name, arr in (("y (currents)", y), ("u (voltages)", u), ("x_prior", xp)):
            if not np.all(np.isfinite(arr)):
                raise InvalidDataError(f"window {name} contains NaN or Inf")
        if not math.isfinite(float(self.omega_e)):
            raise InvalidDataError(f"omega_e must be finite, got {self.omega_e!r}")
        object.__setattr__(self, "y", y)
        object.__setattr__(self, "u", u)
        object.__setattr__(self, "x_prior", xp)
        object.__setattr__(self, "omega_e", float(self.omega_e))

    @property
    def horizon(self) -> int:
        """N, the number of dynamics steps in the window."""
        return self.u.shape[0]


@dataclass(frozen=True)
class ParamLayout:
    """Offsets of the blocks of a formulation's flat parameter vector p.

    p = [vec y (2(N+1)), vec u (2N), ω (1), x_prior (4), w (n_w)]: each attribute is the index
    of its block's first entry, ``size`` the length of p.
    """

    y: int
    u: int
    omega: int
    x_prior: int
    w: int
    size: int

    @classmethod
    def of(cls, horizon: int, n_w: int) -> ParamLayout:
        """The standard layout for horizon N and ``n_w`` weights."""
        u = 2 * (horizon + 1)
        omega = u + 2 * horizon
        return cls(0, u, omega, omega + 1, omega + 5, omega + 5 + n_w)


class Weights(Protocol):
    """A formulation's weights: a frozen dataclass that flattens to the Function's ``w`` input."""

    def to_vector(self) -> np.ndarray:
        """Weights in the order of the formulation's ``w`` parameter."""
        ...


@runtime_checkable
class QpFormulation(Protocol):
    """What the estimator, the harness and the code generator need of a formulation.

    An object with these members runs in :class:`~mhe_qp.estimators.mhe.MheEstimator` (the
    streaming estimator uses ``layout``, ``weights``, ``full_arrival_matrix``,
    ``qp_from_vector`` and ``states_from_vector`` only); the code generator also needs the
    CasADi ``qp_function`` and ``state_function``.
    """

    name: str
    horizon: int
    motor: MotorParams
    ts: float
    discretisation: str
    weights: Weights
    n_z: int
    n_w: int
    #: Offsets of the flat parameter vector's blocks.
    layout: ParamLayout
    #: True when the weights are the 10 upper-triangular entries of a full 4×4 arrival matrix
    #: W (``arrival="kalman"`` writes r·P⁻¹ there every window).
    full_arrival_matrix: bool
    qp_function: ca.Function
    state_function: ca.Function

    def qp_from_vector(self, p: np.ndarray) -> Qp:
        """The numeric QP of a flat parameter vector p (see ``layout``)."""
        ...

    def states_from_vector(self, z: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(x_{k−N}, x_k) from a solution z and the flat parameter vector p."""
        ...

    def pack(self, window: Window, weights: Weights | None = None) -> np.ndarray:
        """Flat parameter vector p of one window."""
        ...

    def qp(self, window: Window, weights: Weights | None = None) -> Qp:
        """The numeric QP of one window."""
        ...

    def states(
        self, z: np.ndarray, window: Window, weights: Weights | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """(x_{k−N}, x_k) from a solution z of the window's QP."""
        ...


@dataclass(frozen=True)
class Symbols:
    """Symbolic parameters handed to a formulation's ``build`` callback.

    Attributes
    ----------
    Y : ca.SX, 2×(N+1)
        Measured currents, column i = sample k−N+i.
    U : ca.SX, 2×N
        Applied voltages, column i = sample k−N+i.
    omega : ca.SX, scalar
        Electrical speed inside A_d (rad/s).
    x_prior : ca.SX, 4×1
        Arrival prior.
    w : ca.SX, n_w×1
        Weights, in the order of the formulation's weights ``to_vector()``.
    A_d : ca.SX, 4×4
        Discrete state matrix, symbolic in ``omega``.
    B_d : ca.DM, 4×2
        Discrete input matrix.
    horizon : int
        N.
    """

    Y: ca.SX
    U: ca.SX
    omega: ca.SX
    x_prior: ca.SX
    w: ca.SX
    A_d: ca.SX
    B_d: ca.DM
    horizon: int


@dataclass(frozen=True)
class Built:
    """What a formulation's ``build`` callback returns (all SX).

    Attributes
    ----------
    z : decision vector; J : scalar cost, quadratic in z; g : linear constraint
    expressions (possibly empty); lbg, ubg : their bounds (may depend on parameters,
    ±inf allowed); x_first, x_last : x_{k−N} and x_k as affine functions of z;
    J_arrival : optional, the part of J beyond the measurement rollout when z = x_{k−N} and
    J = J_arrival + Σ_i ‖y_i − C x_i‖² (``formulations.condensed.measurement_rollout``), a
    function of z, the prior and the weights only: it lets the C generator write the window's
    QP by the block recursion of :mod:`mhe_qp.codegen.condensed` instead of differentiating J.
    """

    z: ca.SX
    J: ca.SX
    g: ca.SX
    lbg: ca.SX
    ubg: ca.SX
    x_first: ca.SX
    x_last: ca.SX
    J_arrival: ca.SX | None = None


def _ccs_pattern(
    sp: ca.Sparsity,
) -> tuple[tuple[int, int], np.ndarray, np.ndarray, np.ndarray]:
    """(shape, indptr, indices, the column of each entry) of a fixed sparsity pattern."""
    indptr = np.asarray(sp.colind(), dtype=np.int64)
    cols = np.repeat(np.arange(sp.size2(), dtype=np.int64), np.diff(indptr))
    return (sp.size1(), sp.size2()), indptr, np.asarray(sp.row(), dtype=np.int64), cols


class CasadiQpFormulation:
    """A formulation made from a symbolic cost and constraints (see module docstring).

    Parameters
    ----------
    name : str
        Formulation name (``"paper"``, ``"condensed"``, …).
    horizon : int
        N, 1 … 500.
    motor : MotorParams
        Estimator model parameters.
    ts : float
        Sample time T_s (s).
    discretisation : {"euler", "exact"}
        Discretisation of the model.
    weights : Weights
        Default weights, used when a call passes none.
    build : callable
        ``build(Symbols) -> Built``, the formulation's mathematics.
    """

    def __init__(
        self,
        name: str,
        horizon: int,
        motor: MotorParams,
        ts: float,
        discretisation: str,
        weights: Weights,
        build: Callable[[Symbols], Built],
    ) -> None:
        self.name = name
        self.horizon = N = check_horizon(horizon)
        self.motor = motor
        self.ts = check_ts(ts)
        self.discretisation = check_discretisation(discretisation)
        self.weights = weights
        w0 = np.asarray(weights.to_vector(), dtype=float)
        self.n_w = w0.shape[0]
        self.layout = ParamLayout.of(N, self.n_w)
        self.full_arrival_matrix = bool(getattr(weights, "full_arrival_matrix", False))

        Y = ca.SX.sym("y", 2, N + 1)
        U = ca.SX.sym("u", 2, N)
        omega = ca.SX.sym("omega")
        x_prior = ca.SX.sym("x_prior", 4)
        w = ca.SX.sym("w", self.n_w)
        A_d, B_d = discretise_sx(motor, self.ts, omega, self.discretisation)
        b = build(Symbols(Y, U, omega, x_prior, w, A_d, B_d, N))
        self._functions(b, [Y, U, omega, x_prior, w], x_prior, w)
        self._w_default = w0

    def _functions(self, b: Built, params: list, x_prior: ca.SX, w: ca.SX) -> None:
        """The CasADi functions of the window QP (``b`` at the symbols ``params``)."""
        name = self.name
        z = b.z
        self.n_z = z.numel()
        zero = ca.DM.zeros(self.n_z)
        P = ca.hessian(b.J, z)[0]
        q = ca.substitute(ca.gradient(b.J, z), z, zero)
        if b.g.numel():
            Ag = ca.jacobian(b.g, z)
            g0 = ca.substitute(b.g, z, zero)
            lo, up = b.lbg - g0, b.ubg - g0
        else:
            Ag, lo, up = ca.SX(0, self.n_z), ca.SX(0, 1), ca.SX(0, 1)
        self.n_con = Ag.size1()

        pnames = ["y", "u", "omega", "x_prior", "w"]
        self.qp_function = ca.Function(
            f"{name}_qp", params, [P, q, Ag, lo, up], pnames, ["P", "q", "A", "lba", "uba"]
        )
        self.state_function = ca.Function(
            f"{name}_states",
            [z, *params],
            [b.x_first, b.x_last],
            ["z", *pnames],
            ["x_first", "x_last"],
        )
        #: (x_prior, w) → (Hessian, gradient at z = 0) of ``Built.J_arrival``, or None
        self.arrival_function: ca.Function | None = None
        if b.J_arrival is not None:
            q_arr = ca.substitute(ca.gradient(b.J_arrival, z), z, zero)
            self.arrival_function = ca.Function(
                f"{name}_arrival",
                [x_prior, w],
                [ca.hessian(b.J_arrival, z)[0], q_arr],
                ["x_prior", "w"],
                ["P", "q"],
            )
        self._P_pattern = _ccs_pattern(P.sparsity())
        self._A_pattern = _ccs_pattern(Ag.sparsity())

        # flat single-input versions, evaluated through buffers on every window
        p = ca.vertcat(*(ca.vec(s) for s in params))
        flat = ca.Function(
            f"{name}_qp_flat",
            [p],
            [_nz(P), ca.densify(q), _nz(Ag), ca.densify(lo), ca.densify(up)],
        )
        self._qp_buf = _Buffer(flat)
        zs = ca.SX.sym("z", self.n_z)
        xs = ca.substitute([b.x_first, b.x_last], [z], [zs])
        pst = ca.vertcat(zs, *(ca.vec(s) for s in params))
        self._state_buf = _Buffer(
            ca.Function(f"{name}_states_flat", [pst], [ca.densify(x) for x in xs])
        )

    # ------------------------------------------------------------------ numeric use
    def pack(self, window: Window, weights: Weights | None = None) -> np.ndarray:
        """Flat parameter vector p = [vec y, vec u, ω, x_prior, w] of one window.

        Raises
        ------
        InvalidDataError
            If the window's horizon differs from the formulation's.
        """
        if window.horizon != self.horizon:
            raise InvalidDataError(
                f"window has horizon {window.horizon}, formulation {self.name!r} was built for "
                f"{self.horizon}"
            )
        w = self._w_default if weights is None else np.asarray(weights.to_vector(), dtype=float)
        return np.concatenate(
            [window.y.ravel(), window.u.ravel(), [window.omega_e], window.x_prior, w]
        )

    def qp(self, window: Window, weights: Weights | None = None) -> Qp:
        """The numeric QP of one window (P and A on fixed sparsity patterns).

        Parameters
        ----------
        window : Window
            Measurements, inputs, speed and prior.
        weights : Weights, optional
            Overrides the formulation's default weights.
        """
        return self.qp_from_vector(self.pack(window, weights))

    def qp_from_vector(self, p: np.ndarray) -> Qp:
        """The numeric QP for a flat parameter vector (see :meth:`pack`)."""
        Pd, q, Ad, lo, up = self._qp_buf(p)
        return Qp(
            Ccs(*self._P_pattern[:3], Pd, self._P_pattern[3]),
            q,
            Ccs(*self._A_pattern[:3], Ad, self._A_pattern[3]),
            lo,
            up,
            {"formulation": self.name, "horizon": self.horizon},
        )

    def states(
        self, z: np.ndarray, window: Window, weights: Weights | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """(x_{k−N}, x_k), each [i_α, i_β, φ1, φ2], from a solution z of the window's QP."""
        return self.states_from_vector(z, self.pack(window, weights))

    def states_from_vector(self, z: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(x_{k−N}, x_k) for a solution z and a flat parameter vector p."""
        x0, xN = self._state_buf(np.concatenate([np.asarray(z, dtype=float), p]))
        return x0, xN

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}({self.name!r}, horizon={self.horizon}, "
            f"discretisation={self.discretisation!r}, n_z={self.n_z}, n_con={self.n_con})"
        )


def _nz(M: ca.SX) -> ca.SX:
    """Structural nonzeros of M, column by column, as a dense column."""
    return ca.vertcat(*M.nonzeros()) if M.nnz() else ca.SX(0, 1)


class _Buffer:
    """Evaluate a one-input CasADi Function through a preallocated buffer (≈1 µs a call)."""

    def __init__(self, f: ca.Function) -> None:
        self.f = f
        self._buf, self._eval = f.buffer()
        self._inp = np.zeros(f.nnz_in(0))
        self._buf.set_arg(0, memoryview(self._inp))
        self._outs = [np.zeros(f.nnz_out(i)) for i in range(f.n_out())]
        for i, o in enumerate(self._outs):
            self._buf.set_res(i, memoryview(o))

    def __call__(self, x: np.ndarray) -> list[np.ndarray]:
        self._inp[:] = x
        self._eval()
        return [o.copy() for o in self._outs]
