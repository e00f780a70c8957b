"""The memory model (node states with the actuator memory) against independent oracles: the filter written as its
recursion, finite differences of each node's own map, the dense condensing oracle on the augmented state (generic
and Toeplitz), and a memoryless controller on a network that ignores the memory."""

import numpy as np
import pytest

from gnnmpc_lite.condensing import condense
from gnnmpc_lite.control.memory_state import MemoryStateController, memory_controller, memory_ocp
from gnnmpc_lite.control.offset_free import OffsetFree, OffsetFreeModel
from gnnmpc_lite.control.options import EXACT
from gnnmpc_lite.control.trunk_mpc import trunk_controller
from gnnmpc_lite.control.references import Reference
from gnnmpc_lite.gnn import GNNConfig, GNNDynamics
from gnnmpc_lite.gnn.config import Normalization
from gnnmpc_lite.gnn.graph import Graph, chain
from gnnmpc_lite.gnn.memory import InputMemory, memory_dataset, memory_features
from gnnmpc_lite.io import load_model, save_model
from gnnmpc_lite.ocp import tracking_ocp
from gnnmpc_lite.oracles import dense_condense

from tests.condensing.test_condensing import assert_qp_close

NU = 2
CONFIG = GNNConfig(psi_hidden=(16,), msg_dim=8, phi_hidden=(24, 24))


def memory_model(graph, rate=0.4, seed=1):
    inner = GNNDynamics.init(graph, 2 * NU, 0.01, CONFIG, seed=seed)
    for w in inner.phi.weights:  # away from the identity, so every block is exercised
        w *= 3.0
    inner.params_changed()
    return InputMemory(inner, rate)


def nominal(model, N, seed):
    rng = np.random.default_rng(seed)
    x0 = model.augment(0.05 * rng.standard_normal((model.n_node, 6)), 0.2 * rng.standard_normal(NU))
    return x0, 0.3 * rng.standard_normal((N, NU))


def test_features_follow_the_filter_recursion():
    rng = np.random.default_rng(0)
    us = rng.standard_normal((3, 7, NU))
    feats, z = memory_features(us, 0.3)
    for n in range(3):
        zk = np.zeros(NU)
        for k in range(7):
            np.testing.assert_array_equal(feats[n, k], np.concatenate([us[n, k], us[n, k] - zk]))
            zk = 0.7 * zk + 0.3 * us[n, k]
            np.testing.assert_allclose(z[n, k + 1], zk, rtol=0, atol=1e-15)
    last, _ = memory_features(us[0], 1.0)  # rate 1: the memory is the last input
    np.testing.assert_array_equal(last[1:, NU:], us[0, 1:] - us[0, :-1])


@pytest.mark.parametrize("graph", [chain(1), chain(4), Graph([0, 1, 3, 2], [1, 2, 2, 0], 4)],
                         ids=["single node", "chain 4", "irregular"])
def test_rollout_is_the_networks_rollout_on_the_features_and_step_by_step(graph):
    model = memory_model(graph)
    x0, us = nominal(model, 6, seed=2)
    xs = model.rollout(x0, us)
    feats, z = memory_features(us, model.rate, x0[0, 6:])
    np.testing.assert_array_equal(xs[..., :6], model.inner.rollout(x0[:, :6], feats))
    np.testing.assert_array_equal(xs[:, 0, 6:], z)
    x = x0
    for k in range(6):
        x = model.step(x, us[k])
        np.testing.assert_allclose(x, xs[k + 1], rtol=1e-12, atol=1e-14)


def own_map(model, xa, u, node):
    """Node ``node``'s next state under its own memory copy: the oracle of the per-node map."""
    xp, z = xa[:, :6], xa[node, 6:]
    nxt = model.inner.step(xp, np.concatenate([u, u - z]))[node]
    return np.concatenate([nxt, z + model.rate * (u - z)])


