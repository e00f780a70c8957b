"""CLI: collect -> train -> evaluate on a tiny run, and errors reported as messages with exit code 2."""

import numpy as np
import pytest

from gnnmpc_lite.cli import main
from gnnmpc_lite.sim.excitation import excitation_signal
from gnnmpc_lite.data import DATA_DIR as DATA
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


def test_outputs_and_durations_are_checked_before_any_work(tmp_path, capsys, monkeypatch):
    """An unwritable output, an unknown plot format or an infinite duration is refused (exit code 2) before the
    simulator is even built: the plant constructor is replaced by one that fails the test if called."""
    import gnnmpc_lite.sim.trunk as trunk

    def no_work(*a, **k):
        raise AssertionError("work started before the arguments were checked")

    monkeypatch.setattr(trunk, "TrunkSim", no_work)
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    cases = [
        (["track", "--json", str(blocker / "out.json")], "cannot write"),
        (["track", "--plot", str(tmp_path / "plot.xyz")], "must end in one of"),
        (["track", "--csv", str(tmp_path)], "is a directory"),
        (["track", "--seconds", "inf"], "finite number of seconds"),
        (["track", "--seconds", "1e12"], "finite number of seconds"),
        (["collect", "--out", str(blocker / "d.npz")], "cannot write"),
        (["collect", "--out", str(tmp_path / "d.npz"), "--seconds", "nan"], "finite number of seconds"),
        (["train", "--out", str(tmp_path)], "is a directory"),
    ]
    for argv, msg in cases:
        assert main(argv) == 2, argv
        assert msg in capsys.readouterr().err, argv
    assert not (tmp_path / "d.npz").exists()


def test_a_model_of_another_dt_is_refused_by_name(tmp_path, capsys):
    from gnnmpc_lite.data import DEFAULT_EVAL, DEFAULT_MODEL
    from gnnmpc_lite.io import load_model, save_model

    model = load_model(DEFAULT_MODEL)
    model.dt = 0.05
    save_model(tmp_path / "slow.npz", model)
    assert main(["evaluate", "--model", str(tmp_path / "slow.npz"), "--data", str(DEFAULT_EVAL)]) == 2
    assert "dt=0.05 s but dataset" in capsys.readouterr().err
    assert main(["track", "--model", str(tmp_path / "slow.npz"), "--seconds", "0.1"]) == 2
    assert "dt=0.05 s but the plant steps dt=0.01 s" in capsys.readouterr().err


def test_version_is_printed_and_exits_0(capsys):
    import gnnmpc_lite
    from gnnmpc_lite.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0 and capsys.readouterr().out.strip() == f"gnnmpc-lite {gnnmpc_lite.__version__}"


def _spy_hil_plant(monkeypatch, module="track"):
    """Capture the plant that a command builds (the wrapper changes nothing else)."""
    import importlib

    mod = importlib.import_module(f"gnnmpc_lite.cli.{module}")
    box, build = {}, mod.plant_from_args

    def spy(args, **kwargs):
        box["plant"] = build(args, **kwargs)
        return box["plant"]

    monkeypatch.setattr(mod, "plant_from_args", spy)
    return box


@pytest.mark.parametrize("module, argv", [
    ("track", ["track", "--plant", "hil", "--seconds", "0.05", "--settle", "0"]),
    ("workflow", ["collect", "--plant", "hil", "--seconds", "0.05", "--n-traj", "1", "--out", "{tmp}/d.npz"]),
])
def test_track_and_collect_on_the_hil_plant_end_with_the_torque_off(monkeypatch, capsys, tmp_path, module, argv):
    # issue 32 row 2: the torque is switched on at the first reset and must be off when the command returns
    box = _spy_hil_plant(monkeypatch, module)
    assert main([a.format(tmp=tmp_path) for a in argv]) == 0
    plant = box["plant"]
    assert plant.robot.stats["steps"] > 0  # it ran with the torque on
    assert not plant.robot.entered
    assert [s.torque_enabled for s in plant.bridge.servos] == [False] * 6


