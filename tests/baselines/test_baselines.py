"""Baselines of Table I against independent oracles: known linear systems, finite differences, round trips."""

import warnings

import numpy as np
import pytest
from scipy.linalg import subspace_angles

from gnnmpc_lite.baselines.koopman import KoopmanModel, fit_edmd, fit_koopman
from gnnmpc_lite.baselines.mlp_model import MLPDynamics
from gnnmpc_lite.baselines.poly import monomials, poly_features, poly_jacobian
from gnnmpc_lite.baselines.ssm import SSMModel, fit_ssm
from gnnmpc_lite.baselines.files import load_baseline, save_baseline
from gnnmpc_lite.registry import load_any
from gnnmpc_lite.io import load_model, model_kind


def _simulate(A, B, n_traj, T, rng, x0=None, u_scale=1.0):
    n, nu = B.shape
    X = np.zeros((n_traj, T + 1, n))
    U = u_scale * rng.normal(size=(n_traj, T, nu))
    if x0 is not None:
        X[:, 0] = x0
    for k in range(T):
        X[:, k + 1] = X[:, k] @ A.T + U[:, k] @ B.T
    return X, U


def _as_nodes(X):
    """Linear-system states (n, T+1, 6) as two-node trunk-format data: node positions = the state, v = 0."""
    out = np.zeros(X.shape[:2] + (2, 6))
    out[..., :, :3] = X.reshape(X.shape[:2] + (2, 3))
    return out


def _slow_fast_system(rng, angle_deg=30.0):
    """6-state system: slow modes 0.98, 0.95 on span(T[:, :2]), fast 0.3..0.05, slow plane at ``angle_deg`` to the fast."""
    Q = np.linalg.qr(rng.normal(size=(6, 6)))[0]
    slow = Q[:, :2]
    a = np.deg2rad(angle_deg)
    fast = np.cos(a) * slow @ rng.normal(size=(2, 4)) / 2 + np.sin(a) * Q[:, 2:]
    T = np.concatenate([slow, fast], axis=1)
    A = T @ np.diag([0.98, 0.95, 0.3, 0.2, 0.1, 0.05]) @ np.linalg.inv(T)
    return A, T


# ------------------------------------------------------------------ Koopman
def test_koopman_identity_observables_recover_linear_system():
    rng = np.random.default_rng(0)
    A = 0.9 * np.linalg.qr(rng.normal(size=(4, 4)))[0]
    B = rng.normal(size=(4, 2))
    X, U = _simulate(A, B, 5, 60, rng, x0=rng.normal(size=(5, 4)))
    s, s1, u = X[:, :-1].reshape(-1, 4), X[:, 1:].reshape(-1, 4), U.reshape(-1, 2)
    A_fit, B_fit, _, _ = fit_edmd(s, u, s1, monomials(4, 1), ridge=0.0, normalize=False)
    np.testing.assert_allclose(A_fit[1:, 1:], A, atol=1e-8)
    np.testing.assert_allclose(B_fit[1:], B, atol=1e-8)
    np.testing.assert_allclose(A_fit[1:, 0], 0.0, atol=1e-8)  # no spurious affine term
    assert A_fit[0, 0] == 1.0 and not A_fit[0, 1:].any() and not B_fit[0].any()


