"""CLI workflow of a new robot: collect --free-decay, train --init / --stability-weight / --time-budget, report
(stored in the model file), and evaluate's paper column only for the trunk."""

import re
from pathlib import Path

import numpy as np
import pytest

from gnnmpc_lite.cli import main
from gnnmpc_lite.data import DEFAULT_EVAL, DEFAULT_MODEL, load_dataset
from gnnmpc_lite.io import load_model, load_report
from gnnmpc_lite.train.stability import rest_from_data, stability_report

ROOT = Path(__file__).resolve().parents[2]

pytest.importorskip("mujoco", reason="the trunk simulator needs the `sim` extra (mujoco)")


def test_free_decay_starts_perturbed_with_zero_input_and_decays(tmp_path, capsys):
    from gnnmpc_lite.sim.trunk import TrunkSim

    out = tmp_path / "decay.npz"
    assert main(["collect", "--free-decay", "--perturbation", "0.1", "--n-traj", "2", "--seconds", "1",
                 "--seed", "20000", "--out", str(out)]) == 0
    ds = load_dataset(out)
    assert ds.x.shape == (2, 101, 4, 6) and ds.seeds.tolist() == [20000, 20001]
    assert not np.any(ds.u) and ds.meta["kind"].startswith("free_decay")
    rest = TrunkSim().rest_state()
    start = np.abs(ds.x[:, 0, :, :3] - rest[:, :3]).max()
    assert start > 1e-3  # perturbed away from rest ...
    assert np.all(ds.x[:, 0, :, 3:] == 0.0) or np.abs(ds.x[:, 0, :, 3:]).max() < 1e-9  # ... at zero velocity
    assert ds.x[0, 0] != pytest.approx(ds.x[1, 0])  # one perturbation per seed
    assert main(["collect", "--free-decay", "--perturbation", "-1", "--out", str(tmp_path / "x.npz")]) == 2
    assert "--perturbation" in capsys.readouterr().err


