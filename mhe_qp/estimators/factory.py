"""The one factory: an :class:`~.config.EstimatorConfig` in, a running estimator out.

Every command, scenario and study builds its estimators here, so an option added to the
configuration reaches all of them. Backends: ``"python"``
(:class:`~mhe_qp.estimators.mhe.MheEstimator`,
:class:`~mhe_qp.estimators.speed_mhe.SpeedStateMhe` for ``mhe.formulation = "nonlinear"``, or
:class:`~mhe_qp.estimators.ekf.Ekf`) and ``"c"`` (the generated C, compiled and loaded through
:mod:`mhe_qp.codegen.binding`; the QP formulations and the speed-state MHE).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from mhe_qp.errors import EstimatorBackendError, InvalidParameterError
from mhe_qp.estimators.config import DEFAULT_TS, EstimatorConfig, NonlinearConfig, PllConfig
from mhe_qp.estimators.inverter_estimators import InverterCorrected, ekf_with_inverter
from mhe_qp.estimators.inverter_model import InverterModel, InverterModelConfig
from mhe_qp.estimators.mhe import Estimator, MheEstimator
from mhe_qp.estimators.registry import formulation_info
from mhe_qp.estimators.salient_factory import build_salient, check_salient
from mhe_qp.solvers import get_backend

if TYPE_CHECKING:
    from mhe_qp.estimators.speed_mhe import SpeedOptions

#: ``[inverter_model]`` off (the φ-form's inner estimator; the wrapper applies the model).
_OFF = InverterModelConfig(mode="off")

__all__ = [
    "build_estimator",
    "check_c_backend",
    "check_config",
    "describe",
    "nonlinear_model_options",
]


def build_estimator(
    config: EstimatorConfig,
    backend: str | None = None,
    *,
    ts: float | None = None,
    voltage: str | None = None,
    runtime_weights: bool = False,
) -> Estimator:
    """Build the estimator ``config`` describes.

    Parameters
    ----------
    config : EstimatorConfig
        The estimator.
    backend : {"python", "c"}, optional
        Overrides ``config.backend``.
    ts : float, optional
        T_s (s) used when the configuration says ``ts = "auto"`` (the log's, the scenario's);
        default :data:`~mhe_qp.estimators.config.DEFAULT_TS`.
    voltage : {"commanded", "exact", "measured"}, optional
        What the log's voltage is, as the log declares it: ``inverter_model.mode = "auto"``
        turns the inverter model on for a commanded voltage
        (:func:`~mhe_qp.estimators.inverter_model.resolve_mode`).
    runtime_weights : bool
        The speed-state MHE on the C backend: Q and r set at run time, one compiled library
        for every weight (``tune``; :func:`mhe_qp.codegen.binding.make_c_estimator`).

    Returns
    -------
    Estimator
        ``reset(θ0, ω0)`` / ``step(i_k, u_{k−1})``; the C backend also has ``run``.

    Raises
    ------
    InvalidParameterError
        On options that do not apply to the kind or backend (named in the message), or a
        solver that does not accept the formulation's QPs.
    FormulationNotFoundError, SolverNotFoundError
        On unknown names.
    EstimatorBackendError
        If the C backend is not available.
    """
    backend = config.backend if backend is None else backend
    if backend not in ("python", "c"):
        raise InvalidParameterError(f"backend must be python or c, got {backend!r}")
    T = config.resolved_ts(DEFAULT_TS if ts is None else ts)
    i_max, u_max = config.resolved_limits()
    inverter = InverterModel.from_config(config.inverter_model, voltage)
    if config.motor.salient:  # only the active-flux EKF holds for L_d ≠ L_q
        return build_salient(config, backend, T, inverter_on=inverter is not None)
    if config.kind == "ekf":
        return _build_ekf(config, backend, T, i_max, u_max, inverter)

    check_config(config, backend)
    m = config.mhe
    info = formulation_info(m.formulation)
    if info.kind == "nonlinear":
        return _build_speed_state(
            config, info, backend, T, i_max, u_max, inverter, runtime_weights=runtime_weights
        )
    weights = info.resolve_weights(m.weights)
    if inverter is not None:  # the φ-form: a fixed Δu applied to its input
        est = build_estimator(
            config.model_copy(update={"inverter_model": _OFF}), backend, ts=T, voltage=voltage
        )
        return InverterCorrected(est, inverter)
    if backend == "c":
        return _c_of(config, info, T, weights, i_max, u_max, pll=config.pll)
    solver = info.default_solver if m.solver == "auto" else m.solver
    a = config.arrival
    est = MheEstimator(
        info.build,
        solver,
        m.horizon,
        config.motor,
        T,
        weights,
        config.discretisation,
        **config.pll.model_dump(),
        arrival=a.mode,
        q_diag=a.q_diag,
        r_var=a.r_var,
        p0_diag=a.p0_diag,
        i_max=i_max,
        u_max=u_max,
    )
    _check_solver_accepts(est, solver)
    return est


def _build_ekf(
    config: EstimatorConfig,
    backend: str,
    T: float,
    i_max: float,
    u_max: float,
    inverter: InverterModel | None,
) -> Estimator:
    """The EKF of ``[ekf]`` (Python only), with the inverter model if it is on."""
    if backend != "python":
        raise InvalidParameterError("kind = 'ekf' has only the python backend")
    e = config.ekf
    if e.starts > 1:  # copies from spread angles, the most consistent one kept
        from mhe_qp.estimators.multistart import MultiStart

        if inverter is not None:
            raise InvalidParameterError(
                "[ekf] starts > 1 takes the EKF without the inverter model: set "
                "inverter_model.mode = 'off' (or give the reconstructed voltage of a "
                "commissioned inverter file), or ekf.starts = 1"
            )

        one = config.model_copy(update={"ekf": e.model_copy(update={"starts": 1})})
        samples = max(2, round(e.start_choice_s / T))

        def make() -> Estimator:
            return _build_ekf(one, backend, T, i_max, u_max, inverter)

        return MultiStart(make, n=e.starts, samples=samples, skip=samples // 10)
    if inverter is not None:
        return ekf_with_inverter(config, inverter, T, i_max, u_max)
    from mhe_qp.estimators.ekf import Ekf

    return Ekf(
        config.motor,
        T,
        q_diag=e.q_diag,
        r_var=e.r_var,
        p0_diag=e.p0_diag,
        discretisation=config.discretisation,
        gate=e.gate or None,
        gate_max_skips=e.gate_max_skips,
        i_max=i_max,
        u_max=u_max,
    )


def nonlinear_model_options(nl: NonlinearConfig) -> dict:
    """The keyword arguments of a nonlinear formulation's builder from ``[nonlinear]``."""
    keys = ("q_diag", "r_var", "p0_diag", "flux_state", "q_psi", "p0_psi", "load_state",
            "q_load", "p0_load")  # fmt: skip
    return {k: getattr(nl, k) for k in keys}


