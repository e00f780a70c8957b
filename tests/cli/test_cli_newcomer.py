"""What a newcomer meets on the command line (issue 24) and the CLI defects of issue 22 (items 3, 4, 9 and
``track --model missing``): each test is named after the defect it pins down."""

import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import gnnmpc_lite
from gnnmpc_lite.cli import build_parser, main
from gnnmpc_lite.data import DEFAULT_EVAL, DEFAULT_MODEL

ROOT = Path(__file__).resolve().parents[2]
COMMANDS = ("track", "bench", "collect", "train", "evaluate", "report", "plant", "docs")


def _help(capsys, *argv) -> str:
    with pytest.raises(SystemExit) as exc:
        main([*argv, "--help"])
    assert exc.value.code == 0
    return capsys.readouterr().out


def _option_blocks(text: str) -> dict:
    """``{option: its help text}`` from an argparse help screen (each block starts with ``  -x`` or ``  --x``)."""
    blocks, name = {}, None
    for line in text.splitlines():
        m = re.match(r"^  (-{1,2}[\w-]+)", line)
        if m:
            name = m.group(1)
            blocks[name] = line
        elif name is not None and line.startswith("    "):
            blocks[name] += " " + line.strip()
        else:
            name = None
    return blocks


@pytest.mark.parametrize("command", COMMANDS)
def test_every_option_help_shows_its_default(capsys, command):
    blocks = _option_blocks(_help(capsys, command))
    blocks.pop("-h", None)
    assert blocks or command in ("bench",), command
    for name, text in blocks.items():
        assert "default" in text, (command, name, text)


def test_train_collect_track_help_state_the_shipped_defaults(capsys):
    """The figures a user asked for: collect 50 x 20 s, train 100 epochs, track 20 s after a 2 s settle."""
    collect = _option_blocks(_help(capsys, "collect"))
    assert "(default: 50)" in collect["--n-traj"] and "(default: 20.0)" in collect["--seconds"]
    assert "(default: 100)" in _option_blocks(_help(capsys, "train"))["--epochs"]
    track = _option_blocks(_help(capsys, "track"))
    assert "after the settle phase" in track["--seconds"] and "(default: 20.0)" in track["--seconds"]
    assert "(default: 2.0)" in track["--settle"]


@pytest.mark.parametrize("command", COMMANDS)
def test_subcommands_have_descriptions(capsys, command):
    text = _help(capsys, command)
    between = text.split("\n\n", 1)[1].split("options:")[0].split("positional arguments:")[0]
    assert len(between.split()) >= 15, (command, between)


def test_no_internal_issue_numbers_in_the_cli_help(capsys):
    texts = [_help(capsys)] + [_help(capsys, c) for c in COMMANDS]
    for text in texts:
        assert not re.search(r"\bissues? \d+|#\d+", text), text


def test_bench_without_a_name_lists_the_benchmarks_and_runs_none(capsys, monkeypatch):
    import runpy

    def no_run(*a, **k):
        raise AssertionError("a benchmark ran")

    monkeypatch.setattr(runpy, "run_module", no_run)
    assert main(["bench"]) == 0
    out = capsys.readouterr().out
    for name in ("scaling", "tracking", "baselines", "hil", "linearize"):
        line = next(ln for ln in out.splitlines() if ln.split()[:1] == [name])
        assert len(line.split()) > 3, line  # the benchmark's one-line description beside its name
    assert "``" not in out and ":mod:" not in out  # plain text, no RST markup
    assert not re.search(r"\bissues? \d+|#\d+", out), out  # no internal issue numbers
    from gnnmpc_lite.cli.app import BENCH_ALIASES

    for alias, target in BENCH_ALIASES.items():  # the aliases the docs use are listed beside their benchmark
        assert any(ln.split()[:3] == [target, "|", alias] for ln in out.splitlines()), (alias, out)
    assert main(["bench", "no_such_bench"]) == 2
    assert "unknown benchmark 'no_such_bench'" in capsys.readouterr().err


def test_every_bench_name_the_docs_use_runs_a_benchmark():
    from gnnmpc_lite.cli.app import BENCH_ALIASES, benchmark_names

    pages = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
    used = {m for page in pages for m in re.findall(r"gnnmpc-lite bench ([a-z_]+)", page.read_text())}
    assert "hardware" in used
    assert used <= set(benchmark_names()) | set(BENCH_ALIASES), sorted(used - set(benchmark_names()))


