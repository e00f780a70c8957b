"""The plant fingerprint: equal for one plant however its description is written, different for another plant, and
a family's the same for every member size; a model file records it and the registry checks it."""

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from gnnmpc_lite.io import load_plant_stamp, load_report, save_model, update_model_file
from gnnmpc_lite.registry import PlantMismatchError, check_plant
from gnnmpc_lite.reports import PlantStamp, StabilityReport
from gnnmpc_lite.fingerprint import plant_fingerprint

ROOT = Path(__file__).resolve().parents[1]
PLANTS = ROOT / "data" / "plants"


def _write(path, **desc):
    path.write_text(json.dumps({"format": "gnnmpc-lite/plant", "version": 1, **desc}))
    return path


def test_the_builtin_trunk_and_its_description_file_have_one_fingerprint_whatever_the_cosmetics(tmp_path):
    from gnnmpc_lite.sim.mjcf import TrunkParams

    builtin = plant_fingerprint()
    assert plant_fingerprint(PLANTS / "trunk.json").fingerprint == builtin.fingerprint
    explicit = {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(TrunkParams()).items()}
    spelled = _write(tmp_path / "t.json", name="another name", description="words",
                     model={"generator": "trunk", "args": explicit}, n_node=4)
    assert plant_fingerprint(spelled).fingerprint == builtin.fingerprint  # the defaults written out
    field = next(k for k, v in explicit.items() if isinstance(v, float) and v > 0)
    heavier = _write(tmp_path / "h.json", model={"generator": "trunk", "args": {field: 1.5 * explicit[field]}})
    assert plant_fingerprint(heavier).fingerprint != builtin.fingerprint
    six = _write(tmp_path / "six.json", model={"generator": "trunk", "args": {}}, n_node=6)
    assert plant_fingerprint(six).fingerprint != builtin.fingerprint  # other nodes: another plant
    assert not builtin.family and len(builtin.fingerprint) == 16


def test_a_family_member_of_any_size_matches_and_another_family_does_not(tmp_path):
    from gnnmpc_lite.sim.local_family import LocalTrunkParams

    a, b = plant_fingerprint(PLANTS / "local_trunk_30.json"), plant_fingerprint(PLANTS / "local_trunk_1000.json")
    assert a.family and b.family and a.fingerprint == b.fingerprint
    field, value = next((k, v) for k, v in dataclasses.asdict(LocalTrunkParams()).items()
                        if isinstance(v, float) and v > 0)
    other = _write(tmp_path / "o.json", model={"generator": "local_trunk", "args": {"n_node": 30, field: 2 * value}})
    assert plant_fingerprint(other).fingerprint != a.fingerprint
    serial = plant_fingerprint(PLANTS / "trunk_family_20.json")
    assert serial.family and serial.fingerprint == plant_fingerprint(PLANTS / "trunk_family_100.json").fingerprint
    assert serial.fingerprint != a.fingerprint
    assert plant_fingerprint("hil").fingerprint not in {a.fingerprint, serial.fingerprint, plant_fingerprint().fingerprint}


def test_an_mjcf_plant_is_fingerprinted_by_its_file_its_includes_and_its_limits(tmp_path):
    (tmp_path / "part.xml").write_text("<mujoco><worldbody/></mujoco>")
    xml = tmp_path / "robot.xml"
    xml.write_text('<mujoco><include file="part.xml"/></mujoco>')
    desc = dict(model={"path": "robot.xml"}, nodes=["tip"], u_min=-3, u_max=3)
    first = plant_fingerprint(_write(tmp_path / "r.json", **desc))
    assert plant_fingerprint(_write(tmp_path / "r2.json", name="x", **{**desc, "u_min": -3.0})).fingerprint \
        == first.fingerprint  # 3 and 3.0 are one number; the name does not count
    assert plant_fingerprint(_write(tmp_path / "r3.json", **{**desc, "u_max": 6})).fingerprint != first.fingerprint
    (tmp_path / "part.xml").write_text("<mujoco><worldbody><body/></worldbody></mujoco>")
    assert plant_fingerprint(tmp_path / "r.json").fingerprint != first.fingerprint  # an include changed