def test_koopman_polynomial_observables_exact_on_system_linear_in_them():
    # x1+ = l x1, x2+ = m x2 + k x1^2 + b u: linear in (x1, x2, x1^2) (Brunton et al.'s example with an input)
    lam, mu, kap, b = 0.9, 0.5, 0.7, 0.3
    rng = np.random.default_rng(1)
    n, T = 4, 40
    X, U = np.zeros((n, T + 1, 2)), rng.normal(size=(n, T, 1))
    X[:, 0] = rng.normal(size=(n, 2))
    for k in range(T):
        X[:, k + 1, 0] = lam * X[:, k, 0]
        X[:, k + 1, 1] = mu * X[:, k, 1] + kap * X[:, k, 0] ** 2 + b * U[:, k, 0]
    exps = np.array([[1, 0], [0, 1], [2, 0]])
    A, B, _, _ = fit_edmd(X[:, :-1].reshape(-1, 2), U.reshape(-1, 1), X[:, 1:].reshape(-1, 2), exps, 0.0, False)
    want = np.array([[lam, 0, 0], [0, mu, kap], [0, 0, lam**2]])
    np.testing.assert_allclose(A[1:, 1:], want, atol=1e-8)
    np.testing.assert_allclose(B[1:, 0], [0, b, 0], atol=1e-8)
    z = np.concatenate([[1.0], poly_features(X[0, 0], exps)])  # 40-step prediction, never re-lifted
    for k in range(T):
        z = A @ z + B @ U[0, k]
    np.testing.assert_allclose(z[1:3], X[0, T], atol=1e-8)


def test_koopman_tip_readout_and_lifted_reference():
    rng = np.random.default_rng(2)
    x = rng.normal(scale=0.01, size=(3, 30, 4, 6))
    u = rng.normal(size=(3, 29, 6))
    for outputs in ("tip", "positions"):
        m = fit_koopman(x, u, 0.01, outputs=outputs, delays=1, degree=2, ridge=1e-6)
        z = m.encode(x[0, 5], history=x[0, 4:5])
        np.testing.assert_allclose(m.output(z), x[0, 5, -1, :3], atol=1e-15)
        y = rng.normal(size=(7, 3))
        np.testing.assert_allclose(m.lifted_reference(y) @ m.C.T, y, atol=1e-14)


# ------------------------------------------------------------------ SSM
def test_ssm_recovers_known_slow_subspace_and_its_dynamics():
    rng = np.random.default_rng(3)
    A, T = _slow_fast_system(rng)
    B = T[:, :2] @ rng.normal(size=(2, 2))  # inputs keep the state on the slow subspace (the SSM of a linear system)
    X, U = _simulate(A, B, 6, 120, rng)
    model = fit_ssm(_as_nodes(X), U, 0.01, outputs="positions", delays=0, dim=2, dec_degree=1, dyn_degree=1,
                    ridge=0.0, projection="orthogonal")
    assert np.max(subspace_angles(model.W, T[:, :2])) < 1e-6
    Xt, Ut = _simulate(A, B, 1, 80, rng)
    pred = model.rollout(model.encode(_as_nodes(Xt)[0, 0]), Ut[0])
    np.testing.assert_allclose(model.decode(pred[:, 0]), Xt[0], atol=1e-8)


def _multistep_error(model, X, U):
    xn = _as_nodes(X)
    err = [model.decode(model.rollout(model.encode(xn[w, 0]), U[w])[:, 0]) - X[w] for w in range(X.shape[0])]
    return float(np.sqrt(np.mean(np.square(err))))


def test_ssm_optimal_projection_at_least_as_good_as_orthogonal_on_oblique_system():
    # Trajectories start off the slow subspace (which is at 25 degrees to the fast one) and decay onto it: the
    # orthogonal projection reads the fast part of an initial state as slow, the oblique one projects it out.
    rng = np.random.default_rng(4)
    A, T = _slow_fast_system(rng, angle_deg=25.0)
    B = T[:, :2] @ rng.normal(size=(2, 2))
    x0 = rng.normal(size=(8, 6))
    x0[0] = 0.0  # the first trajectory starts at rest: fit_ssm takes the rest point from x[0, 0]
    X, U = _simulate(A, B, 8, 150, rng, x0=x0)
    kw = dict(outputs="positions", delays=0, dim=2, dec_degree=1, dyn_degree=1, ridge=1e-10)
    orth = fit_ssm(_as_nodes(X), U, 0.01, projection="orthogonal", **kw)
    opt = fit_ssm(_as_nodes(X), U, 0.01, projection="optimal", refine=3, **kw)
    Xt, Ut = _simulate(A, B, 6, 60, rng, x0=rng.normal(size=(6, 6)), u_scale=0.0)
    e_orth, e_opt = _multistep_error(orth, Xt, Ut), _multistep_error(opt, Xt, Ut)
    assert e_opt <= e_orth, (e_opt, e_orth)
    assert e_opt < 0.5 * e_orth  # measured: 0.16 vs 0.47