@pytest.mark.parametrize("graph", [chain(3), Graph([0, 1, 3, 2], [1, 2, 2, 0], 4)], ids=["chain 3", "irregular"])
def test_linearization_equals_finite_differences_of_each_nodes_own_map(graph):
    model = memory_model(graph)
    x0, us = nominal(model, 3, seed=3)
    xs = model.rollout(x0, us)
    lin = model.linearize(xs[:-1], us)
    sweep_xs, sweep = model.linearize_rollout(x0, us)
    np.testing.assert_allclose(sweep_xs, xs, rtol=1e-11, atol=1e-14)
    h, k = 1e-6, 1
    xa, u = xs[k], us[k]
    M, nx = xa.shape
    senders, receivers = graph.senders, graph.receivers
    for i in range(M):
        for j in range(M):  # d x^i_{k+1} / d x^j_k, one state entry at a time
            J = np.zeros((nx, nx))
            for a in range(nx):
                if a >= 6 and j != i:
                    continue  # node i reads only its own memory copy
                d = np.zeros_like(xa)
                d[j, a] = h
                J[:, a] = (own_map(model, xa + d, u, i) - own_map(model, xa - d, u, i)) / (2 * h)
            if i == j:
                want = lin.A_self[k, i]
            else:
                edges = np.flatnonzero((receivers == i) & (senders == j))
                want = lin.A_edge[k, edges].sum(axis=0) if edges.size else np.zeros((nx, nx))
            np.testing.assert_allclose(want, J, rtol=1e-5, atol=1e-7)
        Jb = np.stack([(own_map(model, xa, u + h * e, i) - own_map(model, xa, u - h * e, i)) / (2 * h)
                       for e in np.eye(NU)], axis=1)
        np.testing.assert_allclose(lin.B[k, i], Jb, rtol=1e-5, atol=1e-7)
    for name in ("A_self", "A_edge", "B", "c"):
        np.testing.assert_allclose(getattr(sweep, name), getattr(lin, name), rtol=1e-10, atol=1e-13)
    np.testing.assert_array_equal(lin.A_edge[..., 6:], 0.0)  # no memory crosses an edge: locality kept
    # the offsets make the linearization exact at the nominal
    pred = np.einsum("mab,mb->ma", lin.A_self[k], xa) + lin.B[k] @ u + lin.c[k]
    np.add.at(pred, receivers, np.einsum("eab,eb->ea", lin.A_edge[k], xa[senders]))
    np.testing.assert_allclose(pred, xs[k + 1], rtol=1e-10, atol=1e-13)


def augmented_ocp(model, N, seed):
    rng = np.random.default_rng(seed)
    base = tracking_ocp(N, model.n_node, NU, q_pos=rng.uniform(1, 5), q_vel=0.3, r=0.1, u_min=-np.ones(NU),
                        u_max=np.ones(NU)).replace(rate=np.full(NU, 0.2), u_prev=rng.standard_normal(NU))
    ocp = memory_ocp(base, NU)
    return ocp.replace(x_ref=rng.standard_normal(ocp.x_ref.shape) * (np.arange(ocp.nx) < 6))


@pytest.mark.parametrize("graph", [chain(4), Graph([0, 1, 3, 2], [1, 2, 2, 0], 4)], ids=["chain 4", "irregular"])
def test_condensers_equal_the_dense_oracle_on_the_augmented_state(graph):
    model = memory_model(graph)
    x0, us = nominal(model, 5, seed=4)
    ocp = augmented_ocp(model, 5, seed=5)
    xs, lin = model.linearize_rollout(x0, us)
    assert lin.A_self.shape[-1] == 6 + NU and not lin.time_invariant
    assert_qp_close(condense(lin, ocp, x0), dense_condense(lin, ocp, x0))
    frozen = model.linearize_frozen(xs, us)  # the Toeplitz path
    assert frozen.time_invariant
    assert_qp_close(condense(frozen, ocp, x0), dense_condense(frozen.time_varying(), ocp, x0))


def memoryless_twin(rate):
    """A GNN on [u] and the memory model whose network is the same GNN with zero weights on u - z."""
    plain = GNNDynamics.init(chain(3), NU, 0.01, CONFIG, seed=7)
    W0 = plain.phi.weights[0]
    at = 6 + CONFIG.msg_dim + NU
    wide = GNNDynamics.init(chain(3), 2 * NU, 0.01, CONFIG, seed=7)
    wide.psi = plain.psi
    wide.phi.weights = [np.insert(W0, [at] * NU, 0.0, axis=0)] + [w.copy() for w in plain.phi.weights[1:]]
    wide.phi.biases = [b.copy() for b in plain.phi.biases]
    n = plain.norm
    wide.norm = Normalization(n.x_mean, n.x_std, n.e_mean, n.e_std, np.concatenate([n.u_mean, np.zeros(NU)]),
                              np.concatenate([n.u_std, np.ones(NU)]), n.dv_mean, n.dv_std)
    wide.params_changed()
    return plain, InputMemory(wide, rate)


class Plant:
    """The memoryless GNN as a plant: node states out, the controller's inputs in."""

    def __init__(self, model, x0):
        self.model, self.x0, self.dt, self.nu = model, x0, model.dt, NU
        self.u_min, self.u_max = -np.ones(NU), np.ones(NU)

    def reset(self, seed=None):
        self.x = self.x0.copy()
        return self.x

    def step(self, u):
        self.x = self.model.step(self.x, u)
        return self.x