def test_train_evaluate_and_report_on_the_hil_plant_close_it(monkeypatch, capsys, tmp_path):
    """The commands that read only the plant's structure build it, close it at once (torque off, never entered) and
    go on with its graph."""
    from gnnmpc_lite.cli import args as cli_args

    closed = []
    build = cli_args.plant_from_args

    def spy(args, **kwargs):
        plant = build(args, **kwargs)
        close = plant.close
        plant.close = lambda: (closed.append(plant), close())[1]
        return plant

    monkeypatch.setattr(cli_args, "plant_from_args", spy)
    data, model = tmp_path / "d.npz", tmp_path / "m.npz"
    # collected on the hil plant itself: train refuses a --plant other than the data's
    assert main(["collect", "--plant", "hil", "--out", str(data), "--n-traj", "2", "--seconds", "1.2",
                 "--seed", "3"]) == 0
    runs = [["train", "--plant", "hil", "--data", str(data), "--epochs", "1", "--out", str(model)],
            ["evaluate", "--plant", "hil", "--model", str(DATA / "trunk_gnn.npz"), "--data", str(data)],
            ["report", str(DATA / "trunk_gnn.npz"), "--plant", "hil", "--data", str(data), "--no-store"]]
    for argv in runs:
        closed.clear()
        assert main(argv) == 0, argv
        assert len(closed) == 1 and not closed[0].robot.entered, argv
        assert [s.torque_enabled for s in closed[0].bridge.servos] == [False] * 6
    capsys.readouterr()


def test_a_mocap_error_mid_run_exits_2_with_the_message_and_the_torque_off(monkeypatch, capsys):
    # issue 32 row 3: a MocapError while tracking on the hil plant is exit 2 with its message, torque off
    import gnnmpc_lite.cli.track as track

    box, build = {}, track.plant_from_args

    class LosesNodeTwo:  # good frames, then node 2 lost for good
        def __init__(self, source):
            self.source, self.reads, self.n_node = source, 0, source.n_node

        def read(self):
            p, s = self.source.read()
            self.reads += 1
            if self.reads > 5:
                p = np.array(p, dtype=float)
                p[2] = np.nan
            return p, s

    def spy(args, **kwargs):
        plant = box["plant"] = build(args, **kwargs)
        plant.robot.mocap = LosesNodeTwo(plant.robot.mocap)
        return plant

    monkeypatch.setattr(track, "plant_from_args", spy)
    assert main(["track", "--plant", "hil", "--seconds", "0.5", "--settle", "0"]) == 2
    err = capsys.readouterr().err
    assert "gnnmpc-lite track: error:" in err and "mocap lost node(s) [2]" in err
    plant = box["plant"]
    assert plant.robot.mocap.reads > 5 and not plant.robot.entered
    assert [s.torque_enabled for s in plant.bridge.servos] == [False] * 6


def test_a_memory_model_trains_evaluates_and_tracks_from_the_cli(tmp_path, capsys):
    """``train --memory RATE`` writes a memory model; ``evaluate`` scores its network on the recorded inputs' memory
    features (the same figure as the library's Table I scorer), ``track`` runs its controller; a mismatched
    ``--init`` and an impossible rate are refused by name."""
    from gnnmpc_lite.comparison import table_one
    from gnnmpc_lite.gnn.memory import InputMemory
    from gnnmpc_lite.io import load_model

    data, model = tmp_path / "d.npz", tmp_path / "m.npz"
    assert main(["collect", "--out", str(data), "--n-traj", "2", "--seconds", "1", "--seed", "3"]) == 0
    assert main(["train", "--data", str(data), "--out", str(model), "--epochs", "1", "--memory", "0.5"]) == 0
    loaded = load_model(model)
    assert isinstance(loaded, InputMemory) and loaded.rate == 0.5 and loaded.inner.nu == 12
    capsys.readouterr()
    assert main(["evaluate", "--model", str(model), "--data", str(data)]) == 0
    row = capsys.readouterr().out.splitlines()[-1]
    want = table_one([model], data)[0]
    assert row.startswith("m.npz") and want["label"] == "GNN + memory" and f"{want['mean_mm']:.2f}" in row
    assert main(["track", "--model", str(model), "--seconds", "0.5", "--no-offset-free"]) == 0
    import json

    out = capsys.readouterr().out
    summary = json.loads(out[out.index("{"):out.rindex("}") + 1])
    assert np.isfinite(summary["mean_error_mm"]) and summary["nodes"] == 4
    assert main(["train", "--data", str(data), "--out", str(tmp_path / "n.npz"), "--epochs", "1",
                 "--init", str(model)]) == 2
    assert "memory model of rate 0.5" in capsys.readouterr().err
    assert main(["train", "--data", str(data), "--out", str(tmp_path / "n.npz"), "--memory", "1.5"]) == 2
    assert "(0, 1]" in capsys.readouterr().err
