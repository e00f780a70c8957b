"""Stability-aware training: the rest-eigenvalue penalty against finite differences and numpy.linalg.eigvals,
and a short training where the penalty is what keeps the model stable at rest."""

import numpy as np
import pytest
import scipy.linalg

from gnnmpc_lite import GNNConfig, GNNDynamics, TrainConfig, chain, fit
from gnnmpc_lite.train import fit_normalization, loss_and_grads, node_weights
from gnnmpc_lite.train.penalty import rest_jacobian, rest_penalty_and_grads

DT = 0.05
SMALL = GNNConfig(psi_hidden=(8,), msg_dim=4, phi_hidden=(10, 10))


def _model(m=3, nu=2, seed=0):
    """A small model with a generic rest linearization (no repeated eigenvalues: its last layer scaled up)."""
    rng = np.random.default_rng(seed)
    model = GNNDynamics.init(chain(m), nu, DT, GNNConfig(psi_hidden=(16,), msg_dim=4, phi_hidden=(16, 16)), seed=seed)
    model.phi.weights[-1] *= 10.0
    model.params_changed()
    x = rng.normal(size=(20, m, 6))
    model.norm = fit_normalization(model, x, rng.normal(size=(20, nu)), x + 0.1 * rng.normal(size=x.shape))
    return model


def _fd_step_jacobian(model, x0, h=1e-6):
    """Central-difference Jacobian of model.step at (x0, 0), an oracle independent of linearize."""
    m = x0.shape[0]
    jac = np.zeros((6 * m, 6 * m))
    u0 = np.zeros(model.nu)
    for k in range(6 * m):
        e = np.zeros(6 * m)
        e[k] = h
        jac[:, k] = (model.step(x0 + e.reshape(m, 6), u0) - model.step(x0 - e.reshape(m, 6), u0)).reshape(-1) / (2 * h)
    return jac


@pytest.mark.parametrize("bound", [0.9, 1.0, 1.2])
def test_penalty_value_and_gradient_match_eigvals_and_finite_differences(bound):
    model = _model()
    rng = np.random.default_rng(1)
    rest = 0.1 * rng.normal(size=(3, 6))
    rest[:, 3:] = 0.0
    penalty, grads, rho = rest_penalty_and_grads(model, rest, bound)
    lam, left, right = scipy.linalg.eig(_fd_step_jacobian(model, rest), left=True, right=True)
    assert min(abs(np.vdot(left[:, j], right[:, j])) for j in range(lam.size)) > 0.05  # simple eigenvalues
    mod = np.abs(lam)
    assert rho == pytest.approx(mod.max(), rel=1e-6)
    assert penalty == pytest.approx(np.sum(np.maximum(mod - bound, 0.0) ** 2), rel=1e-5, abs=1e-12)
    assert (penalty > 0) == (mod.max() > bound)
    params = model.psi.params + model.phi.params

    def shifted(direction, step):
        for p, d in zip(params, direction):
            p += step * d
        model.params_changed()
        val = rest_penalty_and_grads(model, rest, bound, need_grads=False)[0]
        for p, d in zip(params, direction):
            p -= step * d
        model.params_changed()
        return val

    eps = 1e-6
    for _ in range(8):  # directional finite differences along random directions in parameter space
        direction = [rng.normal(size=p.shape) for p in params]
        fd = (shifted(direction, eps) - shifted(direction, -eps)) / (2 * eps)
        analytic = sum(float(np.vdot(g, d)) for g, d in zip(grads, direction))
        assert analytic == pytest.approx(fd, rel=1e-5, abs=1e-9)
    if penalty == 0:
        assert all(not np.any(g) for g in grads)


def _anti_damped(x, u, b_in):
    """A linear plant that is unstable at rest: v' = v - 2 dt p + 0.03 v + B u, p' = p + dt v' per node."""
    p, v = x[..., :3], x[..., 3:]
    v_next = v - 2.0 * DT * p + 0.03 * v + np.einsum("mcn,sn->smc", b_in, u)
    return np.concatenate([p + DT * v_next, v_next], axis=-1)


