"""``gnnmpc-lite plant``: a plant's description, fingerprint and tip reach for its input bounds (or --limit)."""

import re
from pathlib import Path

import numpy as np
import pytest

from gnnmpc_lite.cli import main

pytest.importorskip("mujoco", reason="the plants need the `sim` extra (mujoco)")

ROOT = Path(__file__).resolve().parents[2]


def _figures(out: str) -> tuple:
    m = re.search(r"min ([\d.]+) mm, median ([\d.]+) mm, max ([\d.]+) mm", out)
    return tuple(float(v) for v in m.groups())


def test_plant_prints_the_reach_measure_reach_finds_and_limit_changes_it(capsys):
    from gnnmpc_lite.fingerprint import plant_fingerprint
    from gnnmpc_lite.sim.trunk import TrunkSim
    from gnnmpc_lite.sim.workspace import measure_reach

    assert main(["plant", "--directions", "4"]) == 0
    out = capsys.readouterr().out
    assert "nodes M = 4, inputs nu = 6, dt = 0.01 s" in out and "u_min -8, u_max 8" in out
    assert f"fingerprint {plant_fingerprint().fingerprint}" in out
    _, radius, _ = measure_reach(TrunkSim(), n_directions=4)
    assert _figures(out) == pytest.approx((1e3 * radius.min(), 1e3 * np.median(radius), 1e3 * radius.max()), abs=0.06)
    assert main(["plant", "--directions", "4", "--limit", "4"]) == 0
    half = _figures(capsys.readouterr().out)
    assert 0.3 * _figures(out)[0] < half[0] < 0.8 * _figures(out)[0]  # half the tendon travel, less reach


def test_plant_reach_restores_the_bounds_and_refuses_what_it_cannot_measure(capsys):
    from gnnmpc_lite.cli.plant import plant_reach
    from gnnmpc_lite.sim.trunk import TrunkSim

    sim = TrunkSim()
    reach = plant_reach(sim, 2, limit=2.0)
    assert reach["u_max"] == [2.0] * 6 and sim.u_max.tolist() == [8.0] * 6 and sim.u_min.tolist() == [-8.0] * 6
    with pytest.raises(ValueError, match="--limit"):
        plant_reach(sim, 2, limit=-1.0)
    assert main(["plant", "--plant", "hil"]) == 2  # a robot-like plant: no settle to hold it still
    assert "simulated trunk-like plant" in capsys.readouterr().err
    assert main(["plant", "--plant", "hil", "--no-reach"]) == 0
