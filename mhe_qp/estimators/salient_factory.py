"""What the factory builds for a salient motor (L_d ≠ L_q), and what it refuses.

Only the active-flux EKF (:class:`~mhe_qp.estimators.ekf_salient.EkfSalient`, Python, and its
generated C, :mod:`mhe_qp.codegen.salient_ekf`) holds for a salient motor. The φ-form MHE
formulations, the speed-state MHE and the inverter-model variants use the surface model
(L_d = L_q): given a salient motor they refuse with one line rather than return a
surface-machine estimate.
"""

from __future__ import annotations

from dataclasses import replace

from mhe_qp.errors import SalientMotorError
from mhe_qp.estimators.config import EstimatorConfig
from mhe_qp.estimators.config_ekf import EkfConfig
from mhe_qp.estimators.ekf_salient import SALIENT_Q_DIAG, EkfSalient
from mhe_qp.estimators.multistart import MultiStart
from mhe_qp.model.motor import MotorParams

__all__ = ["build_salient", "check_salient", "motor_for", "salient_c", "salient_q_diag"]


def check_salient(config: EstimatorConfig, backend: str) -> None:
    """Refuse a configuration that cannot use the salient ``config.motor``.

    Raises
    ------
    SalientMotorError
        Naming the option that holds only for surface motors.
    """
    m = config.motor
    where = f"this motor is salient (L_q/L_d = {m.saliency:.3g})"
    if config.kind != "ekf":
        raise SalientMotorError(
            f"formulation {config.mhe.formulation!r} is for surface motors (L_d = L_q) and "
            f"{where}; use kind = 'ekf' (the active-flux EKF)"
        )
    if backend not in ("python", "c"):
        raise SalientMotorError(
            f"the active-flux EKF has the python and c backends, not {backend!r}, and {where}"
        )
    if config.inverter_model.mode in ("fixed", "estimate"):
        raise SalientMotorError(
            f"inverter_model.mode = {config.inverter_model.mode!r} uses the surface model and "
            f"{where}; set inverter_model.mode = 'off'"
        )
    if config.ekf.gate:
        raise SalientMotorError(
            f"ekf.gate is not implemented in the active-flux EKF and {where}; set ekf.gate = 0"
        )


def build_salient(
    config: EstimatorConfig, backend: str, ts: float, *, inverter_on: bool = False
) -> object:
    """The active-flux EKF for ``config`` (after :func:`check_salient`), from four start angles.

    Parameters
    ----------
    config : EstimatorConfig
        ``kind = "ekf"`` with a salient ``[motor]``; ``[ekf]`` gives Q, R, P₀ (Q
        :data:`~mhe_qp.estimators.ekf_salient.SALIENT_Q_DIAG` unless ``ekf.q_diag`` is given,
        :func:`salient_q_diag`).
    backend : str
        ``"python"`` (a :class:`~mhe_qp.estimators.multistart.MultiStart`) or ``"c"`` (the
        generated C of the same estimator, :func:`mhe_qp.codegen.salient_binding.
        make_salient_c_estimator`, in ``mhe.float32``'s arithmetic).
    ts : float
        Sample time (s).
    inverter_on : bool
        Whether the inverter model is on (``auto`` on a commanded-voltage log): refused.

    Raises
    ------
    SalientMotorError
        As :func:`check_salient`, or with the inverter model on.
    CompileError
        For the C backend without a working C compiler.
    """
    check_salient(config, backend)
    if inverter_on:
        raise SalientMotorError(
            "the inverter model uses the surface motor model and this motor is salient; "
            "set inverter_model.mode = 'off'"
        )
    e = config.ekf
    q = salient_q_diag(config)
    if backend == "c":
        return salient_c(config, ts, q)
    # four starts 90° apart, the most consistent after 50 ms (a single start more than 90° off
    # locks onto the mirror solution)
    i_max, u_max = config.resolved_limits()
    return MultiStart(
        lambda: EkfSalient(
            config.motor, ts, q_diag=q, r_var=e.r_var, p0_diag=e.p0_diag, i_max=i_max, u_max=u_max
        ),
        samples=max(2, round(0.05 / ts)),
        skip=max(1, round(0.01 / ts)),
    )


def salient_c(config: EstimatorConfig, ts: float, q_diag) -> object:
    """The generated C of :func:`build_salient`'s estimator (compiled, cached, loaded).

    Raises
    ------
    CompileError
        Without a working C compiler.
    """
    from mhe_qp.codegen.salient_binding import make_salient_c_estimator
    from mhe_qp.codegen.salient_ekf import SalientEkfOptions

    e = config.ekf
    i_max, u_max = config.resolved_limits()
    options = SalientEkfOptions(q_diag=q_diag, r_var=e.r_var, p0_diag=e.p0_diag)
    return make_salient_c_estimator(
        config.motor,
        ts,
        options=options,
        float32=config.mhe.float32,
        i_max=i_max,
        u_max=u_max,
    )


def motor_for(config: EstimatorConfig, motor: MotorParams) -> MotorParams:
    """The motor ``config`` is run with on a log of ``motor`` in a comparison (the battery).

    ``motor`` itself where ``config`` can use it; for a salient ``motor`` and a configuration
    that holds only for surface motors (:func:`check_salient` refuses it), the surface motor
    of the mean inductance (L_d + L_q)/2: the model such an estimator would be given.
    """
    if not motor.salient:
        return motor
    try:
        check_salient(config.model_copy(update={"motor": motor}), config.backend)
    except SalientMotorError:
        return replace(motor, L=0.5 * (motor.Ld + motor.Lq), L_d=None, L_q=None)
    return motor


def salient_q_diag(config: EstimatorConfig) -> tuple[float, ...]:
    """The active-flux EKF's Q: ``ekf.q_diag`` as given, else :data:`SALIENT_Q_DIAG`.

    The ``[ekf]`` default is the surface EKF's Q. A configuration that went through a file or
    ``--set`` carries every field of the section explicitly, so "not given" is: ``q_diag`` not
    set, or the whole ``[ekf]`` section equal to its default (a section with any other field
    changed keeps its ``q_diag`` as written).
    """
    e = config.ekf
    if "q_diag" not in e.model_fields_set or e == EkfConfig():
        return SALIENT_Q_DIAG
    return tuple(float(v) for v in e.q_diag)
