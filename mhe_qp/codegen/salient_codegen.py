"""``mhe-qp codegen`` for a salient motor: the active-flux EKF's package, or a one-line refusal."""

from __future__ import annotations

from pathlib import Path

from mhe_qp.errors import InvalidParameterError
from mhe_qp.estimators.config import DEFAULT_TS, EstimatorConfig

__all__ = ["codegen_salient"]


def codegen_salient(
    cfg: EstimatorConfig,
    out: Path,
    prefix: str,
    overwrite: bool,
    raw: bool,
    command: str,
) -> str:
    """Write the C active-flux EKF of ``cfg`` (a salient ``[motor]``); the line to print.

    Parameters
    ----------
    cfg : EstimatorConfig
        ``kind = "ekf"`` with a salient motor; ``[ekf]`` gives Q
        (:func:`~mhe_qp.estimators.salient_factory.salient_q_diag`), r, P₀, ``mhe.float32`` the
        arithmetic, ``[limits]`` I_MAX and U_MAX, ``ts`` the sample time (s).
    out : Path
        Output directory.
    prefix : str
        C prefix.
    overwrite : bool
        ``--force``.
    raw : bool
        ``--raw`` (refused: there is no QP Function).
    command : str
        The command line, for the header.

    Raises
    ------
    SalientMotorError
        For a formulation or option that holds only for surface motors
        (:func:`~mhe_qp.estimators.salient_factory.check_salient`).
    InvalidParameterError
        For ``--raw``.
    """
    from mhe_qp.codegen.salient_ekf import SalientEkfOptions, generate_salient_c
    from mhe_qp.estimators.salient_factory import check_salient, salient_q_diag

    check_salient(cfg, "c")
    if raw:
        raise InvalidParameterError(
            "--raw applies to the QP formulations (the active-flux EKF has no QP Function)"
        )
    e = cfg.ekf
    q = salient_q_diag(cfg)
    ts = cfg.resolved_ts(DEFAULT_TS)
    i_max, u_max = cfg.resolved_limits()
    gen = generate_salient_c(
        cfg.motor,
        ts,
        out,
        options=SalientEkfOptions(q_diag=q, r_var=e.r_var, p0_diag=e.p0_diag),
        prefix=prefix,
        float32=cfg.mhe.float32,
        overwrite=overwrite,
        command=command,
        i_max=i_max,
        u_max=u_max,
    )
    real = "float" if cfg.mhe.float32 else "double"
    return (
        f"wrote {len(gen.files)} files to {gen.out_dir} (active-flux EKF, salient motor "
        f"L_q/L_d = {cfg.motor.saliency:.3g}, T_s = {ts:g} s, {real}); build with: "
        f"make -C {gen.out_dir}"
    )
