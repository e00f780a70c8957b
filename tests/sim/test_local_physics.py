"""Members of the local trunk family with other physics: the tip mass, randomised draws, physics attributes, and the
family-physics benchmark on one changed member. Oracles: MuJoCo's own compiled masses, the nominal MJCF text and
fingerprint, the stated ranges, and the model's predictions before widening."""

import math

import numpy as np
import pytest

from gnnmpc_lite.io import load_model, load_plant_stamp
from gnnmpc_lite.fingerprint import plant_fingerprint
from gnnmpc_lite.sim.local_family import (FAMILY_MODEL, N_ATTR, N_ATTR_PHYS, PHYSICS_FIELDS, LocalTrunkParams,
                                          is_family_model, local_trunk_mjcf, member_model, node_attributes,
                                          physics_attributes, rest_states)
from gnnmpc_lite.sim.local_physics import (LOG_UNIFORM, RANGES, is_physics_model, randomized_params,
                                           with_physics_attributes)

mujoco = pytest.importorskip("mujoco")


def _masses(params, m=6):
    model = mujoco.MjModel.from_xml_string(local_trunk_mjcf(m, params))
    ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"disc_{k}") for k in range(m)]
    return model.body_mass[ids], model.body_inertia[ids]


def test_tip_mass_factor_scales_only_the_tip_body_in_mujoco():
    mass, inertia = _masses(LocalTrunkParams(tip_mass_factor=5.0))
    nominal_mass, nominal_inertia = _masses(LocalTrunkParams())
    np.testing.assert_allclose(mass[:-1], 0.5)
    assert mass[-1] == pytest.approx(2.5)
    np.testing.assert_allclose(inertia[-1], 5.0 * nominal_inertia[-1])
    np.testing.assert_array_equal(inertia[:-1], nominal_inertia[:-1])
    np.testing.assert_allclose(nominal_mass, 0.5)
    for bad in (0.0, -1.0, math.nan, True):
        with pytest.raises(ValueError, match="tip_mass_factor"):
            LocalTrunkParams(tip_mass_factor=bad)


def test_default_member_is_unchanged_text_and_fingerprint():
    # every disc (the tip too) has the nominal mass literally, and the family's fingerprint is the one the shipped
    # model was stamped with before the tip-mass field existed
    text = local_trunk_mjcf(7)
    assert text.count('mass="0.5"') == 7 and local_trunk_mjcf(7, LocalTrunkParams(tip_mass_factor=1.0)) == text
    stamp = load_plant_stamp(FAMILY_MODEL)
    assert plant_fingerprint("data/plants/local_trunk_30.json").fingerprint == stamp.fingerprint


def test_randomized_params_reproducible_and_within_ranges():
    assert randomized_params((0, 3, 30)) == randomized_params((0, 3, 30))
    assert randomized_params((0, 3, 30)) != randomized_params((0, 4, 30))
    nominal = LocalTrunkParams()
    draws = [randomized_params(s) for s in range(300)]
    for name, (lo, hi) in RANGES.items():
        f = np.array([getattr(p, name) / getattr(nominal, name) for p in draws])
        assert np.all((f >= lo) & (f <= hi)), name
        # the draws span the range (not stuck at the nominal value)
        assert f.min() < lo + 0.1 * (hi - lo) and f.max() > hi - 0.1 * (hi - lo), name
        if name in LOG_UNIFORM:
            assert np.median(f) == pytest.approx(math.sqrt(lo * hi), rel=0.15)
    for p in draws[:5]:  # the rest is nominal
        assert (p.link_length, p.pretension, p.u_max, p.timestep) == (nominal.link_length, nominal.pretension,
                                                                      nominal.u_max, nominal.timestep)
    assert randomized_params(1, ranges={"shear_stiffness": (2.0, 2.0)}).shear_stiffness == pytest.approx(100.0)
    with pytest.raises(ValueError, match="may hold"):
        randomized_params(0, ranges={"link_length": (1.0, 2.0)})
    with pytest.raises(ValueError, match="low <= high"):
        randomized_params(0, ranges={"disc_mass": (2.0, 1.0)})
    with pytest.raises(TypeError, match="LocalTrunkParams"):
        randomized_params(0, base={"disc_mass": 1.0})


def test_physics_attributes_are_log_ratios_zero_at_nominal():
    np.testing.assert_array_equal(physics_attributes(5), np.zeros((5, len(PHYSICS_FIELDS))))
    p = LocalTrunkParams(backbone_stiffness=1500.0, disc_mass=0.6, tip_mass_factor=5.0)
    a = physics_attributes(5, p)
    col = {name: a[:, i] for i, name in enumerate(PHYSICS_FIELDS)}
    np.testing.assert_allclose(col["backbone_stiffness"], math.log(1.5))
    np.testing.assert_allclose(col["disc_mass"][:-1], math.log(1.2))
    assert col["disc_mass"][-1] == pytest.approx(math.log(6.0))
    np.testing.assert_array_equal(col["shear_damping"], 0.0)
    full = node_attributes(5, N_ATTR_PHYS, p)
    np.testing.assert_array_equal(full[:, :N_ATTR], node_attributes(5))
    np.testing.assert_array_equal(full[:, N_ATTR:], a)