# ------------------------------------------------------------------ linearize vs central finite differences
def _random_ssm(rng, r=3, n_s=9, nu=2):
    dec, dyn = monomials(r, 3, 2), monomials(r, 3, 1)
    return SSMModel(W=rng.normal(size=(n_s, r)), s_rest=rng.normal(size=n_s), scale=0.5,
                    D=rng.normal(scale=0.3, size=(r + dec.shape[0], n_s)), dec_exp=dec, dyn_exp=dyn,
                    R=rng.normal(scale=0.3, size=(1 + dyn.shape[0], r)), Bu=rng.normal(size=(nu, r)), dt=0.01,
                    n_node=1, outputs="tip", delays=2)


def _random_koopman(rng, n_node=2, nu=2):
    x = rng.normal(scale=0.01, size=(2, 20, n_node, 6))
    return fit_koopman(x, rng.normal(size=(2, 19, nu)), 0.01, outputs="positions", delays=1, degree=2)


def _fd_check(model, zs, us, eps=1e-6):
    lin = model.linearize(zs, us)
    M, nx = zs.shape[1:]
    for k in range(zs.shape[0]):
        f = lambda z, u: model.rollout(z, u[None])[1]  # noqa: E731
        J = np.empty((M * nx, M * nx))
        for a in range(M * nx):
            d = np.zeros(M * nx)
            d[a] = eps
            J[:, a] = ((f(zs[k] + d.reshape(M, nx), us[k]) - f(zs[k] - d.reshape(M, nx), us[k])) / (2 * eps)).ravel()
        Ju = np.empty((M * nx, us.shape[1]))
        for a in range(us.shape[1]):
            d = np.zeros(us.shape[1])
            d[a] = eps
            Ju[:, a] = ((f(zs[k], us[k] + d) - f(zs[k], us[k] - d)) / (2 * eps)).ravel()
        scale = max(1.0, np.abs(J).max())
        np.testing.assert_allclose(lin.sparse_A(k).toarray(), J, atol=1e-6 * scale)
        np.testing.assert_allclose(lin.sparse_B(k).toarray(), Ju, atol=1e-6 * scale)
        np.testing.assert_allclose(lin.step(k, zs[k], us[k]), f(zs[k], us[k]), atol=1e-12 * scale)  # exact at nominal


def test_linearize_matches_central_differences_for_every_baseline():
    rng = np.random.default_rng(5)
    mlp = MLPDynamics.init(3, 2, 0.01, hidden=(16, 16), seed=1)
    _fd_check(mlp, rng.normal(size=(3, 3, 6)), rng.normal(size=(3, 2)))
    ssm = _random_ssm(rng)
    _fd_check(ssm, rng.normal(scale=0.5, size=(3, 1, ssm.nx)), rng.normal(size=(3, 2)))
    kp = _random_koopman(rng)
    _fd_check(kp, kp.lift(rng.normal(scale=0.01, size=(3, 1, 12))), rng.normal(size=(3, 2)))


def test_poly_jacobian_and_ssm_output_jacobian_match_central_differences():
    rng = np.random.default_rng(6)
    exps = monomials(3, 3)
    s, eps = rng.normal(size=(4, 3)), 1e-6
    J = poly_jacobian(s, exps)
    for j in range(3):
        d = np.zeros(3)
        d[j] = eps
        np.testing.assert_allclose(J[..., j], (poly_features(s + d, exps) - poly_features(s - d, exps)) / (2 * eps),
                                   atol=1e-8)
    ssm = _random_ssm(rng)
    z = rng.normal(scale=0.5, size=(1, ssm.nx))
    Jo = ssm.output_jacobian(z)
    for j in range(ssm.nx):
        d = np.zeros((1, ssm.nx))
        d[0, j] = eps
        np.testing.assert_allclose(Jo[:, j], (ssm.output(z + d) - ssm.output(z - d)) / (2 * eps), atol=1e-7)


