"""Table II's benchmark on the hardware-like profile (``benchmarks.hardware_table``, ``benchmarks.hardware_training``,
``benchmarks.hil_ablation``): the ablation's rows, the quick table end to end, the profile file and its cache, a grid
point trained in a worker process, the paper's protocol in the grid, and the offset-free gain each model's tuning
chooses."""

from pathlib import Path

import numpy as np
import pytest


def test_ablation_rows_switch_off_exactly_the_named_effect():
    """benchmarks.hil_ablation: each row differs from the full profile in its effect's fields only, set to IDEAL's."""
    import dataclasses

    from benchmarks.hil_ablation import EFFECTS, profiles
    from gnnmpc_lite.hardware.profile import IDEAL, HILProfile

    rows = profiles()
    full = HILProfile()
    assert rows["full profile (Table II)"] == full and rows["every effect off"] == IDEAL
    names = [f.name for f in dataclasses.fields(HILProfile)]
    for effect, fields in EFFECTS.items():
        prof = rows[f"without {effect}"]
        changed = {n for n in names if getattr(prof, n) != getattr(full, n)}
        assert changed == set(fields), (effect, changed)
        assert all(getattr(prof, n) == getattr(IDEAL, n) for n in fields)
    # every effect IDEAL switches off is covered by one row (the gate and the rate stay: they are not effects)
    covered = {f for fields in EFFECTS.values() for f in fields}
    assert covered == {n for n in names if getattr(IDEAL, n) != getattr(full, n)} - {"outlier_gate"}


def test_table_two_quick_run_assembles_every_model_and_the_improvement(tmp_path):
    """benchmarks.hardware_table --quick (the CI version of Table II): collection through the robot, six models (the
    memory GNN among them, each node row with its rollout fine-tuning), the runs and the table; the stored improvement is the table's own figures put into the formula."""
    import json

    from benchmarks.hardware_table import GNN_ROWS, KINDS, RUN_SEED, TRAIN_SEED, main
    from gnnmpc_lite.gnn.memory import InputMemory
    from gnnmpc_lite.io import load_model

    out = tmp_path / "table.json"
    assert main(["--quick", "--work", str(tmp_path / "work"), "--json", str(out)]) == 0
    rec = json.loads(out.read_text())
    assert isinstance(load_model(tmp_path / "work" / "quick" / "per-kind" / "hil_gnn_memory.npz"), InputMemory)
    for lab in GNN_ROWS:  # one one-step point and its rollout fine-tuning, each with its row
        grid = rec["models"][lab]["grid_models"]
        assert len(grid) == 2 and "rollout" in grid[1] and all(np.isfinite(g["val_rmse_mm"]) for g in grid)
        # the fine-tuning's row names the point it started from, and not that point's one-step epochs as its own
        assert grid[1]["start"] == {k: v for k, v in grid[0].items() if k != "train_s"} and "epochs" not in grid[1]
    assert rec["models"]["GNN-memory"]["grid_models"][0]["memory"] == 1.0
    labels = [lab for lab, _ in KINDS]
    assert list(rec["models"]) == labels and rec["missing"] == []
    assert rec["seeds"]["train"] == TRAIN_SEED and rec["seeds"]["runs"] == RUN_SEED
    cases = ["circle", "circle offset-free", "figure8", "figure8 offset-free"]
    for lab in labels:
        for c in cases:
            s = rec["models"][lab][c]
            assert np.isfinite(s["mean_error_mm"]) and 0 < s["mean_error_mm"] <= s["max_error_mm"]
            assert s["rejected_frames"] >= 0
    for c in cases:
        base = {lab: rec["models"][lab][c]["mean_error_mm"] for lab in labels if lab not in GNN_ROWS}
        best = min(base, key=base.get)
        for lab, key in (("GNN", "improvement_pct"), ("GNN-memory", "improvement_pct_memory")):
            gnn = rec["models"][lab][c]["mean_error_mm"]
            assert rec[key][c]["best_baseline"] == best
            assert rec[key][c]["pct"] == pytest.approx(100 * (base[best] - gnn) / base[best], rel=1e-12)