def test_widened_model_predicts_as_before_on_nominal_and_moves_with_params():
    base = load_model(FAMILY_MODEL)
    wide = with_physics_attributes(base)
    assert is_physics_model(wide) and not is_physics_model(base) and is_family_model(wide)
    m = 12
    a, b = member_model(base, m), member_model(wide, m)
    rng = np.random.default_rng(0)
    x0 = rest_states(m) + 1e-4 * rng.normal(size=(m, 6))
    us = rng.uniform(-0.1, 0.1, (15, 6))
    np.testing.assert_array_equal(a.rollout(x0, us), b.rollout(x0, us))
    p = LocalTrunkParams(shear_stiffness=75.0)
    c = member_model(wide, m, p)
    np.testing.assert_array_equal(c.node_attr[:, N_ATTR:], physics_attributes(m, p))
    np.testing.assert_array_equal(c.rollout(x0, us), a.rollout(x0, us))  # zero weights: the attributes do nothing
    # a trained physics model reacts to them: give the shear-stiffness row a weight and only the changed member moves
    row = 6 + c.psi.n_out + 6 + N_ATTR + PHYSICS_FIELDS.index("shear_stiffness")
    c.phi.weights[0][row] += 1.0
    c.params_changed()
    assert np.abs(c.rollout(x0, us) - a.rollout(x0, us)).max() > 1e-9
    with pytest.raises(ValueError, match="N_ATTR"):
        with_physics_attributes(wide)


def test_on_plant_gives_a_physics_model_the_members_params():
    from gnnmpc_lite.registry import on_plant
    from gnnmpc_lite.sim.local_family import local_trunk

    wide = with_physics_attributes(load_model(FAMILY_MODEL))  # on the 30-disc chain
    p = LocalTrunkParams(tip_mass_factor=2.0)
    moved = on_plant(wide, local_trunk(30, p))  # same M: moved anyway, for the member's physics
    np.testing.assert_array_equal(moved.node_attr[:, N_ATTR:], physics_attributes(30, p))
    base = load_model(FAMILY_MODEL)
    assert on_plant(base, local_trunk(30, p)) is base  # a model without them is left as it is


def test_family_physics_benchmark_on_one_changed_member():
    from benchmarks import family_physics as bench

    us = bench.step_inputs(60, 0.01, -np.ones(2), np.ones(2), seed=3)
    assert us.shape == (60, 2) and len(np.unique(us[:25], axis=0)) == 1 and not np.array_equal(us[0], us[25])
    assert bench.case_params("stiff+50").backbone_stiffness == pytest.approx(1500.0)
    with pytest.raises(ValueError, match="unknown case"):
        bench.case_params("stiff+99")
    rows = bench.run(None, sizes=(30,), cases=("none", "stiff+50"), n_runs=1, seconds=1.0, settle=0.2, log=None)
    by = {r["case"]: r for r in rows}
    for r in rows:
        assert all(np.isfinite(r[k]) for k in ("qp_ratio", "steps_ratio", "mean_error_pct", "radius_mm"))
        assert r["qp_failures"] == 0 and r["qp_still_mm"] > 0.1  # the inputs move the tip
    # the shipped model is fitted to the nominal member: a 50 % stiffer member is predicted clearly worse
    assert by["stiff+50"]["qp_ratio"] > 2 * by["none"]["qp_ratio"]
    assert by["stiff+50"]["radius_mm"] < by["none"]["radius_mm"]  # the stiffer member reaches less


def test_family_physics_offset_free_closes_the_stiff_members_closed_loop_gap():
    """The disturbance estimate in the member controller (``--offset-free``) takes up what the nominal model gets
    wrong about a 50 % stiffer member: the closed-loop error falls well below the plain controller's (11.7 % against
    1.7 % of the radius over 2 s at M = 30 when measured)."""
    from benchmarks import family_physics as bench

    plain, of = (bench.run(None, sizes=(30,), cases=("stiff+50",), n_runs=1, seconds=2.0, settle=0.2, log=None,
                           offset_free=gain)[0] for gain in (None, 0.2))
    assert plain["qp_failures"] == 0 and of["qp_failures"] == 0
    assert of["mean_error_pct"] < 0.5 * plain["mean_error_pct"]
    with pytest.raises(SystemExit, match="--offset-free"):
        bench.main(["--offset-free", "1.5"])
