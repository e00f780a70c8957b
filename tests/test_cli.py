"""CLI: collect -> train -> evaluate on a tiny run, and errors reported as messages with exit code 2."""

import numpy as np
import pytest

from gnnmpc_lite.cli import main
from gnnmpc_lite.sim.excitation import excitation_signal
from gnnmpc_lite.data import load_dataset

pytest.importorskip("mujoco", reason="the trunk simulator needs the `sim` extra (mujoco)")


def test_collect_train_evaluate_round_trip(tmp_path, capsys):
    data, model = tmp_path / "d.npz", tmp_path / "m.npz"
    assert main(["collect", "--out", str(data), "--n-traj", "2", "--seconds", "1", "--seed", "3"]) == 0
    ds = load_dataset(data)
    assert ds.x.shape == (2, 101, 4, 6) and ds.seeds.tolist() == [3, 4]
    assert main(["train", "--data", str(data), "--out", str(model), "--epochs", "2"]) == 0
    out = capsys.readouterr().out
    assert out.count("epoch") >= 2 and "training time" in out
    assert (tmp_path / "m.history.csv").read_text().splitlines()[0] == "epoch,train_loss,val_loss,lr,elapsed_s"
    assert main(["evaluate", "--model", str(model), "--data", str(data)]) == 0
    row = capsys.readouterr().out.splitlines()[-1]
    assert row.startswith("m.npz") and "+-" in row


def test_errors_are_messages_not_tracebacks(tmp_path, capsys):
    assert main(["evaluate", "--model", str(tmp_path / "missing.npz")]) == 2
    assert "no such file" in capsys.readouterr().err


def test_excitation_kinds_stay_within_the_limits():
    lo, hi = -8 * np.ones(6), 8 * np.ones(6)
    for kind in ("random_walk", "quasi_periodic", "mixed"):
        u = excitation_signal(kind, 0.01, lo, hi)(500, np.random.default_rng(0))
        assert u.shape == (500, 6) and u.min() >= -8 and u.max() <= 8
        assert np.abs(np.diff(u, axis=0)).max() < 1.5  # smooth: no jumps beyond a knot's slope
