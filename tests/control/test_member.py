"""The local family's tuning and reference for any member (gnnmpc_lite.control.member): scaled to the reference's
size, which is a fraction of the member's reach."""

import numpy as np
import pytest

from gnnmpc_lite.control.member import (BOX_HALF, Q_VEL_TOTAL, RADIUS_FRACTION, member_controller, member_lift,
                                        member_radius, member_reference, reference_size)
from gnnmpc_lite.control.options import EXACT, FAST
from gnnmpc_lite.control.tracking import PLAIN_TUNING

pytest.importorskip("mujoco")


@pytest.fixture(scope="module")
def member():
    from gnnmpc_lite.sim.local_family import family_model, local_trunk

    return local_trunk(40), family_model(40)


def test_the_radius_is_a_fraction_of_the_reach_and_the_same_from_30_discs_on():
    from gnnmpc_lite.sim.workspace import member_reach

    reach = member_reach(40)
    assert 1e-3 < reach < 3e-3  # about 1.9 mm: the foundation holds the discs
    assert member_radius(40) == RADIUS_FRACTION * reach == member_radius(1000)  # measured on 30 discs
    assert member_radius(40, 0.2) == pytest.approx(0.5 * member_radius(40))
    with pytest.raises(ValueError, match=r"radius fraction of the reach must be in \(0, 1\], got 1.5"):
        member_radius(40, 1.5)


@pytest.mark.parametrize("shape", ["circle", "figure8", "step"])
def test_the_reference_has_its_size_and_lies_on_the_members_surface(member, shape):
    plant, _ = member
    R = member_radius(40)
    ref = member_reference(shape, plant, R, 4.0, 2.0)
    tip = plant.rest_state()[-1, :3]
    assert reference_size(ref, plant.rest_state()) == pytest.approx(R, rel=1e-9)
    d2 = np.sum((ref.x[:, -1, :2] - tip[:2]) ** 2, axis=1)
    np.testing.assert_allclose(ref.x[:, -1, 2] - tip[2], member_lift(40, R) * d2, atol=1e-15)
    assert 0.02 * R < member_lift(40, R) * R ** 2 < 0.2 * R  # the rise at the radius: ~5 % of it


def test_the_controller_scales_the_trunk_tuning_to_the_reference(member):
    plant, model = member
    R = member_radius(40)
    ref = member_reference("circle", plant, R, 4.0, 1.0)
    ctrl = member_controller(model, plant, ref, FAST)
    ocp = ctrl.ocp
    q_pos = PLAIN_TUNING["q_pos"] * (0.02 / R) ** 2
    assert ocp.Q[0, -1, 0, 0] == pytest.approx(q_pos)
    np.testing.assert_allclose(ocp.Q[0, 0, 3:, 3:], (Q_VEL_TOTAL / 40) * np.eye(3))
    (box,) = ocp.state_constraints
    assert box.node == 39
    np.testing.assert_allclose(box.d[:3] - plant.rest_state()[-1, :3], np.array(BOX_HALF) * R)
    assert ctrl.options == FAST
    explicit = member_controller(model, plant, ref, EXACT, 2 * R, r=1e-5)  # size given, tuning replaced
    assert explicit.ocp.Q[0, -1, 0, 0] == pytest.approx(q_pos / 4)
    np.testing.assert_allclose(explicit.ocp.R, 1e-5 / PLAIN_TUNING["r"] * np.asarray(ocp.R))


def test_a_reference_that_never_leaves_the_rest_tip_needs_its_size(member):
    from gnnmpc_lite.control.references import rest

    plant, model = member
    with pytest.raises(ValueError, match="never leaves the rest tip needs `radius=`"):
        member_controller(model, plant, rest(plant=plant, seconds=1.0, base=np.zeros(3)))
