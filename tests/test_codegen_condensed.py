"""The condensed window's QP by the block recursion (mhe_qp.codegen.condensed)."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from mhe_qp.formulations import get_builder

from mhe_qp.codegen import condensed as cw
from mhe_qp.codegen import generator
from mhe_qp.codegen.generator import _build_model


def _window_qp(form):
    """P (dense) and q of the generated window Function on a random window (x_k checked)."""
    N = form.horizon
    model = _build_model(form, "b", None, False)
    rng = np.random.default_rng(5)
    y = rng.normal(size=(2, N + 1)) * 2.0
    u = rng.normal(size=(2, N + 1)) * 40.0
    xf = rng.normal(size=4) * [2.0, 2.0, 15.0, 15.0]
    pe = rng.normal(size=4) * 0.1
    omega = 523.0
    out = dict(zip(model.out_names, model.window(y, u, omega, xf, pe), strict=True))
    P = np.asarray(out["P"], dtype=float).ravel()  # the lower triangle's nonzeros
    Pd = np.zeros((4, 4))
    for k, (r, c) in enumerate(model.solve["p_entries"]):
        Pd[r, c] = Pd[c, r] = P[k]
    w = np.asarray(form.weights.to_vector(), dtype=float)
    prior = np.asarray(out["prior"], dtype=float).ravel()
    Pf, qf, *_ = form.qp_function(y, u[:, 1:], omega, prior, w)
    # x_k = M z + v as the C writes it (model.last_rows) against the formulation's x_last
    z = rng.normal(size=4) * [2.0, 2.0, 15.0, 15.0]
    env = {k: np.asarray(out[k], dtype=float).ravel() for k in ("M_last", "v_last")} | {"z": z}
    x_c = np.array([eval(" + ".join(r).replace("s->", "") or "0", env) for r in model.last_rows])
    _, x_ref = form.state_function(z, y, u[:, 1:], omega, prior, w)
    assert np.allclose(x_c, np.asarray(x_ref).ravel(), rtol=1e-12, atol=1e-12)
    return model, Pd, np.asarray(out["q"]).ravel(), np.asarray(ca.DM(Pf)), np.asarray(qf).ravel()


@pytest.mark.parametrize("name", ["condensed", "condensed-kf"])
@pytest.mark.parametrize("N", [1, 2, 10])
def test_generated_window_equals_the_formulations_qp(name, N, monkeypatch):
    form = get_builder(name)(N)
    model, P, q, P_ref, q_ref = _window_qp(form)
    assert np.allclose(P, P_ref, rtol=1e-12, atol=1e-12 * np.abs(P_ref).max())
    assert np.allclose(q, q_ref, rtol=1e-12, atol=1e-12 * np.abs(q_ref).max())
    # the recursion is the one in use: fewer operations than CasADi's derivatives of the rollout
    Y, U = ca.SX.sym("y", 2, N + 1), ca.SX.sym("u", 2, N + 1)
    om, xp = ca.SX.sym("om"), ca.SX.sym("xp", 4)
    w = ca.DM(np.asarray(form.weights.to_vector(), dtype=float))
    assert cw.structured_window(form, Y, U, om, xp, w) is not None
    monkeypatch.setattr(generator, "structured_window", lambda *a: None)
    ad = _build_model(form, "b", None, False).window.n_instructions()
    assert model.window.n_instructions() < ad


def test_not_for_constrained_or_non_complex_models(monkeypatch):
    N = 2
    Y, U = ca.SX.sym("y", 2, N + 1), ca.SX.sym("u", 2, N + 1)
    om, xp = ca.SX.sym("om"), ca.SX.sym("xp", 4)
    fs = get_builder("fullspace")(N)
    assert cw.structured_window(fs, Y, U, om, xp, ca.DM([1.0, 1e-4])) is None
    form = get_builder("condensed")(N)
    w = ca.DM(np.asarray(form.weights.to_vector(), dtype=float))
    real = cw.discretise_sx

    def salient(*args, **kwargs):  # G no longer a rotation-scaling: the recursion must not apply
        A, B = real(*args, **kwargs)
        A = ca.SX(A)
        A[0, 2] = 1.01 * A[0, 2]
        return A, B

    monkeypatch.setattr(cw, "discretise_sx", salient)
    assert cw.structured_window(form, Y, U, om, xp, w) is None


def test_the_check_refuses_a_wrong_result():
    N = 2
    form = get_builder("condensed")(N)
    Y, U = ca.SX.sym("y", 2, N + 1), ca.SX.sym("u", 2, N + 1)
    om, xp = ca.SX.sym("om"), ca.SX.sym("xp", 4)
    w = ca.DM(np.asarray(form.weights.to_vector(), dtype=float))
    P, q, x_last, z = cw.structured_window(form, Y, U, om, xp, w)
    assert cw._agrees(form, (Y, U, om, xp), (P, q, x_last, z), w)
    wrong = P + ca.DM(np.diag([0, 0, 1e-8, 0])) * P[2, 2]
    assert not cw._agrees(form, (Y, U, om, xp), (wrong, q, x_last, z), w)
    assert not cw._agrees(form, (Y, U, om, xp), (P, q, x_last + 1e-6 * z[3], z), w)