def test_a_missing_model_file_is_reported_with_the_path_it_resolved_to(tmp_path, monkeypatch):
    from gnnmpc_lite.sim.description import load_plant

    (tmp_path / "robots").mkdir()
    _write(tmp_path / "robots" / "r.json", model={"path": "nope.xml"}, nodes=["tip"])
    monkeypatch.chdir(tmp_path)
    resolved = str((tmp_path / "robots" / "nope.xml").resolve())
    for build in (load_plant, plant_fingerprint):
        with pytest.raises(ValueError, match="model file not found") as exc:
            build("robots/r.json")
        assert resolved in str(exc.value) and "'nope.xml'" in str(exc.value)


def test_a_stamp_is_stored_beside_the_weights_and_storing_a_report_keeps_it(tmp_path):
    import gnnmpc_lite as gl

    model = gl.GNNDynamics.init(gl.chain(3), 2, 0.01, seed=1)
    stamp = plant_fingerprint()
    path = save_model(tmp_path / "m.npz", model, plant=stamp)
    assert load_plant_stamp(path) == stamp
    before = dict(np.load(path))
    report = StabilityReport(rho_rest=0.9, n_unstable_rest=0, data="d.npz (1 trajectories)", computed="2026-01-01")
    update_model_file(path, report=report)
    after = dict(np.load(path))
    assert load_report(path).to_json() == report.to_json() and load_plant_stamp(path) == stamp
    assert set(after) == set(before) | {"report"}
    assert all(after[k].tobytes() == before[k].tobytes() and after[k].dtype == before[k].dtype for k in before)
    with pytest.raises(TypeError, match="PlantStamp"):
        save_model(tmp_path / "x.npz", model, plant="ac9ace330e2d743a")
    with pytest.raises(ValueError, match="nothing to store"):
        update_model_file(path)


def test_a_baseline_is_stamped_with_its_arrays_unchanged_and_refuses_a_report(tmp_path):
    src = ROOT / "data" / "trunk_ssm_orth.npz"
    path = shutil.copy(src, tmp_path / "ssm.npz")
    hil = plant_fingerprint("hil")
    before = dict(np.load(path))
    update_model_file(path, plant=hil)
    after = dict(np.load(path))
    assert load_plant_stamp(path) == hil
    assert all(after[k].tobytes() == before[k].tobytes() for k in before if k != "plant")
    with pytest.raises(ValueError, match="only a GNN model file"):
        update_model_file(path, report=StabilityReport(rho_rest=0.9, n_unstable_rest=0))


def test_check_plant_passes_a_match_refuses_another_plant_and_warns_when_unknown_or_forced(tmp_path):
    import gnnmpc_lite as gl

    model = gl.GNNDynamics.init(gl.chain(3), 2, 0.01, seed=1)
    trunk, asl = plant_fingerprint(), plant_fingerprint(PLANTS / "asl_trunk.json")
    stamped = save_model(tmp_path / "s.npz", model, plant=trunk)
    bare = save_model(tmp_path / "b.npz", model)
    assert check_plant(stamped, trunk) is None
    with pytest.raises(PlantMismatchError, match="was trained on the built-in trunk") as exc:
        check_plant(stamped, asl)
    assert trunk.fingerprint in str(exc.value) and asl.fingerprint in str(exc.value) and "--force-plant" in str(exc.value)
    forced = check_plant(stamped, asl, force=True)
    assert forced.startswith("WARNING") and "used anyway" in forced
    unknown = check_plant(bare, trunk)
    assert unknown.startswith("WARNING") and "unknown" in unknown


@pytest.mark.parametrize("bad", ['{"fingerprint": "xyz", "plant": "p", "family": false}',
                                 '{"fingerprint": "0123456789abcdef", "plant": "p"}', '[1, 2]'])
