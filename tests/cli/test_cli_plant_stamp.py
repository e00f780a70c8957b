"""The CLI checks the plant a model was trained on: ``track``, ``evaluate`` and ``report`` refuse another plant's
model (or use it, loudly, with ``--force-plant``), warn when a model records none, and ``report --stamp-plant``
records it without changing the predictions or writing into data/ unasked."""

import shutil
from pathlib import Path

import numpy as np
import pytest

from gnnmpc_lite.cli import main
from gnnmpc_lite.io import load_plant_stamp
from gnnmpc_lite.fingerprint import plant_fingerprint

pytest.importorskip("mujoco", reason="the plants need the `sim` extra (mujoco)")

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "data"


def test_track_refuses_a_model_of_another_plant_and_uses_it_loudly_when_forced(tmp_path, capsys):
    model = shutil.copy(DATA / "hil_mlp.npz", tmp_path / "hil_mlp.npz")  # trained on the hil profile
    short = ["--seconds", "0.05", "--settle", "0", "--model", str(model)]
    assert main(["track", *short]) == 2  # on the built-in trunk
    err = capsys.readouterr().err
    assert "was trained on hil" in err and "the built-in trunk" in err and "--force-plant" in err
    assert main(["track", *short, "--force-plant"]) == 0
    assert "WARNING" in capsys.readouterr().err


def test_an_unstamped_model_is_tracked_with_a_warning_that_its_plant_is_unknown(tmp_path, capsys):
    import gnnmpc_lite as gl
    from gnnmpc_lite.io import save_model

    path = save_model(tmp_path / "bare.npz", gl.GNNDynamics.init(gl.chain(4), 6, 0.01, seed=0))
    assert main(["track", "--seconds", "0.03", "--settle", "0", "--model", str(path)]) == 0
    err = capsys.readouterr().err
    assert "records no plant fingerprint" in err and "unknown" in err


def test_evaluate_and_report_check_the_plant_of_the_data(tmp_path, capsys):
    model = shutil.copy(DATA / "hil_gnn.npz", tmp_path / "hil_gnn.npz")
    # the shipped held-out set was collected on the built-in trunk: a hil model is refused on it
    assert main(["evaluate", "--model", str(model)]) == 2
    assert "was trained on hil" in capsys.readouterr().err
    assert main(["report", str(model), "--data", str(DATA / "trunk_eval.npz"), "--no-store"]) == 2
    assert "was trained on hil" in capsys.readouterr().err


def test_stamp_plant_records_the_plant_keeps_the_predictions_and_refuses_data_without_force(tmp_path, capsys):
    model = shutil.copy(DATA / "trunk_mlp.npz", tmp_path / "m.npz")
    assert main(["report", str(model), "--stamp-plant", str(DATA / "plants" / "asl_trunk.json")]) == 0
    assert load_plant_stamp(model) == plant_fingerprint(DATA / "plants" / "asl_trunk.json")
    before, after = np.load(DATA / "trunk_mlp.npz"), np.load(model)
    assert set(after.files) == set(before.files)
    assert all(after[k].tobytes() == before[k].tobytes() for k in before.files if k != "plant")
    assert main(["report", str(model), "--stamp-plant", "builtin"]) == 0
    assert load_plant_stamp(model) == plant_fingerprint()
    capsys.readouterr()
    folder = DATA.stat().st_mtime_ns
    assert main(["report", str(DATA / "trunk_mlp.npz"), "--stamp-plant", "hil"]) == 2
    assert "--force" in capsys.readouterr().err
    assert DATA.stat().st_mtime_ns == folder and load_plant_stamp(DATA / "trunk_mlp.npz") == plant_fingerprint()


def test_report_without_data_shows_the_stored_report_or_says_how_to_compute_one(tmp_path, capsys):
    from gnnmpc_lite.io import load_report

    assert main(["report", str(DATA / "asl_trunk_gnn.npz")]) == 0
    out = capsys.readouterr().out
    assert "stored stability report" in out and "plant: trained on data/plants/asl_trunk.json" in out
    assert all(line in out for line in load_report(DATA / "asl_trunk_gnn.npz").lines())
    assert f"fingerprint {plant_fingerprint(DATA / 'plants' / 'asl_trunk.json').fingerprint}" in out
    bare = shutil.copy(DATA / "hil_gnn.npz", tmp_path / "bare.npz")  # a GNN file without a report
    assert main(["report", str(bare)]) == 2
    assert "holds no stored stability report" in capsys.readouterr().err
    assert main(["report", str(DATA / "trunk_mlp.npz")]) == 2
    assert "only a GNN model file holds a stability report" in capsys.readouterr().err


def test_report_with_another_plant_is_refused_before_any_work(capsys):
    asl = DATA / "asl_trunk_gnn.npz"
    assert main(["report", str(asl), "--plant", str(DATA / "plants" / "trunk.json")]) == 2
    err = capsys.readouterr().err
    assert "was trained on data/plants/asl_trunk.json" in err and "--force-plant" in err
    assert main(["report", str(asl), "--plant", str(DATA / "plants" / "trunk.json"), "--force-plant"]) == 0
    out, err = capsys.readouterr()
    assert "WARNING" in err and "stored stability report" in out
