"""The sheet family: its physics against the stated law (an independent oracle), locality, O(M) structure, node
order and attributes, plant files, and the shipped model's transfer."""

import json
from collections import deque

import mujoco
import numpy as np
import pytest

from gnnmpc_lite.gnn.graph import grid
from gnnmpc_lite.sim.description import load_plant
from gnnmpc_lite.sim.sheet_family import (PULLS, SheetParams, actuated_cells, centre, family_dims, input_map,
                                   is_sheet_member, node_attributes, node_order, rest_states, sheet, sheet_mjcf,
                                   sheet_model)


def _model(nx, ny, p=None):
    return mujoco.MjModel.from_xml_string(sheet_mjcf(nx, ny, p))


def _random_state(mm, d, rng, scale=2e-3):
    mujoco.mj_resetData(mm, d)
    d.qpos[:] = rng.normal(scale=scale, size=mm.nq)  # slide joints only: qpos = displacement from the body's place
    d.qvel[:] = rng.normal(scale=10 * scale, size=mm.nv)


def _hops(nx, ny, cell):
    """Grid distance of every cell (row-major) from ``cell``, by breadth-first search on the links."""
    dist = np.full(nx * ny, -1)
    dist[cell], queue = 0, deque([cell])
    while queue:
        c = queue.popleft()
        i, j = c % nx, c // nx
        for a, b in ((i + 1, j), (i - 1, j), (i, j + 1), (i, j - 1)):
            if 0 <= a < nx and 0 <= b < ny and dist[b * nx + a] < 0:
                dist[b * nx + a] = dist[c] + 1
                queue.append(b * nx + a)
    return dist


def test_accelerations_follow_the_stated_law():
    """Oracle: m a = -k sum_j (p_i - p_j) - k_f (p_i - pbar_i) - c_f v_i + the cables' T (anchor - p)/|anchor - p|,
    written here from the module's law (the edge tethers' anchors outward by k ell / k_f), against MuJoCo's qacc."""
    nx, ny, p, rng = 5, 4, SheetParams(), np.random.default_rng(0)
    mm = _model(nx, ny, p)
    d = mujoco.MjData(mm)
    _random_state(mm, d, rng)
    u = rng.uniform(-p.u_max, p.u_max, 4)
    d.ctrl[:] = input_map() @ u
    mujoco.mj_forward(mm, d)
    cells = np.array([(i, j) for j in range(ny) for i in range(nx)])
    bar = np.column_stack([p.spacing * cells, np.zeros(len(cells))])
    pos, vel = bar + d.qpos.reshape(-1, 3), d.qvel.reshape(-1, 3)
    f = -p.foundation_damping * vel - p.foundation_stiffness * (pos - bar)
    for c, (i, j) in enumerate(cells):  # the missing links' tension, carried by the edge tethers
        f[c, 0] -= p.link_stiffness * p.spacing * (int(i == 0) - int(i == nx - 1))
        f[c, 1] -= p.link_stiffness * p.spacing * (int(j == 0) - int(j == ny - 1))
        for a, b in ((i + 1, j), (i - 1, j), (i, j + 1), (i, j - 1)):
            if 0 <= a < nx and 0 <= b < ny:
                f[c] -= p.link_stiffness * (pos[c] - pos[b * nx + a])
    for k, (i, j) in enumerate(actuated_cells(nx, ny)):
        c, axis = j * nx + i, PULLS[k][2]
        for sign in (1.0, -1.0):
            anchor = bar[c].copy()
            anchor[axis] += sign * p.anchor_distance
            r = anchor - pos[c]
            f[c] += (p.pretension + sign * u[k]) * r / np.linalg.norm(r)
    np.testing.assert_allclose(d.qacc.reshape(-1, 3), f / p.disc_mass, rtol=1e-9, atol=1e-12)


