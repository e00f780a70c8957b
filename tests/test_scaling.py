"""Linear scaling of the local condenser, measured deterministically (flop counter and tracemalloc peaks)."""

import tracemalloc

import numpy as np
import pytest

from gnnmpc_lite.condensing import condense
from gnnmpc_lite.oracles import dense_condense
from gnnmpc_lite.graph import chain
from gnnmpc_lite.linear import LinearGraphDynamics
from gnnmpc_lite.ocp import OCP, NodeConstraint

N, NX, NU = 5, 6, 3


def chain_problem(M):
    rng = np.random.default_rng(M)
    g = chain(M)
    lin = LinearGraphDynamics(np.eye(NX) + 0.01 * rng.standard_normal((N, M, NX, NX)),
                              0.01 * rng.standard_normal((N, g.n_edge, NX, NX)),
                              0.1 * rng.standard_normal((N, M, NX, NU)), 0.01 * rng.standard_normal((N, M, NX)), g)
    ocp = OCP(horizon=N, Q=np.broadcast_to(np.eye(NX), (M, NX, NX)), R=np.eye(NU), u_min=-np.ones(NU),
              u_max=np.ones(NU), state_constraints=[NodeConstraint(M - 1, np.eye(NX)[:2], np.ones(2))])
    # build the cached tables outside the measurement: only the condenser's own allocations count
    ocp.weight_factors(), ocp.constraint_rows(), g.neighbour_table()
    return lin, ocp, rng.standard_normal((M, NX))


def measure(fn, M):
    lin, ocp, x0 = chain_problem(M)
    tracemalloc.start()
    try:
        _, stats = fn(lin, ocp, x0, return_stats=True)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    return stats.flops, peak


def slopes(fn, Ms):
    data = np.array([measure(fn, M) for M in Ms], dtype=float)
    logM = np.log(Ms)
    return np.polyfit(logM, np.log(data[:, 0]), 1)[0], np.polyfit(logM, np.log(data[:, 1]), 1)[0]


def test_local_condenser_is_linear_in_M():
    flop_slope, mem_slope = slopes(condense, [50, 100, 200, 400, 800])
    assert 0.9 <= flop_slope <= 1.1, flop_slope
    assert 0.9 <= mem_slope <= 1.1, mem_slope


def test_dense_reference_is_at_least_quadratic():
    flop_slope, mem_slope = slopes(dense_condense, [20, 40, 80, 160])
    assert flop_slope >= 1.9, flop_slope
    assert mem_slope >= 1.8, mem_slope


@pytest.mark.parametrize("method", ["gather", "sparse"])
def test_flop_counter_counts_the_recursion_exactly(method):
    """On a chain the recursion does (1 + d) node blocks per node and stage (``gather``: padded to d = 2 slots)."""
    M = 7
    lin, ocp, x0 = chain_problem(M)
    _, stats = condense(lin, ocp, x0, method=method, return_stats=True)
    live = sum(1 + k * NU for k in range(N))
    blocks = M * 3 if method == "gather" else M + 2 * (M - 1)
    assert stats.parts["recursion"] == 2 * blocks * NX * NX * live
    assert stats.flops == sum(stats.parts.values())
