import numpy as np
import pytest

from gnnmpc_lite import Graph, chain


def test_chain_links_neighbours_both_ways():
    g = chain(4)
    pairs = set(zip(g.senders.tolist(), g.receivers.tolist()))
    assert pairs == {(0, 1), (1, 0), (1, 2), (2, 1), (2, 3), (3, 2)}
    assert g.in_degree.tolist() == [1, 2, 2, 1]
    assert g.max_degree == 2


def test_single_node_has_no_edges():
    g = chain(1)
    assert g.n_edge == 0 and g.max_degree == 0
    nbr, edge, mask = g.neighbour_table()
    assert nbr.shape == (1, 0) and not mask.any()


def test_neighbour_table_lists_every_incoming_edge_once():
    rng = np.random.default_rng(3)
    m = 12
    pairs = {(int(a), int(b)) for a, b in rng.integers(0, m, size=(40, 2)) if a != b}
    s, r = map(np.array, zip(*sorted(pairs)))
    g = Graph(s, r, m)
    nbr, edge, mask = g.neighbour_table()
    assert mask.sum() == g.n_edge
    got = sorted(edge[mask].tolist())
    assert got == list(range(g.n_edge))
    rows = np.nonzero(mask)[0]
    np.testing.assert_array_equal(g.receivers[edge[mask]], rows)
    np.testing.assert_array_equal(g.senders[edge[mask]], nbr[mask])


@pytest.mark.parametrize(
    "senders, receivers, n, match",
    [
        ([0, 1], [1, 1], 2, "self-loop"),
        ([0, 0], [1, 1], 2, "duplicate edge 0 -> 1"),
        ([0, 3], [1, 0], 3, r"senders.*\[0, 2\].*got 3"),
        ([0], [-1], 3, "receivers"),
        ([0, 1], [1], 3, "same shape"),
        ([0], [1], 0, "n_node"),
    ],
)
def test_invalid_graphs_are_refused_by_name(senders, receivers, n, match):
    with pytest.raises(ValueError, match=match):
        Graph(senders, receivers, n)


def test_float_indices_and_bad_types_refused():
    with pytest.raises(TypeError, match="integers"):
        Graph([0.5], [1], 2)
    with pytest.raises(TypeError, match="n_node"):
        Graph([0], [1], 2.0)
    with pytest.raises(TypeError, match="n_node"):
        chain("3")


def test_permuted_graph_relabels_edges():
    g = chain(3)
    p = g.permuted([2, 0, 1])
    assert set(zip(p.senders.tolist(), p.receivers.tolist())) == {(2, 0), (0, 2), (0, 1), (1, 0)}
    with pytest.raises(ValueError, match="permutation"):
        g.permuted([0, 0, 1])


@pytest.mark.parametrize("bad", [np.inf, -np.inf, np.nan])
def test_non_finite_indices_are_refused_by_value(bad):
    """An inf index used to be reported as -9223372036854775808 (its int64 cast)."""
    with pytest.raises(ValueError, match=f"`receivers` must hold finite integers, got {bad}"):
        Graph([0.0, 1.0], [1.0, bad], 3)
    with pytest.raises(ValueError, match="`perm` must hold finite integers"):
        chain(2).permuted([0.0, bad])


@pytest.mark.parametrize("senders, receivers, n_node, match", [
    ([2**63], [0], 3, r"`senders` must lie in \[0, n_node - 1\], got 9223372036854775808"),
    ([0], [2**63], 3, r"`receivers` must lie in \[0, n_node - 1\], got 9223372036854775808"),
    ([2.0**63], [0], 3, r"`senders` must lie in \[0, n_node - 1\], got 9223372036854775808"),
    ([2**70], [0], 3, r"`senders` must lie in \[0, n_node - 1\], got 1180591620717411303424"),
    ([0], [1], 2**63, r"`n_node` must lie in \[1, 2147483648\], got 9223372036854775808"),
])
def test_an_index_beyond_int64_is_reported_as_given_not_wrapped(senders, receivers, n_node, match):
    """Issue 22: a Graph index of 2**63 was reported as -9223372036854775808 (wrapped by the int64 cast)."""
    with pytest.raises(ValueError, match=match):
        Graph(senders, receivers, n_node)


@pytest.mark.parametrize("nx, ny", [(1, 1), (1, 4), (3, 3), (5, 2)])
def test_grid_links_exactly_the_cells_one_step_apart_both_ways(nx, ny):
    from gnnmpc_lite.gnn.graph import grid

    g = grid(nx, ny)
    cells = [(c % nx, c // nx) for c in range(nx * ny)]
    want = {(a, b) for a in range(nx * ny) for b in range(nx * ny)
            if abs(cells[a][0] - cells[b][0]) + abs(cells[a][1] - cells[b][1]) == 1}
    assert set(zip(g.senders.tolist(), g.receivers.tolist())) == want and g.n_edge == len(want)
    assert g.max_degree == max((sum(b == a for _, b in want) for a in range(nx * ny)), default=0)


def test_grid_in_another_node_order_is_the_permuted_grid_and_bad_arguments_are_refused():
    from gnnmpc_lite.gnn.graph import grid

    order = np.random.default_rng(0).permutation(12)
    g, plain = grid(4, 3, order), grid(4, 3)
    node = np.argsort(order)  # cell -> node
    assert {(int(s), int(r)) for s, r in zip(g.senders, g.receivers)} == \
        {(int(node[s]), int(node[r])) for s, r in zip(plain.senders, plain.receivers)}
    with pytest.raises(ValueError, match=r"`order` must be a permutation of range\(12\)"):
        grid(4, 3, [0] * 12)
    with pytest.raises(ValueError, match="`ny` must be >= 1, got 0"):
        grid(3, 0)
    with pytest.raises(TypeError, match="`nx` must be an int, got float"):
        grid(3.0, 3)
