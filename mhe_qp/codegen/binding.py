"""ctypes binding of the generated C estimator, compiled at run time and cached.

:func:`make_c_estimator` generates the C of a formulation (:func:`~mhe_qp.codegen.generate_c`),
compiles it with the system C compiler into the cache of :mod:`mhe_qp.codegen.build`
(``$MHE_QP_CACHE``, default the user cache dir) under a folder named by a hash of the options,
the generator's own source and templates, the compiler and its flags, and loads it. A second
call with the same options only loads the library.

:class:`CEstimator` has the :class:`mhe_qp.estimators.mhe.Estimator` interface (``reset``,
``step``) and a vectorised :meth:`CEstimator.run` that loops in C.
"""

from __future__ import annotations

import ctypes
import json
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np

from mhe_qp.codegen import abi
from mhe_qp.codegen.build import cache_root, cached_build, compile_shared, find_compiler
from mhe_qp.codegen.errors import CompileError
from mhe_qp.codegen.generator import (
    estimator_defaults,
    generate_c,
    generation_meta,
    options_key,
)
from mhe_qp.codegen.speed_mhe import is_speed_model
from mhe_qp.errors import InvalidParameterError
from mhe_qp.estimators.config import PllConfig
from mhe_qp.estimators.formulation import QpFormulation
from mhe_qp.estimators.speed_mhe import SpeedOptions
from mhe_qp.model.motor import MotorParams

__all__ = [
    "CEstimator",
    "CompileError",
    "build_library",
    "build_speed_library",
    "cache_dir",
    "compile_shared",
    "find_compiler",
    "make_c_estimator",
]

#: Flags of the run-time build: ISO C, no FMA contraction, so double results match Python's.
DEFAULT_CFLAGS: tuple[str, ...] = ("-std=c99", "-O2", "-fPIC", "-ffp-contract=off")

#: Root of the compiled-estimator cache (see :mod:`mhe_qp.codegen.build`).
cache_dir = cache_root