@pytest.mark.parametrize("offset_free", [False, True])
def test_memory_controller_equals_the_memoryless_one_when_the_network_ignores_the_memory(offset_free):
    plain, model = memoryless_twin(rate=0.5)
    x0 = plain.rollout(np.zeros((3, 6)), np.full((30, NU), 0.5))[-1]
    plant = Plant(plain, x0)
    T = 25
    ref_x = np.zeros((T + 30, 3, 6))
    ref_x[:, :, 0] = 0.01 * np.sin(np.arange(T + 30) * 0.2)[:, None]
    ref = Reference(ref_x, plain.dt, np.array([0.0, 0.0, 1.0]))
    options = EXACT.replace(offset_free=OffsetFree(gain=0.3) if offset_free else None)
    twin = trunk_controller(plain, plant, ref, options=options, horizon=8)
    mem = memory_controller(model, plant, ref, options=options, horizon=8)
    assert isinstance(mem, MemoryStateController)
    for ctrl in (twin, mem):
        ctrl.reset()
        ctrl.set_reference(ref)
    x, z = plant.reset(), np.zeros(NU)
    for _ in range(T):
        u_twin, u_mem = twin.step(x), mem.step(x)
        np.testing.assert_allclose(u_mem, u_twin, rtol=0, atol=1e-7)
        z = (1 - model.rate) * z + model.rate * u_mem
        np.testing.assert_allclose(mem.z, z, rtol=0, atol=1e-15)
        x = plant.step(u_mem)
    assert mem.failures == 0 and mem.plan_states().shape == (9, 3, 6)
    mem.reset()
    np.testing.assert_array_equal(mem.z, 0.0)


def test_offset_free_leaves_the_memory_alone():
    model = memory_model(chain(2))
    of = OffsetFreeModel(model, OffsetFree(gain=1.0))
    x0, us = nominal(model, 1, seed=6)
    of.applied(x0, us[0])
    x1 = model.step(x0, us[0]).copy()
    x1[:, :6] += 0.01
    of.observe(x1)
    d = of.disturbance()
    assert d.shape == (2, 6 + NU) and np.any(d[:, :6]) and not np.any(d[:, 6:])
    xs, _ = of.linearize_rollout(x0, us)
    np.testing.assert_allclose(xs[1], model.step(x0, us[0]) + d, rtol=1e-12, atol=1e-14)


def test_file_round_trip_predicts_bit_identically(tmp_path):
    model = memory_model(chain(3), rate=0.25)
    back = load_model(save_model(tmp_path / "m.npz", model))
    assert isinstance(back, InputMemory) and back.rate == 0.25 and back.nu == NU
    x0, us = nominal(model, 5, seed=8)
    np.testing.assert_array_equal(back.rollout(x0, us), model.rollout(x0, us))


def test_memory_dataset_is_the_features_of_each_trajectory():
    from gnnmpc_lite.data import Dataset

    rng = np.random.default_rng(9)
    ds = Dataset(rng.standard_normal((2, 5, 3, 6)), rng.standard_normal((2, 4, NU)), [1, 2], 0.01, {"kind": "x"})
    out = memory_dataset(ds, 1.0)
    assert out.u.shape == (2, 4, 2 * NU) and out.meta["memory_rate"] == 1.0
    np.testing.assert_array_equal(out.u[:, 0, NU:], ds.u[:, 0])  # from the rest input
    np.testing.assert_array_equal(out.u[:, 1:, NU:], ds.u[:, 1:] - ds.u[:, :-1])


def test_bad_input_refused_by_name():
    inner = GNNDynamics.init(chain(2), 3, 0.01, CONFIG)
    with pytest.raises(ValueError, match="even width"):
        InputMemory(inner)
    with pytest.raises(ValueError, match=r"rate.*\(0, 1\]"):
        memory_model(chain(2), rate=0.0)
    model = memory_model(chain(2))
    x = model.augment(np.zeros((2, 6)), np.zeros(NU))
    x[1, 6] = 1.0
    with pytest.raises(ValueError, match="memory copies differ"):
        model.step(x, np.zeros(NU))
    with pytest.raises(ValueError, match="nx = 6"):
        memory_ocp(memory_ocp(tracking_ocp(3, 2, NU), NU), NU)


def test_the_fast_step_runs_a_memory_model_through_the_toeplitz_path():
    """``FAST`` (frozen sensitivities, reused predictions, float32) on the augmented state: every input finite and
    within bounds, and the last step's QP is the dense oracle's for the time-invariant model it condensed."""
    from gnnmpc_lite.control.options import FAST

    model = memory_model(chain(3), rate=0.5)
    x0 = np.zeros((3, 6))
    ref = Reference(np.zeros((60, 3, 6)) + 0.001, model.dt, np.array([0.0, 0.0, 1.0]))
    plant = Plant(model.inner, x0)
    plant.step = lambda u, p=plant: setattr(p, "x", mem_step(model, p, u)) or p.x
    ctrl = memory_controller(model, plant, ref, options=FAST, horizon=8)
    ctrl.reset()
    ctrl.set_reference(ref)
    plant.z, x = np.zeros(NU), plant.reset()
    for _ in range(12):
        u = ctrl.step(x)
        assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= 1.0)
        x = plant.step(u)
    inner = ctrl.inner
    assert ctrl.failures == 0 and inner.last_lin.time_invariant and inner.last_lin.A_self.shape[-1] == 6 + NU
    assert_qp_close(inner.last_qp, dense_condense(inner.last_lin.time_varying(), inner.last_ocp, inner.last_x0),
                    rtol=1e-8)


def mem_step(model, plant, u):
    """The memory model as the plant (its memory kept by the plant)."""
    nxt = model.step(model.augment(plant.x, plant.z), u)
    plant.z = nxt[0, 6:]
    return nxt[:, :6]
