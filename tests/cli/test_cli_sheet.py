"""The sheet from the command line: ``track``, ``collect`` and ``train`` with a shipped sheet plant file, and the
shipped sheet model's transfer to a sheet four times larger than any it was trained on."""

import json
import re
from pathlib import Path

import numpy as np
import pytest

from gnnmpc_lite.cli import main

pytest.importorskip("mujoco")

PLANTS = Path(__file__).resolve().parents[2] / "data" / "plants"


def test_track_on_the_shipped_32x32_sheet(tmp_path, capsys):  # 250 steps at M = 1024: a few seconds
    out = tmp_path / "s.json"
    assert main(["track", "--plant", str(PLANTS / "sheet_32x32.json"), "--seconds", "1.5", "--settle", "1.0",
                 "--json", str(out)]) == 0
    cap = capsys.readouterr()
    s = json.loads(out.read_text())
    assert s["nodes"] == 1024 and s["step"] == "fast" and s["qp_failures"] == 0
    assert 0.5 < s["reference_mm"] < 1.0  # 0.4 of the sheet's reach (about 1.8 mm)
    assert s["mean_error_mm"] < 0.05 * s["reference_mm"], s["mean_error_mm"]
    assert s["period_median_ms"] > 0 and s["periods"] == 150
    assert "on M=1024 nodes" in cap.err


def test_collect_and_train_take_a_sheet_plant_file(tmp_path, capsys):
    data, model = tmp_path / "d.npz", tmp_path / "m.npz"
    plant = str(PLANTS / "sheet_5x5.json")
    assert main(["collect", "--plant", plant, "--n-traj", "2", "--seconds", "1.2", "--out", str(data)]) == 0
    assert main(["train", "--plant", plant, "--data", str(data), "--epochs", "1", "--out", str(model)]) == 0
    from gnnmpc_lite.io import load_model
    from gnnmpc_lite.sim.description import load_plant

    m, p = load_model(model), load_plant(plant)
    assert m.graph.n_node == 25 and m.nu == 4 and m.graph.max_degree == 4
    np.testing.assert_array_equal(m.graph.senders, p.graph.senders)  # the sheet's grid, not a chain
    capsys.readouterr()
    assert main(["evaluate", "--plant", plant, "--data", str(data)]) == 0  # without --model: the sheet's model
    row = next(line for line in capsys.readouterr().out.splitlines() if line.startswith("sheet_gnn.npz"))
    assert row.split()[1] == "GNN" and int(row.split()[2]) == 2 and 0 < float(row.split()[3]) < 1.0  # mm


@pytest.mark.parametrize("argv, match", [
    (["--nodes", "30"], r"the number of nodes can be set only for a family generator .* this plant's model is 'sheet'"),
    (["--model", "data/trunk_gnn.npz"], r"trunk_gnn.npz is a gnn model on M=4 nodes but the plant has M=25"),
    (["--model", "data/local_trunk_gnn.npz"], r"a family GNN moves only onto a member of the local trunk family"),
])
def test_what_cannot_run_on_a_sheet_is_refused_by_name(capsys, argv, match, monkeypatch):
    monkeypatch.chdir(PLANTS.parents[1])
    assert main(["track", "--seconds", "0.1", "--plant", str(PLANTS / "sheet_5x5.json"), *argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith("gnnmpc-lite track: error:") and re.search(match, err), err


def test_shipped_sheet_model_transfers_to_a_20x20_sheet():
    """Trained on sheets of at most 100 nodes: on 400 nodes (MuJoCo, a seed never used in training or in the stored
    evaluation) the 1 s open-loop error of the centre is under a fifth of the no-motion error, and the rest
    linearization is stable; the registry picks the model and moves it onto the sheet's grid."""
    from gnnmpc_lite.registry import default_model, load_any
    from gnnmpc_lite.sim.excitation import quasi_periodic
    from gnnmpc_lite.sim.sheet_family import SHEET_MODEL, rest_states, sheet
    from gnnmpc_lite.train.stability import sparse_spectral_radius

    plant = sheet(20, 20)
    assert default_model(plant) == SHEET_MODEL
    model = load_any(SHEET_MODEL, plant)
    assert model.graph.n_node == 400 and np.array_equal(model.graph.senders, plant.graph.senders)
    lin = model.linearize(rest_states(20, 20)[None], np.zeros((1, 4)))
    assert sparse_spectral_radius(lin.sparse_A(0), dense_max=600) <= 1 + 1e-3
    us = quasi_periodic(100, plant.dt, plant.u_min, plant.u_max, 424242)
    xs = np.array([plant.reset()] + [plant.step(u) for u in us])
    pred = model.rollout(xs[0], us)
    err = np.sqrt(np.mean(np.sum((pred[1:, -1, :3] - xs[1:, -1, :3]) ** 2, axis=-1)))
    still = np.sqrt(np.mean(np.sum((xs[1:, -1, :3] - xs[0, -1, :3]) ** 2, axis=-1)))
    assert err <= 0.2 * still, (err, still)
