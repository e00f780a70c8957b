"""The shipped artefacts in data/: they load, fit the simulator, and reproduce Table I in docs/shipped_data.md."""

import re
from pathlib import Path

import numpy as np
import pytest

import gnnmpc_lite as gl
from gnnmpc_lite.cli.app import DEFAULT_EVAL, DEFAULT_MODEL
from gnnmpc_lite.data import evaluate_rmse_mm
from gnnmpc_lite.data import load_dataset

SHIPPED_DOC = Path(__file__).resolve().parents[1] / "docs" / "shipped_data.md"


def test_shipped_model_loads_and_rolls_out():
    model = gl.load_model(DEFAULT_MODEL)
    assert model.n_node == 4 and model.nu == 6 and model.dt == pytest.approx(0.01)
    xs = model.rollout(np.zeros((4, 6)) + [0, 0, -0.1, 0, 0, 0], np.zeros((7, 6)))
    assert xs.shape == (8, 4, 6) and np.all(np.isfinite(xs))


def test_shipped_evaluation_set_is_100_one_second_windows_from_held_out_seeds():
    ev = load_dataset(DEFAULT_EVAL)
    assert ev.n_traj * (ev.steps // 100) == 100
    assert ev.meta["kind"] == "quasi_periodic"
    assert ev.seeds.min() >= 10_000  # training uses seeds 0..49


@pytest.mark.parametrize("label, path", [("shipped GNN", DEFAULT_MODEL),
                                         ("one-step GNN", DEFAULT_MODEL.with_name("trunk_gnn_onestep.npz"))])
def test_rmse_on_the_shipped_set_equals_the_documented_figure(label, path):
    rmse = evaluate_rmse_mm(path, DEFAULT_EVAL)
    match = re.search(label + r"[^|]*\|[^|]*\|\s*([\d.]+) ± ([\d.]+)", SHIPPED_DOC.read_text())
    assert match, f"Table I row for the {label} not found in {SHIPPED_DOC}"
    assert rmse.size == 100
    assert f"{rmse.mean():.2f}" == match.group(1) and f"{rmse.std():.2f}" == match.group(2)


def test_the_default_model_is_the_rollout_trained_one_and_stable_at_rest():
    """The default is the better and stable of the two shipped trunk models: lower Table I error, and the rest
    spectral radius of its linearization at most 1 (the one-step model's is 1.0014)."""
    from gnnmpc_lite.sim.trunk import TrunkSim
    from gnnmpc_lite.train.stability import rest_eigenvalues

    onestep = DEFAULT_MODEL.with_name("trunk_gnn_onestep.npz")
    assert evaluate_rmse_mm(DEFAULT_MODEL, DEFAULT_EVAL).mean() < 0.5 * evaluate_rmse_mm(onestep, DEFAULT_EVAL).mean()
    rest = TrunkSim().rest_state()
    assert np.abs(rest_eigenvalues(gl.load_model(DEFAULT_MODEL), rest)).max() <= 1.0
    assert np.abs(rest_eigenvalues(gl.load_model(onestep), rest)).max() > 1.0 + 1e-3