def _build_speed_state(
    config,
    info,
    backend: str,
    T: float,
    i_max: float,
    u_max: float,
    inverter=None,
    *,
    runtime_weights: bool = False,
):
    """The speed-state MHE of ``[nonlinear]`` (``mhe.formulation`` of kind nonlinear)."""
    from mhe_qp.estimators.speed_mhe import SpeedStateMhe

    m, nl = config.mhe, config.nonlinear
    weights = nonlinear_model_options(nl)
    if inverter is not None:
        weights["inverter"] = inverter
    if backend == "c":
        return _c_of(
            config,
            info,
            T,
            weights,
            i_max,
            u_max,
            speed=speed_options(nl, T),
            runtime_weights=runtime_weights,
        )
    solver = info.default_solver if m.solver == "auto" else m.solver
    return SpeedStateMhe(
        info.build,
        m.horizon,
        config.motor,
        T,
        weights,
        config.discretisation,
        solver=solver,
        i_max=i_max,
        u_max=u_max,
        options=speed_options(nl, T),
        nonlinear=nl,
    )


def mirror_start_samples(nl: NonlinearConfig, ts: float) -> int:
    """``nonlinear.mirror_start_s`` in samples of ``ts`` (0 without the gate, which scores it)."""
    return round(nl.mirror_start_s / ts) if nl.gate > 0 else 0


def speed_options(nl: NonlinearConfig, ts: float) -> SpeedOptions:
    """The speed-state MHE's :class:`~.speed_mhe.SpeedOptions` from ``[nonlinear]``.

    The one translation of the table, for the Python estimator, the C backend,
    ``mhe-qp codegen`` and ``bench-c``: durations in samples of ``ts`` (s), the gate's 0 as
    None, and what does not apply left out (the ψ_f hold without the ψ_f state, the mirror
    start and its margin without the gate).
    """
    from mhe_qp.estimators.speed_mhe import SpeedOptions

    return SpeedOptions(  # it drops the margin where there is no mirror start
        gate=nl.gate or None,
        gate_max_skips=nl.gate_max_skips,
        iterations=nl.iterations,
        psi_hold=psi_hold_samples(nl, ts),
        mirror_start=mirror_start_samples(nl, ts),
        mirror_margin=nl.mirror_margin,
        startup=round(nl.startup_s / ts),
        startup_q_omega=nl.startup_q_omega,
    )


def psi_hold_samples(nl: NonlinearConfig, ts: float) -> int:
    """``nonlinear.psi_hold_s`` in samples of ``ts`` (0 without the ψ_f state)."""
    return round(nl.psi_hold_s / ts) if nl.flux_state else 0


