"""Rollout reuse (gnnmpc_lite.control.nominal): the shifted nominal is the last one shifted by a stage plus one model step,
the safeguard rolls out afresh on deviation and age, the QP of a reused step is still the oracle's QP of its
linearization, and the closed loop on the MuJoCo trunk keeps its error."""

import numpy as np
import pytest

from gnnmpc_lite import GNNDynamics, OffsetFree, SQPRTIController, chain, tracking_ocp
from gnnmpc_lite.control.options import Fresh, RTIOptions, Reuse
from gnnmpc_lite.condensing import condense
from gnnmpc_lite.control.nominal import NominalSource
from gnnmpc_lite.qp import QPSettings, QPSolver

from tests.condensing.test_condensing import assert_qp_close

TIGHT = QPSettings(eps_abs=1e-9, eps_rel=1e-9, max_iter=50000)


def _model(M=4, nu=2, seed=0):
    return GNNDynamics.init(chain(M), nu, 0.01, seed=seed)


def _mismatched_loop(sensitivities, phases, every, keep, spread=False, offset_free=None):
    """``(model, plant, controller, x0)``: a 4-node model controlled on another GNN as the plant, with rollout reuse
    every ``every`` steps (``keep``: kept sensitivities; ``spread``: a refresh spread over three periods; a
    tolerance that never forces a fresh rollout; ``offset_free``: the disturbance estimate)."""
    options = RTIOptions(phases=phases, sensitivities=sensitivities, offset_free=offset_free,
                         prediction=Reuse(every=every, tol=1.0, keep_sensitivities=keep, spread=spread))
    model, plant = _model(), _model(seed=7)
    ocp = tracking_ocp(6, 4, 2, q_pos=50.0, q_vel=0.5, r=0.1, u_min=-np.ones(2), u_max=np.ones(2))
    ref = np.tile(0.02 * np.random.default_rng(1).standard_normal((1, 4, 6)), (60, 1, 1))
    ctrl = SQPRTIController(model, ocp, solver=QPSolver(TIGHT), options=options)
    ctrl.set_reference(ref)
    return model, plant, ctrl, 0.01 * np.random.default_rng(2).standard_normal((4, 6))


def test_reuse_shifts_the_last_nominal_and_adds_one_model_step():
    model = _model()
    rng = np.random.default_rng(0)
    x0, us = 0.01 * rng.standard_normal((4, 6)), 0.3 * rng.standard_normal((5, 2))
    src = NominalSource(Reuse(every=3, tol=1.0))
    xs, uh = src.shifted_or_rollout(model, x0, us)
    np.testing.assert_array_equal(xs, model.rollout(x0, us))
    new_plan = 0.3 * rng.standard_normal((5, 2))
    x1 = xs[1] + 1e-4  # a measurement near the nominal's next stage
    xs2, uh2 = src.shifted_or_rollout(model, x1, new_plan)
    np.testing.assert_array_equal(xs2[:-1], xs[1:])
    np.testing.assert_array_equal(uh2[:-1], us[1:])
    np.testing.assert_array_equal(uh2[-1], new_plan[-1])
    np.testing.assert_array_equal(xs2[-1], model.step(xs[-1], new_plan[-1]))
    assert (src.fresh, src.reused) == (1, 1)
    xs3, _ = src.shifted_or_rollout(model, xs2[1], new_plan)  # the second reuse: every - 1 = 2 in a row
    np.testing.assert_array_equal(xs3[:-1], xs2[1:])
    xs4, _ = src.shifted_or_rollout(model, xs3[1], new_plan)  # then a fresh rollout, whatever the deviation
    np.testing.assert_array_equal(xs4, model.rollout(xs3[1], new_plan))
    assert (src.fresh, src.reused) == (2, 2)


def test_the_safeguard_rolls_out_afresh_beyond_the_tolerance():
    model = _model()
    x0, us = np.zeros((4, 6)), 0.2 * np.ones((5, 2))
    src = NominalSource(Reuse(every=100, tol=1e-3))
    xs, _ = src.shifted_or_rollout(model, x0, us)
    far = xs[1].copy()
    far[2, 1] += 1.5e-3  # one node 1.5 mm off in y: beyond 1 mm
    assert src.deviation(far) == pytest.approx(1.5e-3, rel=1e-9)
    xs2, _ = src.shifted_or_rollout(model, far, us)
    np.testing.assert_array_equal(xs2[0], far)
    near = xs2[1].copy()
    near[0, 0] += 0.9e-3  # within
    xs3, _ = src.shifted_or_rollout(model, near, us)
    np.testing.assert_array_equal(xs3[0], xs2[1])
    assert (src.fresh, src.reused) == (2, 1)
    src.forget()
    assert src.deviation(near) == np.inf