def test_a_discs_acceleration_and_next_state_depend_only_on_its_neighbours():
    """Assumption 1 on MuJoCo's accelerations and on the sampled map (one Euler step per period): perturbing disc
    ``j`` changes nothing two or more links away, and it does change its neighbours."""
    nx, ny, rng = 6, 5, np.random.default_rng(1)
    mm = _model(nx, ny)
    d = mujoco.MjData(mm)
    _random_state(mm, d, rng)
    d.ctrl[:] = input_map() @ rng.uniform(-0.1, 0.1, 4)
    for j in (0, 8, 14):  # a corner, an interior disc, an edge disc
        far, near = _hops(nx, ny, j) >= 2, _hops(nx, ny, j) == 1
        runs = []
        for bump in (0.0, 1.0):
            d2 = mujoco.MjData(mm)
            d2.qpos[:], d2.qvel[:], d2.ctrl[:] = d.qpos, d.qvel, d.ctrl
            d2.qpos[3 * j:3 * j + 3] += bump * 1e-3
            d2.qvel[3 * j:3 * j + 3] += bump * 1e-1
            mujoco.mj_forward(mm, d2)
            acc = d2.qacc.reshape(-1, 3).copy()
            mujoco.mj_step(mm, d2)
            runs.append((acc, np.hstack([d2.qpos.reshape(-1, 3), d2.qvel.reshape(-1, 3)])))
        (a0, x0), (a1, x1) = runs
        np.testing.assert_allclose(a1[far], a0[far], rtol=0, atol=1e-12)
        np.testing.assert_allclose(x1[far], x0[far], rtol=0, atol=1e-15)
        assert np.abs(a1[near] - a0[near]).min() > 1e-3 and np.abs(x1[near] - x0[near]).max() > 1e-7


def test_mass_matrix_is_diagonal_and_the_model_grows_linearly():
    for nx, ny in ((3, 3), (8, 5)):
        mm = _model(nx, ny)
        m = nx * ny
        assert mm.nv == 3 * m and mm.nM == 6 * m and mm.neq == 0  # one 3x3 block per disc, nothing across
        links = (nx - 1) * ny + nx * (ny - 1)
        assert mm.ntendon == links + 8 and mm.nu == 8  # one spring per link, two cables per pulled disc
        d = mujoco.MjData(mm)
        mujoco.mj_forward(mm, d)
        M = np.zeros((mm.nv, mm.nv))
        col = np.zeros(mm.nv)
        for i in range(mm.nv):
            mujoco.mj_mulM(mm, d, col, np.eye(mm.nv)[i])
            M[:, i] = col
        np.testing.assert_array_equal(M, np.diag(np.diag(M)))


@pytest.mark.parametrize("nx, ny", [(3, 3), (4, 7), (10, 10)])
def test_the_flat_grid_is_an_exact_equilibrium_at_zero_input(nx, ny):
    plant = sheet(nx, ny)
    x0 = plant.reset()
    np.testing.assert_allclose(x0, rest_states(nx, ny), atol=1e-15)
    for _ in range(20):
        x = plant.step(np.zeros(4))
    np.testing.assert_allclose(x, x0, atol=1e-12)
    assert plant.nu == 4 and np.all(plant.u_max == SheetParams().u_max) and np.all(plant.u_min == -plant.u_max)


def test_node_order_graph_and_attributes():
    """Node M-1 is the centre; the graph is the grid in node order and links exactly the discs a spring joins; the
    attributes mark the four pulled discs, the centre's neighbours, in input order."""
    nx, ny = 6, 5
    plant = sheet(nx, ny)
    order = node_order(nx, ny)
    ci, cj = centre(nx, ny)
    assert order[-1] == cj * nx + ci and sorted(order) == list(range(nx * ny))
    mm = plant.model
    springs = set()
    for t in range(mm.ntendon):
        name = mujoco.mj_id2name(mm, mujoco.mjtObj.mjOBJ_TENDON, t)
        if name.startswith("link_"):
            a, b = name[5:].split("_d_")
            ia, ja = (int(v) for v in a.split("_")[1:])
            ib, jb = (int(v) for v in b.split("_"))
            springs.add(frozenset((ja * nx + ia, jb * nx + ib)))
    g = plant.graph
    edges = {frozenset((order[s], order[r])) for s, r in zip(g.senders, g.receivers)}
    assert edges == springs and g.n_edge == 2 * len(springs) and g.max_degree == 4
    attr = node_attributes(nx, ny)
    assert attr.shape == (nx * ny, 4) and attr.sum() == 4 and np.all(attr.sum(axis=0) == 1)
    for k, (i, j) in enumerate(actuated_cells(nx, ny)):
        node = int(np.flatnonzero(order == j * nx + i)[0])
        assert attr[node, k] == 1 and abs(i - ci) + abs(j - cj) == 1
    np.testing.assert_allclose(plant.rest_state(), rest_states(nx, ny), atol=1e-15)
    assert is_sheet_member(plant) and plant.base_position[2] > 0 and np.allclose(plant.base_orientation, np.eye(3))