def test_training_with_the_penalty_is_stable_at_rest_where_without_it_is_not():
    m, nu = 3, 2
    rng = np.random.default_rng(0)
    b_in = 0.05 * rng.normal(size=(m, 3, nu))
    x, u = rng.normal(size=(600, m, 6)), rng.normal(size=(600, nu))
    y = _anti_damped(x, u, b_in)
    rest = np.zeros((m, 6))
    # the oracle: the plant's own radius at rest, from its closed-form step
    jac = np.stack([_anti_damped(e.reshape(1, m, 6), np.zeros((1, nu)), b_in).reshape(-1)
                    for e in np.eye(6 * m)], axis=1)
    assert np.abs(np.linalg.eigvals(jac)).max() > 1.01
    radii, losses = {}, {}
    for mu in (0.0, 1000.0):
        model = GNNDynamics.init(chain(m), nu, DT, GNNConfig(psi_hidden=(16,), msg_dim=8, phi_hidden=(32, 32)), seed=1)
        cfg = TrainConfig(epochs=25, batch_size=64, lr=3e-3, stability_weight=mu, stability_bound=1.0)
        hist = fit(model, x, u, y, config=cfg, rest=rest, log=None)
        radii[mu] = np.abs(np.linalg.eigvals(rest_jacobian(model, rest))).max()
        losses[mu] = hist
    assert radii[0.0] > 1.01  # fitted to the data alone, the model is as unstable as the plant
    assert radii[1000.0] <= 1.0 + 1e-3  # the penalty holds it at the bound
    assert losses[1000.0].val_loss[-1] < losses[1000.0].initial_val_loss  # and it still fits the data


def test_fit_requires_rest_with_the_penalty_and_config_checks():
    model = _model()
    x = np.zeros((10, 3, 6))
    with pytest.raises(ValueError, match="rest"):
        fit(model, x, np.zeros((10, 2)), x, config=TrainConfig(epochs=1, stability_weight=1.0), log=None)
    for bad in (dict(stability_weight=-1.0), dict(stability_weight=np.nan), dict(stability_bound=0.0),
                dict(time_budget=0.0), dict(time_budget=np.inf)):
        with pytest.raises(ValueError):
            TrainConfig(**bad)
    with pytest.raises(ValueError, match="bound"):
        rest_penalty_and_grads(model, np.zeros((3, 6)), -1.0)


def test_time_budget_stops_early_and_keeps_the_best_epoch():
    model = _model()
    rng = np.random.default_rng(3)
    x, u = rng.normal(size=(400, 3, 6)), rng.normal(size=(400, 2))
    y = x + 0.01 * rng.normal(size=x.shape)
    lines = []
    # no early stop: on a fast core the patience would end the run (about 50 epochs) before the budget does
    config = TrainConfig(epochs=10_000, batch_size=16, time_budget=0.5, stop_patience=10_000)
    hist = fit(model, x, u, y, config=config, log=lines.append)
    assert 1 <= len(hist.epoch) < 10_000 and "time budget" in hist.stopped
    assert any("ETA" in line for line in lines)
    # the model holds the best epoch's parameters: its validation loss (the split of fit, seed 0) is the minimum
    n_val = 40  # round(0.1 * 400)
    order = np.random.default_rng(0).permutation(400)
    vi, ti = order[:n_val], order[n_val:]
    w = node_weights(x[ti], y[ti])
    assert loss_and_grads(model, x[vi], u[vi], y[vi], w, need_grads=False)[0] == pytest.approx(min(hist.val_loss + [hist.initial_val_loss]),
                                                                                              rel=1e-9)


def test_penalty_on_a_disjoint_union_equals_the_whole_matrix_and_finite_differences():
    # the penalty works per connected component; on a union of chains of different lengths (no repeated blocks) its
    # value and spectral radius equal the dense eigenvalues of the whole rest Jacobian, its gradient the central
    # difference of the value
    from gnnmpc_lite.gnn.graph import Graph

    sizes = (2, 3, 4)
    s, r, off = [], [], 0
    for m in sizes:
        g = chain(m)
        s.append(g.senders + off), r.append(g.receivers + off)
        off += m
    base = _model(m=3, seed=1)
    model = base.on_graph(Graph(np.concatenate(s), np.concatenate(r), off))
    rest = 0.05 * np.random.default_rng(3).normal(size=(off, 6))
    mod = np.abs(np.linalg.eigvals(rest_jacobian(model, rest)))
    bound = float(np.sort(mod)[-4])  # a few eigenvalues outside
    value, grads, rho = rest_penalty_and_grads(model, rest, bound)
    assert value == pytest.approx(float(np.sum(np.maximum(mod - bound, 0) ** 2)), rel=1e-9) and value > 0
    assert rho == pytest.approx(mod.max(), rel=1e-12)
    params = model.psi.params + model.phi.params
    k, idx = 0, None
    for k, g in enumerate(grads):
        if np.abs(g).max() > 0:
            idx = np.unravel_index(np.argmax(np.abs(g)), g.shape)
            break
    assert idx is not None
    p, h = params[k], 1e-6
    old = p[idx]
    p[idx] = old + h
    model.params_changed()
    up = rest_penalty_and_grads(model, rest, bound, need_grads=False)[0]
    p[idx] = old - h
    model.params_changed()
    down = rest_penalty_and_grads(model, rest, bound, need_grads=False)[0]
    p[idx] = old
    model.params_changed()
    assert grads[k][idx] == pytest.approx((up - down) / (2 * h), rel=1e-4)