class CEstimator:
    """The generated C estimator behind the :class:`~mhe_qp.estimators.mhe.Estimator` interface.

    Parameters
    ----------
    library : Path
        Shared library compiled from the generated code.
    prefix : str
        C prefix used at generation.
    float32 : bool
        Whether the code is single precision.
    meta : dict
        Generation metadata (``<prefix>_meta.json``).
    """

    def __init__(self, library: Path, prefix: str, float32: bool, meta: dict) -> None:
        self.library = Path(library)
        self.prefix = prefix
        self.float32 = float32
        self.meta = meta
        self.horizon = int(meta["horizon"])
        self.ts = float(meta["ts"])
        self.dtype = np.float32 if float32 else np.float64
        real = ctypes.c_float if float32 else ctypes.c_double
        self._real = real
        lib = ctypes.CDLL(str(self.library))
        self._lib = lib
        fns = {}
        for fn in abi.FUNCTIONS:  # the ABI written once, as for the header's prototypes
            f = getattr(lib, fn.name(prefix))
            f.argtypes, f.restype = abi.ctypes_signature(fn, real)
            fns[fn.suffix] = f
        self._state = ctypes.create_string_buffer(int(fns["state_size"]()))
        self._init = fns["init"]
        self._restart = fns["restart"]
        self._step = fns["step"]
        self._run = fns["run"]
        # the speed-state MHE's trust signal (DESIGN §9), beside the common ABI
        self._trust = getattr(lib, f"{prefix}_trust", None) if meta.get("trust") else None
        if self._trust is not None:
            rp, ip = ctypes.POINTER(real), ctypes.POINTER(ctypes.c_int)
            self._trust.argtypes, self._trust.restype = [ctypes.c_void_p, rp, rp], ctypes.c_int
            self._run_trust = getattr(lib, f"{prefix}_run_trust")
            self._run_trust.argtypes = [ctypes.c_void_p, ctypes.c_long, rp, rp, rp, rp, ip, rp, rp]
            self._run_trust.restype = ctypes.c_long
            self._sth, self._som = real(), real()
        # the run-time weights build (runtime_weights): Q, r and the low-speed limit set here
        self._set_weights = None
        if meta.get("runtime_weights"):
            self._set_weights = getattr(lib, f"{prefix}_set_weights")
            self._set_weights.argtypes = [ctypes.c_void_p, ctypes.POINTER(real), real, real]
            self._set_weights.restype = ctypes.c_int
        self._i = (real * 2)()
        self._u = (real * 2)()
        self._th = real()
        self._om = real()
        self.reset()

    def set_weights(self, q_diag: Sequence[float], r_var: float, omega_low: float) -> None:
        """Set the weights of a run-time weights build (``<prefix>_set_weights``).

        Parameters
        ----------
        q_diag : sequence of float
            Q's diagonal, one variance per state per step (SI units squared), each > 0.
        r_var : float
            Current noise variance (A²), > 0.
        omega_low : float
            The trust signal's low-speed limit (rad/s, electrical), ≥ 0
            (:func:`mhe_qp.estimators.trust.speed_trust_settings`).

        Raises
        ------
        InvalidParameterError
            On a library with the weights compiled in, a q_diag of the wrong length, or a
            value the C refuses (not finite, not positive).
        """
        if self._set_weights is None:
            raise InvalidParameterError(
                f"{self.library}: the weights are compiled into this package; build it with "
                "runtime_weights=True to set them at run time"
            )
        nx = int(self.meta["nx"])
        if len(q_diag) != nx:
            raise InvalidParameterError(f"q_diag needs {nx} entries, got {len(q_diag)}")
        q = (self._real * nx)(*(float(v) for v in q_diag))
        rc = self._set_weights(self._state, q, float(r_var), float(omega_low))
        if rc < 0:
            raise InvalidParameterError(
                f"set_weights: the C refused q_diag = {list(q_diag)!r}, r_var = {r_var!r}, "
                f"omega_low = {omega_low!r} (q and r must be finite and > 0, omega_low >= 0)"
            )
        self.meta = {**self.meta, "q_diag": [float(v) for v in q_diag], "r_var": float(r_var)}
        self.meta["trust"] = {**self.meta["trust"], "omega_low": float(omega_low)}

    def reset(self, theta0: float = 0.0, omega0: float = 0.0) -> None:
        """Forget the past; θ0 (rad) and ω0 (rad/s) are the electrical state at the next sample.

        Raises
        ------
        InvalidParameterError
            When the C refuses the start (``<prefix>_init`` returned its invalid-argument
            status: θ0 or ω0 not finite, or |ω0| above the package's ``OMEGA_MAX``); the C
            estimator then starts from 0, 0.
        """
        self._started("reset", self._init(self._state, float(theta0), float(omega0)), omega0)

    def restart(self, theta0: float, omega0: float) -> None:
        """Start again after lost samples at θ0 (rad), ω0 (rad/s) (``<prefix>_restart``).

        Raises
        ------
        InvalidParameterError
            As :meth:`reset`.
        """
        self._started("restart", self._restart(self._state, float(theta0), float(omega0)), omega0)

    @staticmethod
    def _started(what: str, rc: int | None, omega0: float) -> None:
        """Turn the C's refusal of a start into the Python error a caller can act on."""
        if rc is not None and rc < 0:
            raise InvalidParameterError(
                f"{what}: the C estimator refused theta0/omega0 (status {rc}): both must be "
                f"finite and |omega0| within the package's OMEGA_MAX (omega0 = {omega0!r} rad/s)"
            )

    def step(
        self, i_ab: Sequence[float] | np.ndarray, u_ab_prev: Sequence[float] | np.ndarray
    ) -> tuple[float, float, int]:
        """One sample: i_k (A) and u_{k−1} (V) → (θ̂_e rad, ω̂_e rad/s, status).

        Status as :mod:`mhe_qp.estimators.mhe`: 0 valid, > 0 filling, −1 invalid input,
        −2 solver failure.
        """
        self._i[0], self._i[1] = float(i_ab[0]), float(i_ab[1])
        self._u[0], self._u[1] = float(u_ab_prev[0]), float(u_ab_prev[1])
        st = self._step(
            self._state, self._i, self._u, ctypes.byref(self._th), ctypes.byref(self._om)
        )
        return float(self._th.value), float(self._om.value), int(st)

    def run(
        self, i_ab: np.ndarray, u_ab_prev: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Many samples in one C loop (continues from the current state).

        Parameters
        ----------
        i_ab : array_like, shape (n, 2)
            Currents i_k (A).
        u_ab_prev : array_like, shape (n, 2)
            Voltages u_{k−1} (V); row k is the average over [t_{k−1}, t_k).

        Returns
        -------
        theta_e, omega_e : ndarray, shape (n,)
            Electrical angle (rad) and speed (rad/s) estimates.
        status : ndarray of int32, shape (n,)

        Raises
        ------
        InvalidDataError
            If the shapes do not match.
        """
        from mhe_qp.errors import InvalidDataError

        i = np.ascontiguousarray(i_ab, dtype=self.dtype)
        u = np.ascontiguousarray(u_ab_prev, dtype=self.dtype)
        if i.ndim != 2 or i.shape[1] != 2 or u.shape != i.shape:
            raise InvalidDataError(
                f"run needs i_ab and u_ab_prev of the same shape (n, 2), got {i.shape} and "
                f"{u.shape}"
            )
        n = i.shape[0]
        th = np.empty(n, dtype=self.dtype)
        om = np.empty(n, dtype=self.dtype)
        st = np.empty(n, dtype=np.int32)
        rp = ctypes.POINTER(self._real)
        self._run(
            self._state,
            n,
            i.ctypes.data_as(rp),
            u.ctypes.data_as(rp),
            th.ctypes.data_as(rp),
            om.ctypes.data_as(rp),
            st.ctypes.data_as(ctypes.POINTER(ctypes.c_int)),
        )
        return th.astype(float), om.astype(float), st

    @property
    def has_trust(self) -> bool:
        """Whether the library has the trust signal (``<prefix>_trust``)."""
        return self._trust is not None

    def trust(self) -> tuple[int, float, float]:
        """The trust signal of the last step: (status, σ_θ (rad), σ_ω (rad/s))."""
        if self._trust is None:
            from mhe_qp.errors import EstimatorBackendError

            raise EstimatorBackendError(f"{self.library}: this package has no trust signal")
        st = self._trust(self._state, ctypes.byref(self._sth), ctypes.byref(self._som))
        return int(st), float(self._sth.value), float(self._som.value)

    def run_trust(
        self, i_ab: np.ndarray, u_ab_prev: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """As :meth:`run`, with the trust status and σ_θ (rad), σ_ω (rad/s) per sample."""
        self.trust()  # refuses a package without it
        i = np.ascontiguousarray(i_ab, dtype=self.dtype)
        u = np.ascontiguousarray(u_ab_prev, dtype=self.dtype)
        if i.ndim != 2 or i.shape[1] != 2 or u.shape != i.shape:
            from mhe_qp.errors import InvalidDataError

            raise InvalidDataError(
                f"run_trust needs i_ab and u_ab_prev of the same shape (n, 2), got {i.shape} "
                f"and {u.shape}"
            )
        n = i.shape[0]
        out = [np.empty(n, dtype=self.dtype) for _ in range(4)]
        st = np.empty(n, dtype=np.int32)
        rp = ctypes.POINTER(self._real)
        th, om, sth, som = (a.ctypes.data_as(rp) for a in out)
        ip = st.ctypes.data_as(ctypes.POINTER(ctypes.c_int))
        self._run_trust(self._state, n, i.ctypes.data_as(rp), u.ctypes.data_as(rp), th, om, ip,
                        sth, som)  # fmt: skip
        th, om, sth, som = (a.astype(float) for a in out)
        return th, om, st, sth, som

    def state_bytes(self) -> bytes:
        """A copy of the raw C state (to check that a call left it untouched)."""
        return bytes(self._state.raw)

    def __repr__(self) -> str:
        m = self.meta
        return (
            f"CEstimator({m['formulation']!r}, horizon={self.horizon}, "
            f"{'float' if self.float32 else 'double'}, library={str(self.library)!r})"
        )


def build_library(
    form: QpFormulation,
    *,
    prefix: str = "mhe",
    float32: bool = False,
    pll: PllConfig | None = None,
    cflags: tuple[str, ...] = DEFAULT_CFLAGS,
    cache: Path | None = None,
    i_max: float | None = None,
    u_max: float | None = None,
    kkt: str | None = None,
) -> tuple[Path, dict]:
    """Generate and compile (or find in the cache) the shared library of ``form``.

    The options are those of :func:`make_c_estimator`.

    Returns
    -------
    library : Path
    meta : dict
        Generation metadata.

    Raises
    ------
    CompileError
        If compilation fails.
    """
    meta = generation_meta(
        form,
        prefix=prefix,
        float32=float32,
        pll=pll,
        i_max=i_max,
        u_max=u_max,
        kkt=kkt,
    )

    def populate(src: Path) -> tuple[str, ...]:
        gen = generate_c(
            form,
            src,
            prefix=prefix,
            float32=float32,
            pll=pll,
            i_max=i_max,
            u_max=u_max,
            kkt=kkt,
        )
        return gen.sources

    return _cached_library(prefix, meta, populate, cflags, cache)


def _cached_library(prefix: str, meta: dict, populate, cflags, cache) -> tuple[Path, dict]:
    """The compiled library of ``meta`` from the cache, generated by ``populate`` if missing."""
    entry = cached_build(
        prefix,
        options_key(meta),
        populate,
        cflags=tuple(cflags),
        library=f"lib{prefix}.so",
        keep=(f"{prefix}_meta.json",),
        cache=Path(cache) if cache is not None else None,
    )
    full = json.loads((entry.path / f"{prefix}_meta.json").read_text())
    return entry.library, full


def build_speed_library(
    model,
    *,
    prefix: str = "mhe",
    float32: bool = False,
    cflags: tuple[str, ...] = DEFAULT_CFLAGS,
    cache: Path | None = None,
    i_max: float | None = None,
    u_max: float | None = None,
    options: SpeedOptions | None = None,
    runtime_weights: bool = False,
) -> tuple[Path, dict]:
    """:func:`build_library` of the speed-state MHE (a built ``formulations.nonlinear`` model).

    ``runtime_weights``: the build whose Q and r are set at run time
    (:meth:`CEstimator.set_weights`): its key leaves them out, so one build serves every weight.

    Returns
    -------
    library : Path
    meta : dict

    Raises
    ------
    CompileError
        If compilation fails.
    """
    from mhe_qp.codegen.speed_mhe import generate_speed_c, speed_generation_meta

    opts = {
        "prefix": prefix,
        "float32": float32,
        "i_max": i_max,
        "u_max": u_max,
        "options": options,
        "runtime_weights": runtime_weights,
    }
    meta = speed_generation_meta(model, **opts)

    def populate(src: Path) -> tuple[str, ...]:
        return generate_speed_c(model, src, **opts).sources

    return _cached_library(prefix, meta, populate, cflags, cache)


def _speed_estimator(form, opts: dict, cache, runtime_weights: bool) -> CEstimator:
    """The C speed-state MHE of ``form`` (``opts``: :func:`build_speed_library`'s keywords).

    With ``runtime_weights`` its weights are set from the model's.
    """
    lib, meta = build_speed_library(
        form,
        cache=Path(cache) if cache is not None else None,
        runtime_weights=runtime_weights,
        **opts,
    )
    est = CEstimator(lib, opts["prefix"], opts["float32"], meta)
    if runtime_weights:
        from mhe_qp.estimators.trust import speed_trust_settings

        gate = (opts["options"] or SpeedOptions()).gate
        est.set_weights(form.q_diag, form.r_var, speed_trust_settings(form, gate).omega_low)
    return est


def make_c_estimator(
    formulation: QpFormulation | Callable[..., QpFormulation],
    horizon: int | None = None,
    motor: MotorParams | None = None,
    ts: float | None = None,
    weights: Mapping[str, float] | None = None,
    discretisation: str | None = None,
    float32: bool = False,
    *,
    pll: PllConfig | None = None,
    prefix: str = "mhe",
    cflags: tuple[str, ...] = DEFAULT_CFLAGS,
    cache: str | Path | None = None,
    i_max: float | None = None,
    u_max: float | None = None,
    kkt: str | None = None,
    speed: SpeedOptions | None = None,
    runtime_weights: bool = False,
) -> CEstimator:
    """Compile (or load from the cache) the C estimator and return it.

    Parameters
    ----------
    formulation : QpFormulation or builder
        A builder (``formulations.get_builder("condensed")``; the core does not import the
        registry) or a built formulation.
    horizon : int, optional
        N (the builder checks it: ≥ 1, or ≥ 0 for the speed-state model); default:
        :class:`~mhe_qp.estimators.mhe.MheEstimator`'s.
    motor : MotorParams, optional
        Estimator model (default: the paper's motor).
    ts : float, optional
        Sample time (s); default: the estimator's.
    weights : mapping, optional
        Builder keyword weights, e.g. ``{"eta_phi": 1e-4}``.
    discretisation : {"euler", "exact"}, optional
        Default: the estimator's.
    float32 : bool
        Single precision.
    pll : PllConfig, optional
        The angle output after the MHE (:class:`mhe_qp.estimators.config.PllConfig`); default: its
        defaults.
    prefix : str
        C prefix.
    cflags : tuple of str
        Compiler flags (must include ``-fPIC``).
    cache : path, optional
        Cache root (default :func:`cache_dir`).
    i_max, u_max : float, optional
        Largest plausible |i_α|, |i_β| (A) and |u_α|, |u_β| (V); beyond them a sample gets
        status −1 like a NaN. Default: :func:`mhe_qp.model.bounds.plausible_limits` of the motor.
    kkt : {"riccati", "banded"}, optional
        Kernel of equality-constrained windows (see :func:`~mhe_qp.codegen.generate_c`);
        default riccati where the QP has the stage structure, else banded.
    speed : SpeedOptions, optional
        The speed-state MHE only (``formulations.nonlinear``, see
        :func:`~mhe_qp.codegen.speed_mhe.generate_speed_c`): gate, ψ_f hold, mirror start and
        its margin, iterations (:class:`~mhe_qp.estimators.speed_mhe.SpeedOptions`; default: none of
        them, the bare real-time iteration). ``weights`` are then the model builder's keywords
        (``q_diag``, ``r_var``, ``p0_diag``, ``flux_state``, ``q_psi``, ``p0_psi``).
    runtime_weights : bool
        The speed-state MHE only: Q and r set at run time from the model's
        (:meth:`CEstimator.set_weights`), so that models differing only in them share one
        compiled library (what ``tune`` needs); the same results as the constants' build.

    Returns
    -------
    CEstimator

    Raises
    ------
    FormulationNotFoundError
        On an unknown formulation name.
    InvalidParameterError
        On weights given with a built formulation, or bad options.
    CompileError
        If the C compiler is missing or fails.
    """
    d = estimator_defaults()
    if is_speed_model(formulation) or isinstance(formulation, QpFormulation):
        if weights or horizon is not None or motor is not None or ts is not None:
            raise InvalidParameterError(
                "horizon, motor, ts and weights apply to a formulation builder; this "
                "formulation is already built"
            )
        form = formulation
    else:
        if callable(formulation):
            builder = formulation
        else:
            raise InvalidParameterError(
                "formulation must be a builder (e.g. formulations.get_builder('condensed')) or "
                f"a built formulation, got {formulation!r}"
            )
        form = builder(  # the builder checks N (0 is the speed-state model's alone)
            d["horizon"] if horizon is None else horizon,
            motor=motor or MotorParams(),
            ts=d["ts"] if ts is None else ts,
            discretisation=d["discretisation"] if discretisation is None else discretisation,
            **dict(weights or {}),
        )
    if is_speed_model(form):
        if pll is not None or kkt is not None:
            raise InvalidParameterError(
                "pll and kkt do not apply to the speed-state MHE (it has no PLL and its own "
                "window solver)"
            )
        opts = {"prefix": prefix, "float32": float32, "cflags": cflags, "i_max": i_max,
                "u_max": u_max, "options": speed}  # fmt: skip
        return _speed_estimator(form, opts, cache, runtime_weights)
    if runtime_weights:
        raise InvalidParameterError("runtime_weights applies to the speed-state MHE only")
    if speed is not None:
        raise InvalidParameterError(
            "speed (gate, ψ_f hold, mirror start, iterations) applies to the speed-state MHE "
            "(formulation 'nonlinear') only"
        )
    lib, meta = build_library(
        form,
        prefix=prefix,
        float32=float32,
        pll=pll,
        cflags=cflags,
        cache=Path(cache) if cache is not None else None,
        i_max=i_max,
        u_max=u_max,
        kkt=kkt,
    )
    return CEstimator(lib, prefix, float32, meta)