@pytest.mark.parametrize("make, match", [
    (lambda: Reuse(every=1), "Reuse.every"), (lambda: Reuse(every=2.5), "Reuse.every"),
    (lambda: Reuse(tol=-1.0), "Reuse.tol"), (lambda: Reuse(tol=np.nan), "Reuse.tol"),
    (lambda: Reuse(keep_sensitivities=1), "Reuse.keep_sensitivities"),
    (lambda: RTIOptions(prediction=Reuse(keep_sensitivities=False)), "keep the sensitivities"),
    (lambda: RTIOptions(prediction=20), "Fresh\\(\\) or Reuse"),
])
def test_bad_reuse_options_are_refused_by_name(make, match):
    with pytest.raises((ValueError, TypeError), match=match):
        make()
    assert RTIOptions(sensitivities="frozen", prediction=Reuse(keep_sensitivities=False)).reuses
    assert not RTIOptions(prediction=Fresh()).reuses


@pytest.mark.parametrize("keep", [False, True], ids=["new sensitivities", "kept sensitivities"])
@pytest.mark.parametrize("rti", ["single", "split"])
def test_a_reused_step_solves_the_oracle_qp_of_its_linearization(rti, keep):
    """On a mismatched plant, reused steps' QPs equal ``condense(last_lin, last_ocp, x)``, and the frozen
    linearization of the reused nominal reproduces that nominal at its inputs (the offsets keep it exactly)."""
    model, plant, ctrl, x = _mismatched_loop("frozen", rti, every=5, keep=keep)
    checked, A_prev = 0, None
    for step in range(8):
        reused_before = ctrl.nominal_source.reused
        ctrl.step(x)
        if rti == "single" and ctrl.nominal_source.was_reused:  # kept: the very A of the last step; else new
            assert np.array_equal(ctrl.last_lin.A_self[0], A_prev) == keep
        A_prev = np.array(ctrl.last_lin.A_self[0])
        if step >= 2 and (ctrl.nominal_source.reused > reused_before or rti == "split"):
            assert_qp_close(ctrl.last_qp, condense(ctrl.last_lin, ctrl.last_ocp, x), rtol=1e-9)
            xs, us = ctrl.nominal_source.last if rti == "single" else (None, None)
            if xs is not None:
                lin, X = ctrl.last_lin, [xs[0]]
                for k in range(us.shape[0]):
                    X.append(lin.step(k, X[-1], us[k]))
                np.testing.assert_allclose(np.array(X), xs, rtol=1e-11, atol=1e-13)
            checked += 1
        x = plant.step(x, ctrl.u_applied)
    assert checked >= 5 and ctrl.nominal_source.reused >= 5


@pytest.mark.parametrize("sens, keep", [("frozen", False), ("frozen", True), ("full", True)],
                         ids=["frozen, new sensitivities", "frozen, kept", "full, kept"])
@pytest.mark.parametrize("rti", ["single", "split"])
def test_a_reused_nominal_with_offset_free_carries_the_current_estimate_in_its_offsets(sens, rti, keep):
    """Reuse with the offset-free estimate: the nominal is the model's own (``x_{k+1} = F(x_k, u_k)``, no estimate
    in it, shifted and reused as without one), and every step's linearization is that nominal's with the offsets
    ``c_k + D w`` of the step's current ``w``: its affine model maps each nominal stage to ``F + D w``. The QP is
    the oracle's QP of that linearization. With full, kept sensitivities a reused step's linearization is the last
    one shifted by a stage (``shifted_from``), so the condenser can shift its input responses as without the
    estimate."""
    model, plant, ctrl, x = _mismatched_loop(sens, rti, every=5, keep=keep, offset_free=OffsetFree(gain=0.5))
    checked, ws, chained, last = 0, [], 0, None
    for step in range(10):
        d = ctrl.disturbance.disturbance()  # the estimate a split step's QP was prepared with
        ctrl.step(x)
        parent = getattr(ctrl.last_lin, "shifted_from", None)
        chained += parent is not None and last is not None and parent() is last
        last = ctrl.last_lin
        if rti == "single" and ctrl.nominal_source.last is not None:  # split: the prepared QP is of the next step
            d = ctrl.disturbance.disturbance()
            xs, us = ctrl.nominal_source.last
            for k in range(us.shape[0]):
                np.testing.assert_allclose(xs[k + 1], model.step(xs[k], us[k]), rtol=1e-12, atol=1e-15)  # F only
                if sens == "frozen":  # full: each stage linearized at its own nominal state, exact there too
                    np.testing.assert_allclose(ctrl.last_lin.step(k, xs[k], us[k]), xs[k + 1] + d, rtol=1e-10,
                                               atol=1e-13)
                else:
                    np.testing.assert_allclose(ctrl.last_lin.step(k, xs[k], us[k]), xs[k + 1] + d, rtol=1e-9,
                                               atol=1e-12)
        ws.append(np.array(ctrl.disturbance.w))
        assert np.all(np.isfinite(ctrl.u_applied))
        assert_qp_close(ctrl.last_qp, condense(ctrl.last_lin, ctrl.last_ocp, x), rtol=1e-9)
        checked += ctrl.nominal_source.was_reused and np.abs(d).max() > 0
        x = plant.step(x, ctrl.u_applied)
    assert checked >= 5 and ctrl.nominal_source.reused >= 5
    assert not np.allclose(ws[-1], ws[-2])  # the estimate moves every step, and the reused steps see it
    assert (chained >= 5) == (sens == "full" and keep)


