"""The registry's door: a model moved onto a plant's graph (a family GNN onto a member of any size), and the
models that cannot be moved refused by name with what was expected and what was given."""

import numpy as np
import pytest

from gnnmpc_lite.data import DATA_DIR, DEFAULT_MODEL
from gnnmpc_lite.registry import default_model, load_any, on_plant
from gnnmpc_lite.sim.local_family import FAMILY_MODEL, is_family_model, is_member, node_attributes

pytest.importorskip("mujoco")


@pytest.fixture(scope="module")
def member50():
    from gnnmpc_lite.sim.local_family import local_trunk

    return local_trunk(50)


def test_the_family_model_moves_onto_a_member_of_any_size(member50):
    model = load_any(FAMILY_MODEL, member50)
    assert model.graph.n_node == 50 and is_family_model(model)
    np.testing.assert_array_equal(model.node_attr, node_attributes(50))
    np.testing.assert_array_equal(model.node_rest, member50.rest_states)
    x = member50.rest_state()
    assert model.step(x, np.zeros(6)).shape == (50, 6)
    same = load_any(FAMILY_MODEL)
    assert on_plant(same, type("P", (), {"n_node": 30})()) is same  # already on the plant's size: as it is


def test_the_default_model_follows_the_plant(member50):
    from gnnmpc_lite.sim.trunk import TrunkSim

    assert default_model(member50) == FAMILY_MODEL and is_member(member50)
    assert default_model(TrunkSim()) == DEFAULT_MODEL and not is_member(TrunkSim())
    assert default_model() == DEFAULT_MODEL


@pytest.mark.parametrize("path, match", [
    (DEFAULT_MODEL, r"is a gnn model on M=4 nodes but the plant has M=50: it cannot be moved, its node attributes "
                    r"are not the local trunk family's \(expected .*attr_dim 11, 8 or 18.*got attr_dim=0"),
    (DATA_DIR / "trunk_mlp.npz", r"is a mlp model on M=4 nodes but the plant has M=50: only a family GNN"),
    (DATA_DIR / "trunk_koopman.npz", r"is a koopman model on M=4 nodes but the plant has M=50"),
])
def test_a_model_that_cannot_be_moved_is_refused_by_name(member50, path, match):
    with pytest.raises(ValueError, match=match) as exc:
        load_any(path, member50)
    assert path.name in str(exc.value)


def test_a_family_model_is_not_moved_onto_a_plant_outside_the_family():
    from gnnmpc_lite.sim.serial_family import trunk_family

    plant = trunk_family(6)
    with pytest.raises(ValueError, match=r"on M=30 nodes but the plant has M=6: a family GNN moves only onto a "
                                         r"member of the local trunk family"):
        load_any(FAMILY_MODEL, plant)
