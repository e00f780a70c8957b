"""``gnnmpc-lite train``: the stability report is printed and stored; an unstable model is warned about on stderr."""

import dataclasses

import numpy as np

import gnnmpc_lite.train.stability as stability
from gnnmpc_lite.cli import main
from gnnmpc_lite.data import _save
from gnnmpc_lite.io import load_report


def _dataset(path, n_traj=4, steps=60, dt=0.05, seed=0):
    """A damped linear chain of 3 nodes under random inputs (no simulator needed)."""
    rng = np.random.default_rng(seed)
    x = np.zeros((n_traj, steps + 1, 3, 6))
    x[:, :, :, 2] = -np.arange(3)  # hanging at z = 0, -1, -2
    u = rng.uniform(-1, 1, (n_traj, steps, 2))
    for t in range(steps):
        p, v = x[:, t, :, :3], x[:, t, :, 3:]
        acc = -4.0 * (p - x[:, 0, :, :3]) - 0.8 * v
        acc[..., :2] += u[:, t, None, :]
        v2 = v + dt * acc
        x[:, t + 1] = np.concatenate([p + dt * v2, v2], axis=-1)
    _save(path, x, u, np.arange(n_traj), dt, {"kind": "test"})


def test_train_prints_and_stores_the_report(tmp_path, capsys):
    data, model = tmp_path / "d.npz", tmp_path / "m.npz"
    _dataset(data)
    assert main(["train", "--data", str(data), "--out", str(model), "--epochs", "2", "--rollout-steps", "3"]) == 0
    out = capsys.readouterr().out
    rep = load_report(model)
    assert rep is not None and rep.horizons_s == (0.5, 1.0) and rep.n_windows == (6, 3)  # 1 validation trajectory
    assert "stability report" in out and f"spectral radius at rest: {rep.rho_rest:.5f}" in out
    assert "open-loop EE RMSE over 1 s (3 windows)" in out


def test_train_warns_when_the_model_is_open_loop_unstable(tmp_path, capsys, monkeypatch):
    data, model = tmp_path / "d.npz", tmp_path / "m.npz"
    _dataset(data)
    unstable = stability.StabilityReport(rho_rest=1.05, n_unstable_rest=9)
    monkeypatch.setattr(stability, "stability_report", lambda *a, **k: unstable)
    assert main(["train", "--data", str(data), "--out", str(model), "--epochs", "1"]) == 0
    err = capsys.readouterr().err
    assert "WARNING: the model is open-loop unstable: spectral radius at rest 1.0500" in err
    assert "9 eigenvalue(s)" in err and "try --rollout-steps 10" in err
    stored = load_report(model)
    assert "d.npz" in stored.data and stored.computed  # what and when it was computed on
    assert dataclasses.replace(stored, data="", computed="").to_json() == unstable.to_json()  # (NaN: stored form)


def test_eval_set_with_another_dt_is_refused(tmp_path, capsys):
    data, other = tmp_path / "d.npz", tmp_path / "e.npz"
    _dataset(data)
    _dataset(other, dt=0.02)
    assert main(["train", "--data", str(data), "--out", str(tmp_path / "m.npz"), "--epochs", "1",
                 "--eval", str(other)]) == 2
    assert "--eval" in capsys.readouterr().err