def test_inputs_pull_the_centre_along_their_axes():
    plant = sheet(7, 7)
    x0 = plant.reset()
    for k, axis in ((0, 0), (2, 1)):  # the east pull moves the centre along +x, the north pull along +y
        plant.reset()
        u = np.zeros(4)
        u[k] = plant.u_max[k]
        for _ in range(30):
            x = plant.step(u)
        move = x[-1, :3] - x0[-1, :3]
        assert move[axis] > 1e-4 and abs(move[1 - axis]) < 1e-9 * move[axis] + 1e-15 and move[2] == 0.0


def test_plant_files_and_their_errors(tmp_path):
    plant = load_plant("data/plants/sheet_5x5.json")
    assert plant.n_node == 25 and plant.nu == 4 and plant.sheet_shape == (5, 5) and is_sheet_member(plant)
    base = {"format": "gnnmpc-lite/plant", "version": 1, "model": {"generator": "sheet", "args": {"nx": 4}}}
    path = tmp_path / "p.json"
    path.write_text(json.dumps(base))
    assert load_plant(path).sheet_shape == (4, 4)
    for args, err in (({"nx": 2}, r"model\.args\.nx.*\[3, 32\]"), ({"nx": 4, "ny": 40}, r"model\.args\.ny"),
                      ({"ny": 4}, r"must hold \"nx\""), ({"nx": 4, "stiffness": 1.0}, r"unknown key.*stiffness"),
                      ({"nx": 4, "u_max": 0.5}, r"u_max <= pretension")):
        path.write_text(json.dumps(dict(base, model={"generator": "sheet", "args": args})))
        with pytest.raises(ValueError, match=err):
            load_plant(path)


@pytest.mark.parametrize("bad, err", [(dict(spacing=0.0), "spacing"), (dict(disc_mass=float("nan")), "disc_mass"),
                                      (dict(link_stiffness=True), "link_stiffness")])
def test_bad_parameters_and_sizes_are_refused_by_name(bad, err):
    with pytest.raises(ValueError, match=err):
        SheetParams(**bad)
    with pytest.raises(ValueError, match=r"`nx` must be an int in \[3, 32\], got 33"):
        sheet_mjcf(33, 4)
    with pytest.raises(TypeError, match="SheetParams"):
        rest_states(4, 4, params=object())


def test_a_sheet_model_moves_onto_any_sheet_and_is_recognised():
    from gnnmpc_lite import GNNConfig, GNNDynamics

    cfg = GNNConfig(psi_hidden=(8,), msg_dim=4, phi_hidden=(8,), attr_dim=4, rest_offset=True, attr_input=True)
    model = GNNDynamics.init(grid(4, 4, node_order(4, 4)), 4, 0.01, cfg, seed=0, node_attr=node_attributes(4, 4),
                             node_rest=rest_states(4, 4))
    assert family_dims(model) == (4, 4)
    big = sheet_model(model, 9, 6)
    assert family_dims(big) == (9, 6) and big.graph.n_node == 54
    np.testing.assert_array_equal(big.node_attr, node_attributes(9, 6))
    wrong = model.on_graph(grid(4, 4), node_attributes(4, 4), rest_states(4, 4))  # the grid without the centre last
    assert family_dims(wrong) is None


def test_a_sheet_models_linearization_matches_finite_differences_on_the_grid():
    """Degree-4 aggregation, attribute-gated inputs and rest offsets: A and B against central differences."""
    from gnnmpc_lite import GNNConfig, GNNDynamics

    nx, ny, rng = 4, 3, np.random.default_rng(4)
    cfg = GNNConfig(psi_hidden=(16,), msg_dim=8, phi_hidden=(16, 16), attr_dim=4, rest_offset=True, attr_input=True)
    model = GNNDynamics.init(grid(nx, ny, node_order(nx, ny)), 4, 0.01, cfg, seed=1,
                             node_attr=node_attributes(nx, ny), node_rest=rest_states(nx, ny))
    M = nx * ny
    x = rest_states(nx, ny) + rng.normal(scale=0.05, size=(M, 6))
    u = rng.normal(scale=0.5, size=4)
    lin = model.linearize(x[None], u[None])
    eps = 1e-6
    f = lambda z: model.step(z.reshape(M, 6), u).ravel()  # noqa: E731
    fd = np.stack([(f(x.ravel() + eps * e) - f(x.ravel() - eps * e)) / (2 * eps) for e in np.eye(6 * M)], axis=1)
    np.testing.assert_allclose(lin.sparse_A(0).toarray(), fd, atol=1e-6)
    fdu = np.stack([(model.step(x, u + eps * e) - model.step(x, u - eps * e)).ravel() / (2 * eps)
                    for e in np.eye(4)], axis=1)
    np.testing.assert_allclose(lin.B[0].reshape(6 * M, 4), fdu, atol=1e-6)