# ------------------------------------------------------------------ files and input checks
@pytest.fixture
def baselines():
    rng = np.random.default_rng(7)
    x = rng.normal(scale=0.01, size=(3, 40, 4, 6))
    x[:, 0] = x[0, 0]
    u = rng.normal(size=(3, 39, 6))
    return {"mlp": MLPDynamics.init(4, 6, 0.01, hidden=(8,), seed=0),
            "koopman": fit_koopman(x, u, 0.01, delays=1, degree=2),
            "ssm": fit_ssm(x, u, 0.01, delays=2, dim=3, dec_degree=2, dyn_degree=2)}


def test_save_load_bit_identical_and_kinds_refused_by_name(baselines, tmp_path):
    rng = np.random.default_rng(8)
    x0, us = rng.normal(scale=0.01, size=(4, 6)), rng.normal(size=(15, 6))
    for kind, model in baselines.items():
        path = save_baseline(tmp_path / f"{kind}.npz", model)
        back = load_baseline(path, kind)
        assert model_kind(path) == kind and type(load_any(path)) is type(model)
        view = (lambda m: m) if kind == "mlp" else (lambda m: m.plant_view())
        np.testing.assert_array_equal(view(back).rollout(x0, us), view(model).rollout(x0, us))
        other = next(k for k in baselines if k != kind)
        with pytest.raises(ValueError, match=f"gnnmpc-lite/{other}-model"):
            load_baseline(path, other)
        with pytest.raises(ValueError, match="'gnnmpc-lite/model'"):
            load_model(path)


def test_nan_and_wrong_shapes_refused_by_name(baselines):
    for kind, model in baselines.items():
        nx = 6 if kind == "mlp" else model.nx
        M = 4 if kind == "mlp" else 1
        good = np.zeros((M, nx))
        with pytest.raises(ValueError, match="x0|z0"):
            model.rollout(np.full((M, nx), np.nan), np.zeros((3, 6)))
        with pytest.raises(ValueError, match="x0|z0"):
            model.rollout(np.zeros((M, nx + 1)), np.zeros((3, 6)))
        with pytest.raises(ValueError, match="`us`"):
            model.rollout(good, np.zeros((3, 5)))
        with pytest.raises(ValueError, match="`us`"):
            model.rollout(good, np.full((3, 6), np.inf))
        with pytest.raises(ValueError, match="xs|zs"):
            model.linearize(np.zeros((2, M, nx + 1)), np.zeros((2, 6)))
        if kind != "mlp":
            with pytest.raises(ValueError, match="`x`"):
                model.encode(np.full((4, 6), np.nan))
            with pytest.raises(ValueError, match="`history`"):
                model.encode(np.zeros((4, 6)), history=np.zeros((model.delays + 1, 4, 6)))
    with pytest.raises(ValueError, match="outputs"):
        KoopmanModel(np.eye(2), np.zeros((2, 1)), np.ones((1, 3)), np.zeros(3), np.ones(3), np.zeros((3, 2)), 0.01, 1,
                     outputs="velocity")


def test_multistep_loss_gradient_matches_central_differences():
    from gnnmpc_lite.baselines.ssm_projection import multistep_loss

    rng = np.random.default_rng(9)
    m = _random_ssm(rng)
    parts = (m.D, m.dec_exp, m.dyn_exp, 0.5 * m.R, m.Bu)
    S, U = rng.normal(scale=0.3, size=(5, 4, 9)), rng.normal(scale=0.3, size=(5, 3, 2))
    W = rng.normal(scale=0.3, size=(9, 3))
    loss, G = multistep_loss(W, parts, S, U, grad=True)
    assert np.isfinite(loss)
    eps = 1e-6
    for idx in [(0, 0), (4, 1), (8, 2), (3, 0)]:
        d = np.zeros_like(W)
        d[idx] = eps
        fd = (multistep_loss(W + d, parts, S, U) - multistep_loss(W - d, parts, S, U)) / (2 * eps)
        assert abs(fd - G[idx]) <= 1e-6 * max(1.0, abs(fd)), (idx, fd, G[idx])