def test_train_init_continues_report_stores_and_evaluate_shows_paper_only_for_the_trunk(tmp_path, capsys):
    data, first, second = tmp_path / "d.npz", tmp_path / "a.npz", tmp_path / "b.npz"
    assert main(["collect", "--out", str(data), "--n-traj", "2", "--seconds", "1", "--seed", "3"]) == 0
    assert main(["train", "--data", str(data), "--out", str(first), "--epochs", "2"]) == 0
    from gnnmpc_lite.io import load_plant_stamp
    from gnnmpc_lite.fingerprint import plant_fingerprint

    assert load_dataset(data).meta["plant_stamp"]["fingerprint"] == plant_fingerprint().fingerprint
    assert load_plant_stamp(first) == plant_fingerprint()  # collect recorded the plant, train copied it
    assert "trained on the built-in trunk" in capsys.readouterr().out
    asl = ["--plant", str(ROOT / "data" / "plants" / "asl_trunk.json")]  # data of one plant labelled as another
    assert main(["train", "--data", str(data), "--out", str(tmp_path / "c.npz"), "--epochs", "1", *asl]) == 2
    assert "was collected on the built-in trunk" in capsys.readouterr().err
    # --init: the continued run starts from the first model (same normalisation, its loss as the start)
    assert main(["train", "--data", str(data), "--out", str(second), "--epochs", "1", "--init", str(first),
                 "--lr", "1e-12", "--stability-weight", "10", "--time-budget", "600"]) == 0
    a, b = load_model(first), load_model(second)
    assert all(np.allclose(p, q, rtol=1e-6, atol=1e-9) for p, q in zip(a.psi.params + a.phi.params,
                                                                       b.psi.params + b.phi.params))
    assert np.array_equal(a.norm.x_std, b.norm.x_std)
    wrong = tmp_path / "wrong.npz"
    assert main(["train", "--data", str(data), "--out", str(wrong), "--init", str(DEFAULT_EVAL)]) == 2
    assert not wrong.exists()
    capsys.readouterr()
    # report: the figures of stability_report on the data, stored in the file
    ds = load_dataset(data)
    assert main(["report", str(second), "--data", str(data), "--max-states", "20"]) == 0
    out = capsys.readouterr().out
    stored = load_report(second)
    ref = stability_report(b, rest_from_data(ds.x), ds.x, ds.u, max_states=20)
    assert stored.rho_rest == pytest.approx(ref.rho_rest, rel=1e-12)
    assert stored.rmse_mean_mm == pytest.approx(ref.rmse_mean_mm, rel=1e-12) and "stored in" in out
    assert stored.data == f"{data.name} ({ds.n_traj} trajectories; rest from the data's initial states)"
    assert re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\+00:00", stored.computed)
    # report MODEL alone: the stored report, with what and when it was computed on
    assert main(["report", str(second)]) == 0
    out, err = capsys.readouterr()
    assert f"computed on {stored.data} at {stored.computed}" in out
    assert all(line in (err if line.startswith("WARNING") else out) for line in stored.lines())
    # a shipped model: evaluated on a shipped dataset, printed, and nothing written into data/
    before = {p.name: (p.stat().st_mtime_ns, p.read_bytes()) for p in DEFAULT_MODEL.parent.glob("*.npz")}
    folder = DEFAULT_MODEL.parent.stat().st_mtime_ns
    assert main(["report", str(DEFAULT_MODEL), "--data", str(DEFAULT_EVAL), "--max-states", "5"]) == 0
    out = capsys.readouterr().out
    assert "not stored" in out and "spectral radius at rest" in out
    assert {p.name: (p.stat().st_mtime_ns, p.read_bytes()) for p in DEFAULT_MODEL.parent.glob("*.npz")} == before
    assert DEFAULT_MODEL.parent.stat().st_mtime_ns == folder  # not even a probe file created and removed
    # report --plot: the figure is written (a bad suffix refused before any work); its error curve is Table I's
    # RMSE per window when averaged over the steps
    pytest.importorskip("matplotlib")
    from gnnmpc_lite.data import open_loop_rmse, windows
    from gnnmpc_lite.cli.outputs import is_matplotlib_figure
    from gnnmpc_lite.train.stability import open_loop_errors

    assert main(["report", str(second), "--data", str(data), "--no-store", "--plot", str(tmp_path / "r.txt")]) == 2
    assert "plot path" in capsys.readouterr().err and not (tmp_path / "r.txt").exists()
    fig = tmp_path / "figs" / "report.png"
    assert main(["report", str(second), "--data", str(data), "--no-store", "--max-states", "5",
                 "--plot", str(fig)]) == 0
    assert f"wrote {fig}" in capsys.readouterr().out and is_matplotlib_figure(fig)
    err = open_loop_errors(b, ds.x, ds.u, 50)
    assert err.shape == (4, 50)
    assert np.sqrt(np.mean(err**2, axis=1)) == pytest.approx(open_loop_rmse(b, *windows(ds, 50)), rel=1e-12)
    # evaluate: the paper column only when the data come from the trunk
    assert main(["evaluate", "--model", str(second), "--data", str(data)]) == 0
    header = capsys.readouterr().out.splitlines()[0]
    assert "paper" in header
    from gnnmpc_lite.data import DATA_DIR

    asl = DATA_DIR / "asl_trunk_eval.npz"
    assert main(["evaluate", "--model", str(DATA_DIR / "asl_trunk_gnn.npz"), "--data", str(asl)]) == 0
    cap = capsys.readouterr()
    assert "paper" not in cap.out.splitlines()[0] and "no paper column" in cap.err


def test_free_decay_on_the_hil_plant_is_refused_by_name_at_the_door(tmp_path, capsys):
    # issue 32 row 8: reached TrunkRobot as "unexpected keyword argument 'reset_perturbation'"
    out = tmp_path / "decay.npz"
    assert main(["collect", "--plant", "hil", "--free-decay", "--n-traj", "1", "--seconds", "0.1",
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "--free-decay" in err and "hil" in err and "reset_perturbation" not in err
    assert not out.exists()


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning",
                            "ignore:invalid value encountered:RuntimeWarning")  # the run diverges on purpose
def test_train_refuses_an_infinite_lr_and_a_diverging_run_writes_no_model(tmp_path, capsys):
    # issue 32 row 11: --lr inf passed the > 0 check, the weights became NaN and the untrained model was saved
    data, model = tmp_path / "d.npz", tmp_path / "m.npz"
    assert main(["collect", "--out", str(data), "--n-traj", "2", "--seconds", "0.5", "--seed", "3"]) == 0
    capsys.readouterr()
    for lr in ("inf", "nan", "-1"):
        assert main(["train", "--data", str(data), "--out", str(model), "--epochs", "2", "--lr", lr]) == 2
        assert "--lr" in capsys.readouterr().err
    assert not model.exists()
    assert main(["train", "--data", str(data), "--out", str(model), "--epochs", "2", "--lr", "1e300"]) == 2
    err = capsys.readouterr().err
    assert "non-finite" in err and "no model written" in err
    assert not model.exists() and not model.with_suffix(".history.csv").exists()