def _check_speed_state(config: EstimatorConfig, name: str) -> None:
    """Refuse the options the speed-state MHE does not have (they would silently do nothing)."""
    if config.mhe.weights:
        raise InvalidParameterError(
            f"formulation {name!r} has no mhe.weights; its options are the "
            "[nonlinear] table (q_diag, r_var, p0_diag, flux_state, …)"
        )
    if config.arrival.mode != "fixed":
        raise InvalidParameterError(
            f"arrival.mode does not apply to formulation {name!r} (its arrival prior is "
            "the filtering EKF, always); leave it 'fixed'"
        )
    _check_no_pll(config, name)


def check_config(config: EstimatorConfig, backend: str | None = None) -> None:
    """Refuse, without building anything, a configuration no backend can build.

    The checks :func:`build_estimator` makes before its (slower) build, and ``mhe-qp config
    show`` before it writes a file: the formulation exists; the speed-state MHE gets no
    ``[pll]``, ``mhe.weights`` or Kalman arrival; a QP formulation's weights are its own;
    ``mhe.float32`` only with the C backend; and :func:`check_c_backend` for the C backend
    (``backend``, default ``config.backend``).

    Raises
    ------
    FormulationNotFoundError, InvalidParameterError
        Naming the option that cannot be built.
    """
    backend = config.backend if backend is None else backend
    if config.motor.salient:
        check_salient(config, backend)
        return
    if config.kind == "mhe":
        info = formulation_info(config.mhe.formulation)
        if info.kind == "nonlinear":
            _check_speed_state(config, info.name)
        else:
            _check_window(config, info.name)
            info.resolve_weights(config.mhe.weights)
            if config.inverter_model.mode == "estimate":
                raise InvalidParameterError(
                    f"inverter_model.mode = 'estimate' needs a model with the V_err state "
                    f"(formulation 'nonlinear' or kind 'ekf'); formulation {info.name!r} takes "
                    "a fixed V_err (mode = 'fixed')"
                )
        if config.mhe.float32 and backend != "c":
            raise InvalidParameterError(
                "mhe.float32 applies to backend c only (the python backend is double)"
            )
    if backend == "c":
        check_c_backend(config)


def _check_window(config: EstimatorConfig, name: str) -> None:
    """N = 0 is the speed-state MHE's alone (its window is then x_k: an EKF step)."""
    if config.mhe.horizon < 1:
        raise InvalidParameterError(
            f"mhe.horizon = {config.mhe.horizon}: formulation {name!r} needs N >= 1 (N = 0 is "
            "the speed-state MHE's EKF step, formulation 'nonlinear')"
        )


def _check_no_pll(config: EstimatorConfig, name: str) -> None:
    """The speed-state MHE has no PLL: a changed ``[pll]`` field would silently do nothing."""
    changed = [k for k, v in config.pll.model_dump().items() if getattr(PllConfig(), k) != v]
    if changed:
        raise InvalidParameterError(
            f"pll.{changed[0]} does not apply to formulation {name!r} (θ and ω are states of "
            "its model, there is no PLL); leave [pll] at its defaults, or set "
            "mhe.formulation = 'condensed' (--formulation condensed) for the φ-form with a PLL"
        )


def _c_of(
    config: EstimatorConfig,
    info,
    T: float,
    weights: dict,
    i_max: float,
    u_max: float,
    **extra: object,
):
    """The C estimator of ``config``'s formulation ``info`` (:func:`_c_estimator`'s arguments)."""
    m = config.mhe
    return _c_estimator(
        info.build,
        m.horizon,
        config.motor,
        T,
        weights,
        config.discretisation,
        m.float32,
        i_max=i_max,
        u_max=u_max,
        **extra,
    )


def _c_estimator(*args, **kwargs):
    """:func:`mhe_qp.codegen.binding.make_c_estimator`, imported when a C backend is asked for."""
    try:
        from mhe_qp.codegen.binding import make_c_estimator
    except ImportError as exc:  # pragma: no cover - a broken installation
        raise EstimatorBackendError(f"the C backend is not available ({exc})") from None
    return make_c_estimator(*args, **kwargs)