def test_a_profile_file_replaces_fields_by_name_and_keys_its_own_cache(tmp_path):
    """``bench hardware_table --profile FILE``: the file's fields replace the documented profile's, an unknown
    field or a refused value is named, and the profile gets its own plant fingerprint and cache folder (the
    documented profile keeps the plain ``--work`` folder and the ``hil`` fingerprint)."""
    import json

    from benchmarks.hardware_table import work_folder
    from gnnmpc_lite.fingerprint import plant_fingerprint
    from gnnmpc_lite.hardware.profile import HILProfile, load_profile

    f = tmp_path / "p.json"
    f.write_text(json.dumps({"sheath_friction_n": 0.5, "servo_max_rpm": "inf", "tip_force": [0, 0, 0.1]}))
    prof = load_profile(f)
    assert prof.sheath_friction_n == 0.5 and prof.servo_max_rpm == float("inf") and prof.tip_force == (0, 0, 0.1)
    assert set(prof.changes()) == {"sheath_friction_n", "servo_max_rpm", "tip_force"} and HILProfile().changes() == {}
    assert plant_fingerprint(HILProfile()) == plant_fingerprint("hil")
    other = plant_fingerprint(prof)
    assert other.fingerprint != plant_fingerprint("hil").fingerprint and other.wraps == plant_fingerprint().fingerprint
    assert work_folder(tmp_path, HILProfile()) == tmp_path
    assert work_folder(tmp_path, prof) == tmp_path / f"profile_{other.fingerprint}" != work_folder(
        tmp_path, prof.replace(sheath_friction_n=0.6))
    f.write_text(json.dumps({"sheath_friction": 0.5}))
    with pytest.raises(ValueError, match="unknown HILProfile field.*sheath_friction"):
        load_profile(f)
    f.write_text(json.dumps({"backlash_deg": -1}))
    with pytest.raises(ValueError, match="backlash_deg must be a number >= 0"):
        load_profile(f)
    f.write_text("[1, 2]")
    with pytest.raises(ValueError, match="JSON object"):
        load_profile(f)
    with pytest.raises(FileNotFoundError, match="profile file not found"):
        load_profile(tmp_path / "missing.json")


def test_a_grid_point_trained_in_a_worker_process_is_the_serial_one(tmp_path):
    """``bench hardware_table --jobs``: a GNN grid point trained in a worker process of the pool gives the bits of the
    same point trained in this process (same seeds, one BLAS thread), and the pool returns the rows in task order."""
    from benchmarks.hardware_training import GNN_GRID, train_gnn_point
    from benchmarks.taskgraph import run_tasks
    from gnnmpc_lite.data import _save
    from gnnmpc_lite.fingerprint import plant_fingerprint
    from gnnmpc_lite.io import load_model

    rng = np.random.default_rng(0)
    x = 0.01 * rng.standard_normal((6, 121, 4, 6))
    x[:, :, :, :3] += np.linspace(0, -0.3, 4)[None, None, :, None]
    data = tmp_path / "d.npz"
    _save(data, x, rng.standard_normal((6, 120, 6)), np.arange(6), 0.01, {"kind": "synthetic"})
    stamp = plant_fingerprint("hil")
    serial = train_gnn_point(GNN_GRID[1], data, 2, tmp_path / "serial.npz", stamp, log=lambda s: None)
    pooled = run_tasks([(train_gnn_point, (GNN_GRID[1], data, 2, tmp_path / "pooled.npz", stamp)),
                        (train_gnn_point, (GNN_GRID[1], data, 1, tmp_path / "other.npz", stamp))], jobs=2)
    untimed = lambda row: {k: v for k, v in row.items() if k != "train_s"}  # noqa: E731
    assert untimed(pooled[0]) == untimed(serial) and pooled[0]["train_s"] > 0
    assert untimed(pooled[1]) != untimed(serial)  # in task order: the 1-epoch point scores differently
    a, b = load_model(tmp_path / "serial.npz"), load_model(tmp_path / "pooled.npz")
    for wa, wb in zip(a.phi.weights + a.psi.weights, b.phi.weights + b.psi.weights):
        np.testing.assert_array_equal(wa, wb)
    before = (tmp_path / "serial.npz").stat().st_mtime_ns
    again = train_gnn_point(GNN_GRID[1], data, 2, tmp_path / "serial.npz", stamp, log=lambda s: None)
    assert again == serial and (tmp_path / "serial.npz").stat().st_mtime_ns == before  # cached: not retrained
    fewer = train_gnn_point(GNN_GRID[1], data, 1, tmp_path / "serial.npz", stamp, log=lambda s: None)
    assert fewer["epochs"] == 1 and untimed(fewer) != untimed(serial)  # fewer epochs: retrained, not served
    tune = dict(rollout_steps=2, lr=1e-4, epochs=1)
    fine = lambda: train_gnn_point(GNN_GRID[1], data, 1, tmp_path / "fine.npz", stamp,  # noqa: E731
                                   log=lambda s: None, init=tmp_path / "serial.npz", rollout=tune)
    first = fine()
    assert first["start"] == untimed(fewer) and untimed(fine()) == untimed(first)  # same start: served
    other = train_gnn_point(GNN_GRID[0], data, 1, tmp_path / "serial.npz", stamp, log=lambda s: None)
    assert "psi_hidden" not in other and untimed(other) != untimed(serial)  # another point: retrained, not served
    assert fine()["start"] == untimed(other)  # its starting model was retrained: so is the fine-tuning