def test_fit_arguments_refused_by_name():
    rng = np.random.default_rng(10)
    x, u = rng.normal(scale=0.01, size=(2, 20, 4, 6)), rng.normal(size=(2, 19, 6))
    with pytest.raises(ValueError, match="delays"):
        fit_koopman(x, u, 0.01, delays=-1)
    with pytest.raises(ValueError, match="ridge"):
        fit_koopman(x, u, 0.01, ridge=-1.0)
    with pytest.raises(ValueError, match="dim"):
        fit_ssm(x, u, 0.01, delays=1, dim=7)
    with pytest.raises(ValueError, match="projection"):
        fit_ssm(x, u, 0.01, delays=1, dim=2, projection="skew")
    with pytest.raises(ValueError, match="`x`"):
        fit_ssm(np.full_like(x, np.nan), u, 0.01)


# ------------------------------------------------------------------ a diverging SSM rollout is stopped, not overflowed
def _squaring_ssm(nu=1):
    """eta_{k+1} = eta_k^2 (one reduced coordinate): from eta_0 = 2, eta_k = 2^(2^k), past DIVERGED at k = 4."""
    dyn = np.array([[1], [2]])
    return SSMModel(W=np.ones((3, 1)), s_rest=np.zeros(3), scale=1.0, D=np.ones((2, 3)), dec_exp=np.array([[2]]),
                    dyn_exp=dyn, R=np.array([[0.0], [0.0], [1.0]]), Bu=np.zeros((nu, 1)), dt=0.01, n_node=1,
                    outputs="tip", delays=0)


def test_a_diverging_ssm_rollout_is_nan_from_the_first_stage_past_the_bound_and_raises_no_warning():
    from gnnmpc_lite.baselines.ssm import DIVERGED

    model = _squaring_ssm()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # before the bound, stage 9 was 2^512: overflow in power
        z = model.rollout(np.array([[2.0]]), np.zeros((12, 1)))[:, 0, 0]
        far = model.rollout(np.array([[2 * DIVERGED]]), np.zeros((3, 1)))[:, 0, 0]
    assert z[:4].tolist() == [2.0, 4.0, 16.0, 256.0]  # 2^(2^k), all within DIVERGED = 1e3
    assert 2.0 ** 16 > DIVERGED and np.all(np.isnan(z[4:]))
    assert far[0] == 2 * DIVERGED and np.all(np.isnan(far[1:]))  # a start outside: nothing predicted


def test_a_controller_on_a_diverging_ssm_sends_a_finite_input_and_reports_non_finite_data():
    from gnnmpc_lite.control.controller import SQPRTIController
    from gnnmpc_lite.ocp import OCP
    from gnnmpc_lite.qp.status import QPStatus

    model = _squaring_ssm()
    N = 12
    ocp = OCP(horizon=N, Q=np.ones((N + 1, 1, 1, 1)), R=np.eye(1), u_min=np.array([-1.0]), u_max=np.array([1.0]))
    ctrl = SQPRTIController(model, ocp)
    ctrl.set_reference(np.zeros((N + 1, 1, 1)))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        u0 = ctrl.step(np.array([[0.5]]))  # 0.5^(2^k) -> 0: a plan
        assert ctrl.last_status == QPStatus.SOLVED
        u1 = ctrl.step(np.array([[2.0]]))  # the rollout leaves the bound at stage 4
    assert ctrl.last_status == QPStatus.NON_FINITE_DATA
    assert np.all(np.isfinite([u0, u1])) and -1.0 <= u1[0] <= 1.0