def test_a_malformed_stamp_is_refused_by_name(bad):
    with pytest.raises(ValueError, match="fingerprint|plant stamp"):
        PlantStamp.from_json(bad)


def test_every_shipped_model_records_its_plant():
    """Metadata only (the predictions are bit-identical to the files before the stamp)."""
    expected = {"trunk_gnn": None, "trunk_gnn_onestep": None, "sheet_gnn": PLANTS / "sheet_10x10.json", "asl_trunk_gnn": PLANTS / "asl_trunk.json", "local_trunk_gnn": PLANTS / "local_trunk_30.json",
                "local_trunk_gnn_candidate": PLANTS / "local_trunk_100.json",
                **{f"hil_{k}": "hil" for k in ("gnn", "gnn_memory", "mlp", "koopman", "ssm_orth", "ssm_opt")},
                **{f"trunk_{k}": None for k in ("mlp", "koopman", "ssm_orth", "ssm_opt")}}
    for name, plant in expected.items():
        stamp = load_plant_stamp(ROOT / "data" / f"{name}.npz")
        assert stamp is not None and stamp.fingerprint == plant_fingerprint(plant).fingerprint, name


def test_a_baseline_saved_with_its_plant_records_it_and_a_dataset_names_its_plant(tmp_path):
    from gnnmpc_lite.baselines.files import load_baseline, save_baseline
    from gnnmpc_lite.fingerprint import dataset_plant

    model = load_baseline(ROOT / "data" / "trunk_ssm_orth.npz", "ssm")
    path = save_baseline(tmp_path / "s.npz", model, plant=plant_fingerprint("hil"))
    assert load_plant_stamp(path) == plant_fingerprint("hil")
    with pytest.raises(TypeError, match="PlantStamp"):
        save_baseline(tmp_path / "t.npz", model, plant="hil")
    stamp = plant_fingerprint(PLANTS / "asl_trunk.json")
    assert dataset_plant({"plant_stamp": dataclasses.asdict(stamp)}) == stamp  # what collect records
    assert dataset_plant({"plant": "TrunkSim()"}) == plant_fingerprint()  # a dataset from before the stamp
    assert dataset_plant({"plant": "robot.json"}) is None and dataset_plant({"plant_stamp": {"x": 1}}) is None


def test_the_hil_profile_accepts_a_model_of_the_trunk_it_wraps_with_a_note(tmp_path):
    """The hil profile wraps the built-in trunk: a model stamped with the built-in trunk runs on it with a note (its
    actuators and sensing are not in the model), while a model of another plant is still refused."""
    from gnnmpc_lite.registry import PlantMismatchError, check_plant
    from gnnmpc_lite.reports import PlantStamp
    from gnnmpc_lite.fingerprint import plant_fingerprint

    from gnnmpc_lite.data import DEFAULT_MODEL

    hil = plant_fingerprint("hil")
    assert hil.wraps == plant_fingerprint().fingerprint and hil.fingerprint != hil.wraps
    note = check_plant(DEFAULT_MODEL, hil)
    assert note is not None and note.startswith("note:") and "wraps" in note
    other = PlantStamp(fingerprint="0123456789abcdef", plant="another robot", wraps=hil.wraps)
    with pytest.raises(PlantMismatchError, match="another robot"):
        check_plant(DEFAULT_MODEL.with_name("asl_trunk_gnn.npz"), other)
    assert PlantStamp.from_json(hil.to_json()) == hil
    assert "wraps" not in plant_fingerprint().to_json()  # stamps without it keep their old form


def test_a_sheet_of_any_size_is_one_plant_and_its_shipped_model_matches():
    a, b = plant_fingerprint(PLANTS / "sheet_10x10.json"), plant_fingerprint(PLANTS / "sheet_32x32.json")
    assert a.family and a.fingerprint == b.fingerprint != plant_fingerprint().fingerprint
    assert check_plant(ROOT / "data" / "sheet_gnn.npz", b) is None