def test_a_spread_refresh_adopts_the_jacobians_of_the_period_after_the_fresh_rollout():
    """``Reuse(spread=True)``: a refresh due by age is rolled out over two periods (the first still shifts the last
    nominal, the second uses the fresh rollout of the first, reused once: a true rollout of its inputs); that
    renewal keeps the last A (new offsets), the next period still keeps it while it computes ``linearize_frozen`` at
    its own nominal, and the period after uses exactly those Jacobians. Every step's QP is the oracle's QP of its
    linearization, and the linearization reproduces its nominal."""
    model, plant, ctrl, x = _mismatched_loop("frozen", "single", every=5, keep=True, spread=True)
    src, A, nominals, fresh = ctrl.nominal_source, [], [], []
    for step in range(16):
        ctrl.step(x)
        A.append(np.array(ctrl.last_lin.A_self[0]))
        nominals.append(tuple(np.array(v) for v in src.last))
        fresh.append(src.fresh)
        assert_qp_close(ctrl.last_qp, condense(ctrl.last_lin, ctrl.last_ocp, x), rtol=1e-9)
        xs, us = src.last
        X = [xs[0]]
        for k in range(us.shape[0]):
            X.append(ctrl.last_lin.step(k, X[-1], us[k]))
        np.testing.assert_allclose(np.array(X), xs, rtol=1e-11, atol=1e-13)
        x = plant.step(x, ctrl.u_applied)
    renewals = [k for k in range(1, 16) if fresh[k] > fresh[k - 1]]
    assert renewals == [6, 11]  # age 5 starts the split rollout (steps 5 and 10), the next step completes it
    for r in renewals:
        xs, us = nominals[r]
        np.testing.assert_allclose(model.rollout(xs[0], us), xs, rtol=1e-12, atol=1e-15)  # a true rollout
        np.testing.assert_array_equal(A[r], A[r - 1])      # the renewal keeps A
        np.testing.assert_array_equal(A[r + 1], A[r])      # its Jacobians are computed, held back
        xs, us = nominals[r + 1]
        np.testing.assert_array_equal(A[r + 2], model.linearize_frozen(xs, us).A_self[0])  # and adopted
        assert not np.array_equal(A[r + 2], A[r])
    for k in (2, 3, 4, 5, 9, 10, 11, 12):
        np.testing.assert_array_equal(A[k], A[k - 1])


def test_reuse_keeps_the_trunk_tracking_error():
    """The 40 mm circle on the MuJoCo trunk with the shipped model, 1.5 s, under PLAIN_TUNING (the weights the
    local trunk family's members are tuned from, where ``FAST`` reuses its prediction): reuse every 20 steps with
    kept sensitivities (19 of 20 nominals one model step instead of 20, and no Jacobian) keeps the mean error
    within 5 % of a fresh rollout and linearization at every step. (Under the trunk's own TRUNK_TUNING, which
    keeps EXACT, reuse costs more: docs/guide/choose_the_levers.md.)"""
    pytest.importorskip("mujoco")
    from gnnmpc_lite.io import load_model
    from gnnmpc_lite.data import DEFAULT_MODEL
    from gnnmpc_lite.sim.trunk import TrunkSim
    from gnnmpc_lite.control.tracking import PLAIN_TUNING, make_reference, run_tracking, trunk_controller

    model, errors = load_model(DEFAULT_MODEL), {}
    for every in (1, 20):
        plant = TrunkSim()
        ref = make_reference("circle", 40.0, 10.0, 2.5, plant.rest_state(), plant.dt)
        prediction = Reuse(every=every, keep_sensitivities=True) if every > 1 else Fresh()
        ctrl = trunk_controller(model, plant, ref, options=RTIOptions(sensitivities="frozen", prediction=prediction),
                                **PLAIN_TUNING)
        errors[every] = run_tracking(plant, ctrl, ref, 1.5, settle_seconds=0.5, plan_every=0).summary()["mean_error_mm"]
        if every > 1:
            assert ctrl.nominal_source.reused > 0.8 * (ctrl.nominal_source.reused + ctrl.nominal_source.fresh)
    assert errors[20] <= 1.05 * errors[1]