def test_bench_hardware_is_table_two(capsys):
    """The short name of the issue's command: `gnnmpc-lite bench hardware` runs benchmarks/hardware_table.py."""
    assert main(["bench", "hardware", "--help"]) == 0
    assert "Table II on the hardware-like trunk" in capsys.readouterr().out


# Benchmarks whose options this branch owns; scalability, obstacles and step belong to other branches.
OWN_BENCHMARKS = ("asl_training", "baselines", "family_cache", "hil", "linearize", "scaling", "tracking",
                  "render_notebooks", "step", "rti", "hil_ablation", "offset_free_circle", "hardware_table")


@pytest.mark.parametrize("name", OWN_BENCHMARKS)
def test_benchmark_options_have_help_with_defaults_and_one_plot_name(capsys, name):
    import importlib

    mod = importlib.import_module(f"benchmarks.{name}")
    with pytest.raises(SystemExit) as exc:
        mod.main(["--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    assert not re.search(r"\bissues? \d+", text), text
    blocks = _option_blocks(text)
    blocks.pop("-h", None)
    for opt, help_text in blocks.items():
        assert "default" in help_text, (name, opt, help_text)
    assert not {"--plots", "--figures"} & set(blocks), (name, sorted(blocks))  # figures are always `--plot`


def test_train_without_data_says_to_run_collect_first(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["train"]) == 2
    err = capsys.readouterr().err
    assert "no dataset at trunk_train.npz" in err and "gnnmpc-lite collect" in err
    assert not (tmp_path / "trunk_gnn.npz").exists()


def _digests(folder: Path) -> dict:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def test_collect_and_train_with_default_outputs_leave_the_shipped_data_untouched(tmp_path):
    """Issue 24.2: `train --data mini.npz --epochs 1` replaced data/trunk_gnn.npz. In a temporary copy of the
    checkout (package + data/), `collect` and `train` with their default outputs write into the working
    directory; every file of the copy's data/ keeps its bytes."""
    pytest.importorskip("mujoco", reason="collect runs the MuJoCo trunk")
    checkout = tmp_path / "checkout"
    shutil.copytree(Path(gnnmpc_lite.__file__).parent, checkout / "gnnmpc_lite",
                    ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copytree(ROOT / "data", checkout / "data")
    before = _digests(checkout / "data")
    work = tmp_path / "work"
    work.mkdir()
    env = dict(os.environ, PYTHONPATH=str(checkout), OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1",
               MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))

    def cli(*argv):
        return subprocess.run([sys.executable, "-m", "gnnmpc_lite.cli", *argv], cwd=work, env=env,
                              capture_output=True, text=True, timeout=600)

    probe = subprocess.run([sys.executable, "-c", "import gnnmpc_lite; print(gnnmpc_lite.__file__)"], cwd=work,
                           env=env, capture_output=True, text=True, check=True)
    assert Path(probe.stdout.strip()).is_relative_to(checkout)  # the copy is the package that runs
    r = cli("collect", "--n-traj", "2", "--seconds", "0.5")
    assert r.returncode == 0, r.stderr
    r = cli("train", "--epochs", "1")
    assert r.returncode == 0, r.stderr
    assert {p.name for p in work.iterdir()} == {"trunk_train.npz", "trunk_gnn.npz", "trunk_gnn.history.csv"}
    assert _digests(checkout / "data") == before


def _tiny_dataset(path: Path) -> None:
    from gnnmpc_lite.data import collect

    class Chain:  # two nodes under a damped linear law: enough for a dataset file
        dt, nu = 0.01, 2

        def reset(self, seed=None):
            self.x = np.zeros((2, 6))
            self.x[1, 2] = -0.1
            return self.x.copy()

        def step(self, u):
            self.x[:, 3:5] += self.dt * (u - self.x[:, :2])
            self.x[:, :3] += self.dt * self.x[:, 3:]
            return self.x.copy()

    collect(Chain(), lambda n, rng: rng.uniform(-1, 1, (n, 2)), path, n_traj=3, steps=20, seed=0)


def test_issue22_3_train_opens_eval_before_training(tmp_path, capsys, monkeypatch):
    """22.3: `train --eval missing.npz` trained, then exited 2 and wrote no model: the held-out set must be
    opened before the long work (fit is replaced by one that fails the test if called)."""
    data = tmp_path / "d.npz"
    _tiny_dataset(data)

    def no_fit(*a, **k):
        raise AssertionError("training started before --eval was opened")

    monkeypatch.setattr(gnnmpc_lite, "fit", no_fit)
    assert main(["train", "--data", str(data), "--out", str(tmp_path / "m.npz"),
                 "--eval", str(tmp_path / "missing.npz")]) == 2
    assert "--eval: no dataset at" in capsys.readouterr().err
    (tmp_path / "bad.npz").write_text("not a dataset")
    assert main(["train", "--data", str(data), "--out", str(tmp_path / "m.npz"),
                 "--eval", str(tmp_path / "bad.npz")]) == 2
    assert "bad.npz" in capsys.readouterr().err
    assert not (tmp_path / "m.npz").exists()


def test_issue22_4_unrelated_existing_outputs_are_refused_unless_force(tmp_path, capsys, monkeypatch):
    """22.4: `train --out notes.txt` and `track --json notes.txt` replaced an unrelated file silently."""
    import gnnmpc_lite.sim.trunk as trunk

    notes = tmp_path / "notes.txt"
    notes.write_text("my notes\n")

    def no_work(*a, **k):
        raise AssertionError("work started before the outputs were checked")

    monkeypatch.setattr(trunk, "TrunkSim", no_work)
    monkeypatch.setattr(gnnmpc_lite, "fit", no_work)
    data = tmp_path / "d.npz"
    _tiny_dataset(data)
    for argv in (["train", "--data", str(data), "--out", str(notes)],
                 ["track", "--json", str(notes)], ["track", "--csv", str(notes)],
                 ["track", "--plot", str(tmp_path / "photo.png")]):
        if "--plot" in argv:
            (tmp_path / "photo.png").write_bytes(b"\x89PNG\r\n\x1a\n a holiday photo")
        assert main(argv) == 2, argv
        err = capsys.readouterr().err
        assert "exists and is not a" in err and "--force" in err, (argv, err)
    assert notes.read_text() == "my notes\n"
    # --force lets it through the check (the work then starts: the patched simulator says so)
    with pytest.raises(AssertionError, match="before the outputs were checked"):
        main(["track", "--json", str(notes), "--force", "--seconds", "0.1"])


def test_issue22_4_own_kind_outputs_are_replaced_without_force(tmp_path):
    """The command's own files are not unrelated: a model where a model goes, a summary where a summary goes."""
    from gnnmpc_lite.cli.outputs import (HISTORY_CSV, MODEL_FILE, SUMMARY_JSON, TRACK_CSV, check_output_path,
                                     is_matplotlib_figure)

    model = tmp_path / "m.npz"
    shutil.copy(DEFAULT_MODEL, model)
    assert check_output_path(model, own=MODEL_FILE) == model
    (tmp_path / "s.json").write_text(json.dumps({"mean_error_mm": 1.0}))
    check_output_path(tmp_path / "s.json", own=SUMMARY_JSON)
    (tmp_path / "h.csv").write_text("epoch,train_loss,val_loss\n")
    check_output_path(tmp_path / "h.csv", own=HISTORY_CSV)
    (tmp_path / "t.csv").write_text("t,ref_x,ref_y\n")
    check_output_path(tmp_path / "t.csv", own=TRACK_CSV)
    with pytest.raises(ValueError, match="is not a model file"):
        check_output_path(DEFAULT_EVAL, own=MODEL_FILE)  # a dataset is not a model
    with pytest.raises(ValueError, match="is not a tracking summary"):
        check_output_path(tmp_path / "h.csv", own=SUMMARY_JSON)
    mpl = pytest.importorskip("matplotlib")
    mpl.use("Agg")
    import matplotlib.pyplot as plt

    for fmt in ("png", "pdf", "svg"):
        fig = plt.figure()
        fig.savefig(tmp_path / f"f.{fmt}")
        plt.close(fig)
        assert is_matplotlib_figure(tmp_path / f"f.{fmt}"), fmt
        check_output_path(tmp_path / f"f.{fmt}", plot=True)


@pytest.mark.parametrize("case", ["repeat", "nested"])
def test_issue22_9_description_errors_exit_2_with_a_message(tmp_path, capsys, case):
    """22.9: `input_map.repeat: 1e9` and 100k nested brackets gave MemoryError / RecursionError tracebacks."""
    pytest.importorskip("mujoco")
    path = tmp_path / "plant.json"
    if case == "repeat":
        desc = json.loads((ROOT / "data" / "plants" / "asl_trunk.json").read_text())
        desc["input_map"]["repeat"] = 1e9
        path.write_text(json.dumps(desc))
    else:
        path.write_text("[" * 100_000 + "]" * 100_000)
    assert main(["track", "--plant", str(path), "--seconds", "0.1"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("gnnmpc-lite track: error:") and "plant.json" in err and "Traceback" not in err
    assert len(err) < 1000  # a message, not the file


def test_track_with_a_missing_model_exits_2_like_every_input_error(tmp_path, capsys):
    assert main(["track", "--model", str(tmp_path / "missing.npz")]) == 2
    err = capsys.readouterr().err
    assert "model file not found" in err and "missing.npz" in err and "gnnmpc-lite train" in err


def test_evaluate_shows_progress_per_model(capsys):
    from gnnmpc_lite.comparison import shipped_paths

    assert main(["evaluate", "--model", str(DEFAULT_MODEL), "--data", str(DEFAULT_EVAL)]) == 0
    cap = capsys.readouterr()
    assert "[1/1] trunk_gnn.npz: open-loop windows ... done" in cap.err
    assert cap.out.splitlines()[-1].startswith("trunk_gnn.npz")
    assert len(shipped_paths(DEFAULT_MODEL.parent)) >= 2  # the default run has several models to show progress for


def test_track_states_the_settle_phase_and_the_dgemm_rate(tmp_path, capsys):
    pytest.importorskip("mujoco")
    assert main(["track", "--seconds", "0.9", "--settle", "0.1", "--radius-mm", "10", "--period", "4"]) == 0
    cap = capsys.readouterr()
    summary = json.loads(cap.out)  # stdout stays the JSON summary
    assert np.isfinite(summary["mean_error_mm"])
    assert "tracked 0.9 s (90 steps) after a 0.1 s settle phase (10 steps" in cap.err
    assert "step 100/100 (10 settle + 90 tracking" in cap.err
    rate = re.search(r"single-thread dgemm ([0-9.]+) GFLOP/s", cap.err)
    assert rate and float(rate.group(1)) > 0
    assert re.search(r"SQP-RTI step: median [0-9.]+ ms", cap.err)


def test_input_weight_help_states_the_cost_trunk_ocp_builds(capsys):
    """--input-weight's help: an input u of half range h costs r (8 u / h)^2; checked on a plant in N with another
    range than TrunkSim's."""
    from types import SimpleNamespace

    from gnnmpc_lite.control.references import circle
    from gnnmpc_lite.control.tracking import trunk_ocp

    text = " ".join(_option_blocks(_help(capsys, "track"))["--input-weight"].split())
    assert "r (8 u / h)^2" in text and "per mm^2" in text and "fraction of the range" in text
    plant = SimpleNamespace(nu=2, u_min=np.array([-2.0, 0.0]), u_max=np.array([2.0, 40.0]))
    ref = circle(0.01, 1.0, rest_pose=np.zeros((3, 6)), seconds=0.2, dt=0.01)
    R = trunk_ocp(plant, ref, r=1e-3).R
    h = np.array([2.0, 20.0])
    assert R.shape == (20, 2, 2)  # per stage
    np.testing.assert_allclose(R, np.broadcast_to(np.diag(1e-3 * (8.0 / h) ** 2), R.shape), rtol=1e-12)


def test_lr_help_states_the_schedule_train_runs(capsys):
    """--lr's help: multiplied by 0.5 after every 5 epochs without a new best validation loss, down to 1e-6; the
    optimiser loop on a validation loss that never improves after epoch 1 does exactly that."""
    from gnnmpc_lite.train.loop import TrainConfig, train_loop

    text = " ".join(_option_blocks(_help(capsys, "train"))["--lr"].split())
    assert "multiplied by 0.5 after every 5 epochs without a new best validation loss" in text and "1e-06" in text
    params = [np.zeros(3)]
    hist = train_loop(params, lambda b: (0.0, [np.zeros(3)]), lambda: 1.0, 4, TrainConfig(epochs=40, lr=1e-3),
                      np.random.default_rng(0), log=None)
    want = [1e-3] * 5 + [5e-4] * 5 + [2.5e-4] * 5  # reduced after epochs 5 and 10; stopped after 15 without gain
    assert hist.lr == pytest.approx(want, rel=1e-12)
    floor = train_loop(params, lambda b: (0.0, [np.zeros(3)]), lambda: 1.0, 4,
                       TrainConfig(epochs=40, lr=4e-6, stop_patience=40), np.random.default_rng(0), log=None)
    assert min(floor.lr) == 1e-6  # never below min_lr


def test_time_budget_help_says_the_model_depends_on_the_machine(capsys):
    text = " ".join(_option_blocks(_help(capsys, "train"))["--time-budget"].split())
    assert "speed and load" in text and "--epochs" in text
