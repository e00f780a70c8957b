"""Offset-free tracking against oracles: the Riccati fixed point, the exact geometric convergence of the estimate on
a plant that is the model plus a constant force, the dense condensing oracle with the disturbance written out by
hand, and zero steady-state error in closed loop (a known linear system, then the MuJoCo trunk with a tip force)."""

import numpy as np
import pytest

from gnnmpc_lite import GNNDynamics, chain
from gnnmpc_lite.condensing import condense
from gnnmpc_lite.gnn.linear import LinearGraphDynamics
from gnnmpc_lite.control.controller import SQPRTIController
from gnnmpc_lite.control.options import RTIOptions
from gnnmpc_lite.ocp import tracking_ocp
from gnnmpc_lite.control.offset_free import OffsetFree, OffsetFreeModel, kalman_gain, with_offset
from gnnmpc_lite.oracles.dense import dense_condense
from gnnmpc_lite.qp import QPSettings, QPSolver


class MassChain:
    """Two damped point masses on springs, x = [p, v] per node, semi-implicit Euler (the GNN's integrator):
    v+ = v + dt (-k p - c v + B u), p+ = p + dt v+. Node 1 is driven by all three inputs, node 0 by none."""

    def __init__(self, dt=0.02, k=4.0, c=3.0):
        self.graph, self.nu, self.dt = chain(2), 3, dt
        Av = np.hstack([-dt * k * np.eye(3), (1 - dt * c) * np.eye(3)])  # v+ rows
        A = np.vstack([np.hstack([np.eye(3), np.zeros((3, 3))]) + dt * Av, Av])
        self.A = A
        self.B = np.zeros((2, 6, 3))
        self.B[1, 3:] = dt * np.eye(3)
        self.B[1, :3] = dt * dt * np.eye(3)

    def step(self, x, u):
        return np.einsum("ab,...mb->...ma", self.A, x) + np.einsum("mab,...b->...ma", self.B, u)

    def rollout(self, x0, us):
        xs = [np.asarray(x0, float)]
        for u in us:
            xs.append(self.step(xs[-1], u))
        return np.array(xs)

    def linearize(self, xs, us):
        n = len(us)
        return LinearGraphDynamics(np.broadcast_to(self.A, (n, 2, 6, 6)), np.zeros((n, 2, 6, 6)),
                                   np.broadcast_to(self.B, (n, 2, 6, 3)), np.zeros((n, 2, 6)), self.graph)


def test_kalman_gain_is_the_riccati_fixed_point():
    for q, r in [(1e-3, 1e-2), (0.5, 0.1), (1.0, 0.0)]:
        p = 1.0
        for _ in range(2000):  # P- <- P- r / (P- + r) + q
            p = p * r * r / (p + r * r) + q * q if r else q * q
        want = p / (p + r * r)
        assert kalman_gain(q, r) == pytest.approx(want, rel=1e-9)
    with pytest.raises(ValueError, match="process_std"):
        kalman_gain(0.0, 1.0)


