"""The trunk controller's input equals Algorithm 1 written as a literal loop (oracles/algorithm1.py).

Two steps from the trunk's rest state along a circle: the first from the nominal (x(t), 0), the second (after one
plant step) from the previous plan shifted and rolled out. Cases by name: a 30 mm circle (no input bound active)
and a 100 mm circle (the first plans saturate input bounds, so the QP's active set matters).
"""

import numpy as np
import pytest

from gnnmpc_lite import QPSettings, QPSolver, circle, trunk_controller
from gnnmpc_lite.control.options import EXACT
from gnnmpc_lite.data import DEFAULT_MODEL
from gnnmpc_lite.io import load_model
from gnnmpc_lite.oracles import algorithm1_step

pytest.importorskip("mujoco", reason="the trunk simulator needs the `sim` extra (mujoco)")
pytestmark = pytest.mark.skipif(not DEFAULT_MODEL.is_file(), reason=f"shipped model {DEFAULT_MODEL} is missing")

# Inputs are in mm (range +-8). The controller's OSQP stops at eps_abs = eps_rel = 1e-9 on its Ruiz-scaled
# residuals; the oracle's u* is exact (polished, or unconstrained at 1e-10). The input error is then about
# ||H^-1||_inf (~8.5 on this QP) times the residual (1e-9 (1 + max(||H u||, ||g||)) with ||g|| ~ 10), ~1e-7,
# up to ~10x more through the scaling: measured at most 7e-8 on u_0 and 8e-7 on the whole plan. ATOL = 1e-5 mm
# (10 nm) keeps a factor ~10 over that and is still ~1e-6 of the input range.
ATOL = 1e-5
EPS = 1e-9


@pytest.fixture(scope="module")
def model():
    return load_model(DEFAULT_MODEL)


def _projected_gradient(qp, z, lo, hi):
    """Box-QP optimality residual ``|clip(z - (H z + g)) - z|_inf`` (0 exactly at the minimiser)."""
    return float(np.max(np.abs(np.clip(z - (qp.H @ z + qp.g), lo, hi) - z)))


@pytest.mark.parametrize("radius, saturates", [(0.03, False), (0.10, True)], ids=["bounds-inactive", "bounds-active"])
def test_trunk_controller_input_equals_algorithm1(model, radius, saturates):
    from gnnmpc_lite.sim import TrunkSim

    plant = TrunkSim()
    x = plant.reset()
    ref = circle(radius, 4.0, rest_pose=plant.rest_state(), seconds=1.0, dt=plant.dt)
    solver = QPSolver(QPSettings(eps_abs=EPS, eps_rel=EPS, max_iter=100_000))
    ctrl = trunk_controller(model, plant, ref, options=EXACT, solver=solver)  # Algorithm 1 as written: no estimate
    ctrl.set_reference(ref)
    N, nu = ctrl.ocp.horizon, ctrl.ocp.nu
    lo, hi = np.tile(plant.u_min, N), np.tile(plant.u_max, N)
    plan, n_active = None, 0
    for n in range(2):  # n = 0: no plan; n = 1: the shifted plan
        ocp = ctrl.ocp_now()  # this step's OCP: reference window and u_prev = the last applied input
        window = ref.x[np.minimum(np.arange(n, n + N + 1), len(ref.x) - 1)]
        np.testing.assert_array_equal(ocp.x_ref, window)
        u = ctrl.step(x)
        oracle = algorithm1_step(model, ocp, x, plan)
        if plan is None:
            np.testing.assert_array_equal(oracle.u_hat, 0.0)
        else:
            np.testing.assert_array_equal(oracle.u_hat, np.concatenate([plan[1:], plan[-1:]]))
        assert u.shape == oracle.u.shape == (nu,)
        assert _projected_gradient(oracle.qp, oracle.u_plan.ravel(), lo, hi) < 1e-8  # the oracle is the minimiser
        np.testing.assert_allclose(u, oracle.u, rtol=0, atol=ATOL)
        n_active += int(np.sum((oracle.u_plan <= plant.u_min + 1e-9) | (oracle.u_plan >= plant.u_max - 1e-9)))
        plan = oracle.u_plan
        x = plant.step(u)
    assert (n_active > 0) == saturates, n_active