def check_c_backend(config: EstimatorConfig) -> None:
    """Refuse, in one line, a configuration the generated C does not implement.

    Used by the C backend of :func:`build_estimator` and by ``mhe-qp codegen``.

    Raises
    ------
    InvalidParameterError
        For the EKF, the Kalman arrival cost, a solver other than the generated one, or a
        speed-state MHE with a state without process noise.
    SalientMotorError
        For a salient motor and an option that holds only for surface motors (the C of a
        salient motor is the active-flux EKF's, :func:`~.salient_factory.check_salient`).
    """
    if config.motor.salient:
        check_salient(config, "c")
        return  # the active-flux EKF's C (mhe_qp.codegen.salient_ekf)
    if config.kind != "mhe":
        raise InvalidParameterError("kind = 'ekf' has only the python backend (no C yet)")
    info = formulation_info(config.mhe.formulation)
    if info.kind == "nonlinear":
        _check_no_pll(config, info.name)
    else:
        _check_window(config, info.name)
    if info.kind not in ("qp", "nonlinear"):
        raise InvalidParameterError(
            f"formulation {info.name!r} has no C code yet; use backend = 'python'"
        )
    if info.kind == "qp" and get_backend(info.default_solver).family != "closed-form":
        # the generated C is a closed form (Cholesky, KKT LDL, Riccati): a formulation that
        # needs an iterative QP solver (inequality constraints) has none
        raise InvalidParameterError(
            f"formulation {info.name!r} has no C code: its QP needs an iterative solver "
            f"({info.default_solver}; the generated C solves unconstrained and "
            "equality-constrained windows); use backend = 'python'"
        )
    if info.kind == "nonlinear":
        nl = config.nonlinear
        q = (
            *nl.q_diag,
            *((nl.q_psi,) if nl.flux_state else ()),
            *((nl.q_load,) if nl.load_state else ()),
        )
        if not all(v > 0 for v in q):
            raise InvalidParameterError(
                "the C speed-state MHE needs process noise on every state (nonlinear.q_diag"
                + (", nonlinear.q_psi" if nl.flux_state else "")
                + (", nonlinear.q_load" if nl.load_state else "")
                + " > 0); use backend = 'python' for a noise-free state"
            )
    if config.arrival.mode != "fixed":
        raise InvalidParameterError(
            "arrival.mode = 'kalman' has no C backend yet; use backend = 'python'"
        )
    python_only = python_only_changes(config)
    if python_only:
        raise InvalidParameterError(
            f"{python_only[0]} applies to backend python only (the generated C has no such "
            "option); leave it at its default, or use backend = 'python'"
        )
    if config.mhe.solver not in ("auto", info.default_solver):
        raise InvalidParameterError(
            "mhe.solver does not apply to backend c (the generated code has its own solver)"
        )


def python_only_changes(config: EstimatorConfig) -> list[str]:
    """The fields marked ``meta(python_only=True)`` that ``config`` sets off their default.

    Dotted (``nonlinear.qp_max_iter``), in the configuration's order; the C backend refuses
    them (:func:`check_c_backend`).
    """
    out = []
    for table, tinfo in type(config).model_fields.items():
        section = getattr(config, table)
        for key, info in getattr(tinfo.annotation, "model_fields", {}).items():
            extra = info.json_schema_extra
            if not (isinstance(extra, dict) and extra.get("backends") == ["python"]):
                continue
            if getattr(section, key) != info.get_default(call_default_factory=True):
                out.append(f"{table}.{key}")
    return out


def describe(config: EstimatorConfig, backend: str | None = None) -> dict:
    """A short JSON-ready description of the estimator (for summaries and results files)."""
    backend = config.backend if backend is None else backend
    inverter = config.inverter_model.model_dump(mode="json")  # as configured ("auto" unresolved)
    if config.kind == "ekf":
        return {"estimator": "ekf", "backend": backend, "inverter_model": inverter}
    m = config.mhe
    info = formulation_info(m.formulation)
    if info.kind == "nonlinear":
        out = {
            "estimator": "mhe",
            "backend": backend,
            "formulation": m.formulation,
            "horizon": m.horizon,
            "solver": info.default_solver if m.solver == "auto" else m.solver,
            **config.nonlinear.model_dump(mode="json"),
            "inverter_model": inverter,
        }
        return out
    out = {
        "estimator": "mhe",
        "backend": backend,
        "formulation": m.formulation,
        "horizon": m.horizon,
        "weights": info.resolve_weights(m.weights),
        "speed_bandwidth_hz": config.pll.speed_bandwidth_hz,
        "angle_output": config.pll.angle_output,
        "arrival": config.arrival.mode,
        "inverter_model": inverter,
    }
    if backend == "python":
        out["solver"] = info.default_solver if m.solver == "auto" else m.solver
    return out


def _check_solver_accepts(est: MheEstimator, solver: str) -> None:
    from mhe_qp.estimators.formulation import Window

    N = est.horizon
    probe = Window(np.zeros((N + 1, 2)), np.zeros((N, 2)), 100.0, np.zeros(4))
    kind = est.formulation.qp(probe).kind
    if kind not in est.backend.accepts:
        raise InvalidParameterError(
            f"solver {solver!r} does not accept the {kind.value} QPs of formulation "
            f"{est.formulation.name!r}"
        )