def test_shifted_offsets_equal_the_recomputed_ones():
    """``with_nominal(shifted=True)`` reuses ``c_{k+1}`` and forms only the last offset: the same model as forming
    every offset of the shifted nominal again (and both reproduce the nominal)."""
    model = GNNDynamics.init(chain(5), 2, 0.01, seed=3)
    rng = np.random.default_rng(4)
    x0, us = 0.01 * rng.standard_normal((5, 6)), 0.3 * rng.standard_normal((6, 2))
    xs = model.rollout(x0, us)
    lin = model.linearize_frozen(xs, us)
    u2 = np.concatenate([us[1:], 0.3 * rng.standard_normal((1, 2))])
    xs2 = np.concatenate([xs[1:], model.step(xs[-1], u2[-1])[None]])
    fast, slow = lin.with_nominal(xs2, u2, shifted=True), lin.with_nominal(xs2, u2)
    np.testing.assert_allclose(fast.c, slow.c, rtol=0, atol=1e-15)
    assert fast.A_self.base is lin.A_self.base or np.shares_memory(fast.A_self, lin.A_self)
    X = [xs2[0]]
    for k in range(6):
        X.append(fast.step(k, X[-1], u2[k]))
    np.testing.assert_allclose(np.array(X), xs2, rtol=0, atol=1e-14)


@pytest.mark.parametrize("rti", ["single", "split"])
def test_full_sensitivities_kept_are_the_linearization_along_the_reused_nominal(rti):
    """Full sensitivities with reuse: the previous stages shifted plus one new stage is exactly ``linearize``
    along the reused nominal, and the QP is the oracle's at that linearization."""
    model, plant, ctrl, x = _mismatched_loop("full", rti, every=4, keep=True)
    checked = 0
    for step in range(9):
        ctrl.step(x)
        if rti == "single" and ctrl.nominal_source.was_reused:
            xs, us = ctrl.nominal_source.last
            ref_lin = model.linearize(xs[:-1], us)
            for name in ("A_self", "A_edge", "B", "c"):
                np.testing.assert_allclose(getattr(ctrl.last_lin, name), getattr(ref_lin, name), rtol=1e-11,
                                           atol=1e-13)
            checked += 1
        if step >= 2:
            assert_qp_close(ctrl.last_qp, condense(ctrl.last_lin, ctrl.last_ocp, x), rtol=1e-9)
        x = plant.step(x, ctrl.u_applied)
    assert ctrl.nominal_source.reused >= 4 and (rti == "split" or checked >= 4)


def test_the_nominal_rollout_is_timed_under_shift_and_not_under_linearize():
    # a model whose rollout takes at least 30 ms (a spy): every step's ``shift`` time holds it, ``linearize`` not
    import time

    class SlowRollout(GNNDynamics):
        def rollout(self, x0, us):
            time.sleep(0.03)
            return super().rollout(x0, us)

    model = SlowRollout.init(chain(4), 2, 0.01, seed=0)
    ocp = tracking_ocp(6, 4, 2, q_pos=50.0, q_vel=0.5, r=0.1, u_min=-np.ones(2), u_max=np.ones(2))
    ctrl = SQPRTIController(model, ocp, solver=QPSolver(TIGHT),
                            options=RTIOptions(sensitivities="frozen", prediction=Fresh()))
    ctrl.set_reference(np.zeros((10, 4, 6)))
    x = 0.01 * np.random.default_rng(2).standard_normal((4, 6))
    for _ in range(3):
        ctrl.step(x)
    t = ctrl.timings
    assert np.all(t["shift"] >= 0.03) and np.all(t["linearize"] < 0.03), (t["shift"], t["linearize"])