def test_estimate_converges_geometrically_to_a_constant_force():
    """Plant = model + (dt w, w): the prediction error is exactly D (w_true - w), so w_n = (1 - (1-L)^n) w_true."""
    model = GNNDynamics.init(chain(3), 2, 0.05, seed=3)
    w_true = np.array([[0.0, 0.0, 0.0], [1e-3, -2e-3, 0.0], [3e-3, 1e-3, -4e-3]])
    D = np.concatenate([model.dt * w_true, w_true], axis=1)
    est = OffsetFreeModel(model, OffsetFree(gain=0.3))
    rng = np.random.default_rng(0)
    x = 0.01 * rng.normal(size=(3, 6))
    for n in range(1, 9):
        u = rng.uniform(-1, 1, size=2)
        est.applied(x, u)
        x = model.step(x, u) + D
        est.observe(x)
        np.testing.assert_allclose(est.w, (1 - 0.7 ** n) * w_true, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(est.step(x, u), model.step(x, u) + est.disturbance(), atol=1e-15)


def test_state_mode_and_node_mask():
    model = GNNDynamics.init(chain(3), 2, 0.05, seed=1)
    est = OffsetFreeModel(model, OffsetFree(gain=1.0, mode="state", nodes=(2,)))
    x = np.zeros((3, 6))
    est.applied(x, np.zeros(2))
    d = np.arange(18.0).reshape(3, 6) * 1e-3
    est.observe(model.step(x, np.zeros(2)) + d)
    np.testing.assert_allclose(est.w, np.vstack([np.zeros((2, 6)), d[2:]]), atol=1e-15)  # dead-beat, node 2 only


@pytest.mark.parametrize("frozen", [False, True])
def test_condensed_qp_equals_dense_oracle_with_the_disturbance(frozen):
    """The condensed QP of the wrapped model equals the dense oracle on the base linearization whose offsets are
    c_k + (dt w, w) written out here; the affine prediction at the nominal is the wrapped rollout."""
    model = GNNDynamics.init(chain(4), 3, 0.05, seed=5)
    rng = np.random.default_rng(2)
    est = OffsetFreeModel(model)
    est.applied(np.zeros((4, 6)), np.zeros(3))  # set up, then give it a known estimate
    est.w[:] = 1e-2 * rng.normal(size=(4, 3))
    x0, us = 0.02 * rng.normal(size=(4, 6)), rng.uniform(-1, 1, size=(6, 3))
    xs = est.rollout(x0, us)
    ocp = tracking_ocp(6, 4, 3, weights=[0, 0.5, 0, 1], r=1e-2, rate=0.1 * np.ones(3), u_min=-np.ones(3),
                       u_max=np.ones(3))
    ocp = ocp.replace(x_ref=0.01 * rng.normal(size=(7, 4, 6)), u_prev=0.2 * np.ones(3))
    D = np.concatenate([model.dt * est.w, est.w], axis=1)
    if frozen:
        lin = est.linearize_frozen(xs, us)
        base = model.linearize_frozen(model.rollout(x0, us), us)
        # the frozen offsets keep the disturbed nominal; the same matrices, offsets from the disturbed rollout
        assert lin.time_invariant
    else:
        lin = est.linearize(xs[:-1], us)
        base = model.linearize(xs[:-1], us)
        np.testing.assert_allclose(lin.c, base.c + D, atol=1e-14)
        oracle = dense_condense(LinearGraphDynamics(base.A_self, base.A_edge, base.B, base.c + D, base.graph),
                                ocp, x0)
        qp = condense(lin, ocp, x0)
        for name in ("H", "g", "l", "u"):
            np.testing.assert_allclose(getattr(qp, name), getattr(oracle, name), rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(qp.C.toarray() if hasattr(qp.C, "toarray") else qp.C,
                                   oracle.C.toarray() if hasattr(oracle.C, "toarray") else oracle.C, atol=1e-12)
    x = x0
    for k in range(6):  # the affine prediction at the nominal inputs is the disturbed rollout
        x = lin.step(k, x, us[k])
        np.testing.assert_allclose(x, xs[k + 1], atol=1e-10)
    oracle = dense_condense(lin.time_varying() if frozen else lin, ocp, x0)
    qp = condense(lin, ocp, x0)
    np.testing.assert_allclose(qp.H, oracle.H, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(qp.g, oracle.g, rtol=1e-10, atol=1e-10)


def closed_loop(offset_free, steps=250, force=(0.4, -0.3, 0.2)):
    """MassChain plant with a constant force on node 1; MPC holds node 1 at p_ref (no input level cost)."""
    model = MassChain()
    w_true = model.dt * np.asarray(force)
    p_ref = np.array([0.05, -0.02, 0.03])
    x_ref = np.zeros((11, 2, 6))
    x_ref[:, 1, :3] = p_ref
    ocp = tracking_ocp(10, 2, 3, weights=[0, 1], q_pos=1e4, r=0.0, rate=np.full(3, 1e-2),
                       u_min=-50 * np.ones(3), u_max=50 * np.ones(3)).replace(x_ref=x_ref)
    ctrl = SQPRTIController(model, ocp, options=RTIOptions(offset_free=offset_free),
                            solver=QPSolver(QPSettings(eps_abs=1e-9, eps_rel=1e-9, max_iter=20000)))
    x = np.zeros((2, 6))
    for _ in range(steps):
        u = ctrl.step(x)
        x = model.step(x, u)
        x[1, 3:] += w_true
        x[1, :3] += model.dt * w_true
    return np.linalg.norm(x[1, :3] - p_ref), ctrl


def test_closed_loop_offset_free_removes_the_offset_of_a_constant_force():
    err_off, _ = closed_loop(None)
    err_on, ctrl = closed_loop(OffsetFree(gain=0.5))
    assert err_off > 3e-4  # 0.85 mm without the estimate: the test can fail
    assert err_on < 1e-7
    np.testing.assert_allclose(ctrl.disturbance.w[1], MassChain().dt * np.array([0.4, -0.3, 0.2]), rtol=1e-5)
    ctrl.reset()
    assert not np.any(ctrl.disturbance.w)


def test_split_rti_with_offset_free_removes_the_offset_too():
    model = MassChain()
    err, ctrl = closed_loop(OffsetFree(gain=0.5))
    ocp = ctrl.ocp
    split = SQPRTIController(model, ocp, options=RTIOptions(offset_free=OffsetFree(), phases="split"))
    x = np.zeros((2, 6))
    for _ in range(250):
        u = split.step(x)
        x = model.step(x, u)
        x[1, 3:] += model.dt * 0.4
        x[1, :3] += model.dt ** 2 * 0.4
        assert np.all(np.isfinite(u))
    assert np.linalg.norm(x[1, :3] - ocp.x_ref[0, 1, :3]) < 1e-4


def test_reference_correction_integrates_the_tracked_error_only():
    model = MassChain()
    est = OffsetFreeModel(model, OffsetFree(integral=0.5, integral_limit=1.0))
    Q = tracking_ocp(3, 2, 3, weights=[0, 1]).Q
    x_ref = np.zeros((4, 2, 6))
    x_ref[:, 1, :3] = [1.0, 2.0, 3.0]
    x = np.zeros((2, 6))
    est.observe(x)
    out = est.shifted_reference(x_ref, Q)
    np.testing.assert_allclose(est.b, [[0, 0, 0], [0.5, 1.0, 1.0]])  # clipped at the limit, node 0 untouched
    np.testing.assert_allclose(out[:, 1, :3], x_ref[:, 1, :3] + est.b[1])
    np.testing.assert_allclose(est.shifted_reference(x_ref, Q), out)  # no new measurement: no new update


def test_bad_settings_are_refused_by_name():
    with pytest.raises(ValueError, match="gain"):
        OffsetFree(gain=0.0)
    with pytest.raises(ValueError, match="mode"):
        OffsetFree(mode="output")
    with pytest.raises(ValueError, match="integral"):
        OffsetFree(integral=-1.0)
    ocp = tracking_ocp(5, 2, 3)
    with pytest.raises(TypeError, match="offset_free"):
        RTIOptions(offset_free=True)
    est = OffsetFreeModel(MassChain(), OffsetFree())
    with pytest.raises(ValueError, match="nx=4"):
        est.applied(np.zeros((2, 4)), np.zeros(3))

    class Lifted:
        needs_linearization = False

        def update_trusted(self, *a):
            raise AssertionError

    with pytest.raises(ValueError, match="lifted_fast"):
        SQPRTIController(MassChain(), ocp, options=RTIOptions(offset_free=OffsetFree()), condenser=Lifted())


def test_with_offset_keeps_the_time_invariant_form():
    model = MassChain()
    lin = LinearGraphDynamics.stationary(model.A[None].repeat(2, 0), np.zeros((2, 6, 6)), model.B,
                                         np.zeros((4, 2, 6)), model.graph)
    d = np.ones((2, 6))
    out = with_offset(lin, d)
    assert out.time_invariant
    np.testing.assert_allclose(out.c, lin.c + d)
    assert with_offset(lin, 0.0) is lin


def test_trunk_tip_force_zero_steady_state_error():
    """Issue target: the shipped GNN on TrunkSim with the default controller (``trunk_controller``'s
    ``TRUNK_OPTIONS`` and ``TRUNK_TUNING``) holding the rest pose against a constant, unmodelled 0.6 N tip force:
    steady error <= 0.05 mm, where the same weights without the estimate leave more than a millimetre."""
    from gnnmpc_lite.control.options import EXACT
    from gnnmpc_lite.control.references import rest
    from gnnmpc_lite.control.tracking import TRUNK_OPTIONS, trunk_controller
    from gnnmpc_lite.data import DEFAULT_MODEL
    from gnnmpc_lite.io import load_model
    from gnnmpc_lite.sim.trunk import TrunkSim

    assert TRUNK_OPTIONS.offset_free is not None
    model = load_model(DEFAULT_MODEL)
    plant = TrunkSim()
    steps = 150
    ref = rest(plant.rest_state(), seconds=steps * plant.dt, dt=plant.dt)
    tip = plant.model.body("payload").id
    force = [0.48, 0.36, 0.0]  # N, |f| = 0.6 N; unmodelled: the model never saw it
    errors = {}
    for name, options in (("without the estimate", EXACT), ("default", None)):
        ctrl = (trunk_controller(model, plant, ref) if options is None
                else trunk_controller(model, plant, ref, options=options))
        ctrl.set_reference(ref)
        x = plant.reset()
        plant.data.xfrc_applied[tip, :3] = force
        for _ in range(steps):
            x = plant.step(ctrl.step(x))
        errors[name] = 1e3 * np.linalg.norm(plant.true_state()[-1, :3] - ref.x[0, -1, :3])
    assert errors["without the estimate"] > 1.0, errors
    assert errors["default"] <= 0.05, errors


def test_cli_track_has_offset_free_and_hil_is_a_plant():
    from argparse import Namespace
    from pathlib import Path

    from gnnmpc_lite.cli import build_parser, plant_from_args
    from gnnmpc_lite.hardware.profile import ProfilePlant

    args = build_parser().parse_args(["track", "--offset-free", "--plant", "hil"])
    assert args.offset_free is True and str(args.plant) == "hil"
    assert build_parser().parse_args(["track"]).offset_free is None  # the default: registry.default_options
    assert build_parser().parse_args(["track", "--no-offset-free"]).offset_free is False
    plant = plant_from_args(Namespace(plant=Path("hil")))
    assert isinstance(plant, ProfilePlant) and plant.nu == 6 and plant.dt == 0.01


def test_a_model_without_step_predicts_with_one_stage_of_its_rollout():
    """The delay-state baselines have only rollout: the wrapper's step is its first stage plus the disturbance."""
    base = MassChain()

    class RolloutOnly:
        dt, nu, graph = base.dt, base.nu, base.graph
        rollout, linearize = base.rollout, base.linearize

    est = OffsetFreeModel(RolloutOnly(), OffsetFree(mode="state", gain=1.0))
    x, u = 0.01 * np.ones((2, 6)), np.array([1.0, -2.0, 0.5])
    est.applied(x, u)
    d = 1e-3 * np.arange(12.0).reshape(2, 6)
    est.observe(base.step(x, u) + d)
    np.testing.assert_allclose(est.w, d, atol=1e-15)
    np.testing.assert_allclose(est.rollout(x, np.tile(u, (3, 1)))[1], base.step(x, u) + d, atol=1e-15)


@pytest.mark.parametrize("shape, bound_mm", [("circle", 0.12), ("figure8", 0.15)])
def test_cli_track_with_no_option_meets_the_default_controllers_target(tmp_path, shape, bound_mm):
    """Issue target: ``gnnmpc-lite track`` with no option (the rollout-trained model, offset-free tracking,
    ``TRUNK_TUNING``) tracks the 40 mm circle at <= 0.12 mm mean error and the figure-eight at <= 0.15 mm, 20 s
    each (docs/results/tracking.md), against 0.538 / 0.351 mm for the one-step model with PLAIN_TUNING and no
    estimate. The run is deterministic; the bounds are the targets."""
    import json

    pytest.importorskip("mujoco")
    from gnnmpc_lite.cli import main

    out = tmp_path / "summary.json"
    assert main(["track", "--shape", shape, "--json", str(out)]) == 0
    summary = json.loads(out.read_text())
    assert summary["offset_free"] is True and summary["qp_failures"] == 0, summary
    assert summary["mean_error_mm"] <= bound_mm, summary
    assert main(["track", "--input-weight", "-1", "--seconds", "0.1"]) == 2  # refused before any work


@pytest.mark.parametrize("bad, error", [([1.7], TypeError), ([True], TypeError), ([np.inf], ValueError),
                                        ([[1, 2]], ValueError), (["1"], TypeError)])
def test_nodes_that_are_not_integers_are_refused_not_truncated(bad, error):
    # issue 32 row 13: nodes=[1.7] and nodes=[True] silently became node 1
    with pytest.raises(error, match="OffsetFree.nodes"):
        OffsetFree(nodes=bad)
    assert OffsetFree(nodes=[2.0, np.int64(3)]).nodes == (2, 3)  # integers written as floats are the integers
    assert OffsetFree(nodes=1).nodes == (1,)


def test_offset_free_sweep_equals_the_rollout_and_linearization_with_the_disturbance():
    """The wrapped GNN's one-pass sweep carries the disturbance: ``linearize_rollout`` of the offset-free model equals
    its own ``rollout`` and ``linearize`` (x_{k+1} = F + D w, offsets c_k + D w) to rounding, and a model whose sweep
    cannot take an offset offers none (the controller then rolls out and linearizes separately)."""
    from gnnmpc_lite import GNNConfig, GNNDynamics, chain

    gnn = GNNDynamics.init(chain(4), 3, 0.01, GNNConfig(psi_hidden=(8,), msg_dim=4, phi_hidden=(8,)), seed=3)
    rng = np.random.default_rng(0)
    x0, us = 0.02 * rng.standard_normal((4, 6)), 0.5 * rng.standard_normal((5, 3))
    est = OffsetFreeModel(gnn, OffsetFree(gain=1.0))
    est.applied(x0, us[0])
    est.observe(gnn.step(x0, us[0]) + np.concatenate([0.01 * 1e-2 * np.ones((4, 3)), 1e-2 * np.ones((4, 3))], 1))
    assert np.abs(est.w).max() > 1e-3  # a disturbance to carry
    xs, lin = est.linearize_rollout(x0, us)
    np.testing.assert_allclose(xs, est.rollout(x0, us), rtol=0, atol=1e-13)
    ref = est.linearize(xs[:-1], us)
    np.testing.assert_allclose(lin.c, ref.c, rtol=0, atol=1e-12)
    np.testing.assert_allclose(lin.A_self, ref.A_self, rtol=0, atol=1e-12)
    assert not np.allclose(lin.c, gnn.linearize(xs[:-1], us).c)  # the disturbance is in the offsets
    assert not hasattr(OffsetFreeModel(MassChain(), OffsetFree()), "linearize_rollout")


def test_the_shipped_default_is_the_best_robust_setting_of_the_stored_tuning_run():
    """TRUNK_TUNING and TRUNK_OFFSET_FREE are what docs/results/default_tuning.json chose: the lowest score among the
    settings that kept every tuning run (servos included) below the spike bound."""
    import json
    from pathlib import Path

    from gnnmpc_lite.control.tracking import TRUNK_OFFSET_FREE, TRUNK_TUNING

    d = json.loads((Path(__file__).resolve().parents[2] / "docs" / "results" / "default_tuning.json").read_text())
    settings = [s for run in d["runs"] for s in run["settings"]]
    best = min((s for s in settings if s["robust"]), key=lambda s: s["score_mm"])
    assert (best["r"], best["rate"], best["q_terminal"], best["gain"]) == (
        TRUNK_TUNING["r"], TRUNK_TUNING["rate"], TRUNK_TUNING["q_terminal"], TRUNK_OFFSET_FREE.gain)
    assert all(not s["robust"] for s in d["rejected_lighter_rate"]["settings"])
    assert all(s["worst_max_mm"] <= d["runs"][0]["spike_mm"] for s in settings if s["robust"])