def test_the_rollout_fine_tuning_is_a_number_of_epochs_not_a_time_budget():
    """A time budget would make the fine-tuned model (and Table II) depend on the machine's speed."""
    from benchmarks.hardware_training import ROLLOUT, ROLLOUT_QUICK
    from gnnmpc_lite import TrainConfig

    for config in (ROLLOUT, ROLLOUT_QUICK):
        assert TrainConfig(**config).time_budget is None and config["epochs"] >= 1


def test_the_paper_protocol_is_in_the_grid_and_the_data():
    """Issue 33's protocol in the benchmark: the paper's hardware GNN is a grid point, and ``--excitation per-kind``
    trains the GNN and Koopman on random walks and SSM on quasi-periodic inputs."""
    from benchmarks.hardware_table import KINDS, PER_KIND
    from benchmarks.hardware_training import GNN_GRID
    from gnnmpc_lite import GNNConfig

    paper = GNNConfig.paper_hardware()
    assert any(GNNConfig(**p) == paper for p in GNN_GRID)
    assert set(PER_KIND) == {k for _, k in KINDS}
    assert PER_KIND["gnn"] == PER_KIND["koopman"] == "random_walk"
    assert PER_KIND["ssm_orth"] == PER_KIND["ssm_opt"] == "quasi_periodic"


def test_each_model_runs_offset_free_with_the_gain_its_tuning_chose(tmp_path):
    """benchmarks.hardware_table.model_runs: the input filter is chosen without the estimate, then the estimate's
    gain with it, each as the grid's lowest mean error; Table II's offset-free run is the run with that gain."""
    import json

    from benchmarks.hardware_table import OFFSET_FREE_GAINS, RUN_SEED, TUNING_GRID, model_runs, run
    from gnnmpc_lite.registry import load_any

    path = Path(__file__).resolve().parents[2] / "data" / "hil_koopman.npz"
    model_runs("Koopman", path, 0.2, 0.2, None, tmp_path / "r.json", log=lambda s: None)
    rec = json.loads((tmp_path / "r.json").read_text())
    filt = TUNING_GRID[int(np.argmin([g["mean_error_mm"] for g in rec["grid"]]))]
    gains = [g["offset_free_gain"] for g in rec["offset_free_grid"]]
    assert gains == list(OFFSET_FREE_GAINS)
    gain = gains[int(np.argmin([g["mean_error_mm"] for g in rec["offset_free_grid"]]))]
    assert rec["tuning"] == {**filt, "offset_free_gain": gain}
    again, _ = run(load_any(path), "circle", 0.2, rec["tuning"], True, 40.0, 10.0, RUN_SEED)
    assert again["mean_error_mm"] == rec["circle offset-free"]["mean_error_mm"]
    other = next(g for g in OFFSET_FREE_GAINS if g != gain)
    changed, _ = run(load_any(path), "circle", 0.2, {**rec["tuning"], "offset_free_gain": other}, True, 40.0, 10.0,
                     RUN_SEED)
    assert changed["mean_error_mm"] != rec["circle offset-free"]["mean_error_mm"]
