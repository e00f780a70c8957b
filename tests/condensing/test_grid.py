"""Theorem 1 on a 2-D grid (degree 4): the generic and the Toeplitz condensers against the dense oracle, and flops
and memory linear in M from 100 to 1024 nodes."""

import tracemalloc

import numpy as np
import pytest

from gnnmpc_lite.condensing import condense
from gnnmpc_lite.gnn.graph import grid
from gnnmpc_lite.gnn.linear import LinearGraphDynamics
from gnnmpc_lite.ocp import OCP, NodeConstraint
from gnnmpc_lite.oracles import dense_condense
from gnnmpc_lite.sim.sheet_family import node_order

from tests.condensing.test_condensing import assert_qp_close
from tests.condensing.test_scaling import product_slope
from tests.condensing.test_toeplitz import KINDS, make_ocp, stationary_lin

NX = 6
GRIDS = {
    "grid 3x3": grid(3, 3),  # one node of degree 4, four of 3, four of 2
    "grid 4x5": grid(4, 5),
    "sheet 5x5 (centre last)": grid(5, 5, node_order(5, 5)),
}


def test_the_grids_have_degree_four():
    for g in GRIDS.values():
        assert g.max_degree == 4 and set(np.unique(g.in_degree)) == {2, 3, 4}


@pytest.mark.parametrize("graph_name", list(GRIDS))
@pytest.mark.parametrize("kind", KINDS)
def test_toeplitz_and_generic_equal_the_dense_oracle_on_a_grid(graph_name, kind):
    g, N, nu = GRIDS[graph_name], 5, 4
    lin = stationary_lin(g, N, nu, seed=2, scale=0.2)
    ocp = make_ocp(g.n_node, N, nu, seed=4, kind=kind).replace(rate=None)  # the dense oracle has no rate penalty
    x0 = np.random.default_rng(6).standard_normal((g.n_node, NX))
    dense = dense_condense(lin, ocp, x0)
    assert_qp_close(condense(lin, ocp, x0), dense)  # the Toeplitz path (time-invariant stages)
    assert_qp_close(condense(lin.time_varying(), ocp, x0), dense)  # the generic path


@pytest.mark.parametrize("method", ["gather", "sparse"])
def test_generic_condenser_with_time_varying_stages_equals_the_dense_oracle_on_a_grid(method):
    g, N, nu = GRIDS["grid 4x5"], 6, 4
    rng = np.random.default_rng(8)
    M, E = g.n_node, g.n_edge
    lin = LinearGraphDynamics(np.eye(NX) + 0.2 * rng.standard_normal((N, M, NX, NX)),
                              0.2 * rng.standard_normal((N, E, NX, NX)), rng.standard_normal((N, M, NX, nu)),
                              rng.standard_normal((N, M, NX)), g)
    ocp = make_ocp(M, N, nu, seed=9, kind="time-varying full").replace(rate=None)
    x0 = rng.standard_normal((M, NX))
    assert_qp_close(condense(lin, ocp, x0, method=method), dense_condense(lin, ocp, x0))


N_S, NU_S = 5, 4
SIDES = [10, 14, 20, 26, 32]  # M = 100 ... 1024


def grid_problem(M, stationary):
    n = int(round(np.sqrt(M)))
    g = grid(n, n, node_order(n, n))
    rng = np.random.default_rng(M)
    if stationary:
        lin = stationary_lin(g, N_S, NU_S, seed=M, scale=0.01)
    else:
        lin = LinearGraphDynamics(np.eye(NX) + 0.01 * rng.standard_normal((N_S, M, NX, NX)),
                                  0.01 * rng.standard_normal((N_S, g.n_edge, NX, NX)),
                                  0.1 * rng.standard_normal((N_S, M, NX, NU_S)),
                                  0.01 * rng.standard_normal((N_S, M, NX)), g)
    ocp = OCP(horizon=N_S, Q=np.broadcast_to(np.eye(NX), (M, NX, NX)), R=np.eye(NU_S), u_min=-np.ones(NU_S),
              u_max=np.ones(NU_S), state_constraints=[NodeConstraint(M - 1, np.eye(NX)[:2], np.ones(2))])
    ocp.weight_factors(), ocp.constraint_rows(), g.neighbour_table()  # cached tables built outside the measurement
    return lin, ocp, rng.standard_normal((M, NX))


def _slopes(stationary):
    Ms = [n * n for n in SIDES]
    flops, peaks = [], []
    for M in Ms:
        lin, ocp, x0 = grid_problem(M, stationary)
        tracemalloc.start()
        try:
            _, stats = condense(lin, ocp, x0, return_stats=True)
            _, peak = tracemalloc.get_traced_memory()
        finally:
            tracemalloc.stop()
        flops.append(stats.flops), peaks.append(peak)
    logM = np.log(Ms)
    return np.polyfit(logM, np.log(flops), 1)[0], np.polyfit(logM, np.log(peaks), 1)[0]


@pytest.mark.parametrize("stationary", [False, True], ids=["generic", "toeplitz"])
def test_condensing_on_the_grid_is_linear_in_M_from_100_to_1024_nodes(stationary):
    flop_slope, mem_slope = _slopes(stationary)
    assert 0.9 <= flop_slope <= 1.1, flop_slope
    assert 0.8 <= mem_slope <= 1.15, mem_slope


def test_the_products_really_done_on_the_grid_are_linear_in_M(monkeypatch):
    """The counted matmul/einsum products (independent of the condenser's own counter), generic path."""
    import tests.condensing.test_scaling as ts

    monkeypatch.setattr(ts, "chain_problem", lambda M: grid_problem(M, False))
    monkeypatch.setattr(ts, "N", N_S)
    slope = product_slope(condense, [n * n for n in (10, 16, 22, 32)], monkeypatch)
    assert 0.9 <= slope <= 1.1, slope
