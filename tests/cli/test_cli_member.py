"""Any member of the local trunk family from the command line: a plant file of any size (and ``--nodes M``), the
family model moved onto it, the tuning and the reference's size from the plant, the period figures reported."""

import json
import re
from pathlib import Path

import numpy as np
import pytest

from gnnmpc_lite.cli import main

pytest.importorskip("mujoco")

PLANTS = Path(__file__).resolve().parents[2] / "data" / "plants"
PERIOD_KEYS = ("period_median_ms", "period_p95_ms", "period_p99_ms", "period_max_ms", "feedback_median_ms",
               "periods", "budget_ms", "over_budget")


def _track(capsys, tmp_path, *argv):
    out = tmp_path / "s.json"
    assert main(["track", "--seconds", "0.3", "--settle", "0.2", "--json", str(out), *argv]) == 0
    cap = capsys.readouterr()
    summary = json.loads(out.read_text())
    assert summary == json.loads(cap.out)  # the file holds what stdout shows
    return summary, cap.err


def test_track_on_a_100_disc_member_moves_the_family_model_and_reports_the_periods(tmp_path, capsys):
    s, err = _track(capsys, tmp_path, "--plant", str(PLANTS / "local_trunk_100.json"))
    for key in PERIOD_KEYS:
        assert key in s, key
    assert s["periods"] == 30 and 0 <= s["over_budget"] <= 30 and s["budget_ms"] > 0
    assert s["period_max_ms"] >= s["period_p99_ms"] >= s["period_median_ms"] > 0
    assert s["step"] == "fast" and s["qp_failures"] == 0  # auto: every lever on a GNN of 100 nodes
    assert 0.5 < s["reference_mm"] < 1.0  # 0.4 of the member's reach (about 1.9 mm)
    assert np.isfinite(s["mean_error_mm"]) and s["mean_error_mm"] < 0.3 * s["reference_mm"]
    assert "on M=100 nodes" in err and "step fast (auto)" in err
    assert re.search(r"period \(thread CPU, 30 tracking steps\): median [0-9.]+ ms, p95 [0-9.]+, p99 [0-9.]+, "
                     r"max [0-9.]+; feedback median [0-9.]+ ms; \d+ over the budget of [0-9.]+ ms", err)


def test_nodes_builds_a_member_of_another_size_from_a_family_file(tmp_path, capsys):
    s, err = _track(capsys, tmp_path, "--plant", str(PLANTS / "local_trunk_30.json"), "--nodes", "50",
                    "--shape", "step", "--radius-frac", "0.2", "--step", "exact")
    from gnnmpc_lite.control.member import member_radius

    assert "on M=50 nodes" in err and "step exact" in err
    assert s["nodes"] == 50 and s["step"] == "exact" and s["reference_mm"] == 1e3 * member_radius(50, 0.2)
    s2, _ = _track(capsys, tmp_path, "--plant", str(PLANTS / "local_trunk_30.json"), "--nodes", "50",
                   "--radius-mm", "0.5", "--shape", "figure8", "--step", "exact")
    assert s2["reference_mm"] == 0.5 and s2["nodes"] == 50  # --radius-mm overrides the fraction


@pytest.mark.parametrize("argv, match", [
    (["--nodes", "50"], r"--nodes 50 needs --plant with a family generator .* got the built-in trunk"),
    (["--plant", "hil", "--nodes", "50"], r"--nodes 50 needs --plant .* got hil"),
    (["--plant", str(PLANTS / "trunk.json"), "--nodes", "50"],
     r"the number of nodes can be set only for a family generator \(local_trunk, trunk_family\); this plant's "
     r"model is 'trunk'"),
    (["--plant", str(PLANTS / "asl_trunk.json"), "--nodes", "50"], r"this plant's model is 'asl_trunk'"),
    (["--plant", str(PLANTS / "local_trunk_30.json"), "--nodes", "0"], r"an int in \[1, 1000\], got 0"),
    (["--radius-frac", "0.3"], r"`--radius-frac` 0.3 needs a plant whose reach is known"),
    (["--plant", str(PLANTS / "local_trunk_30.json"), "--radius-frac", "2"], r"fraction of the reach in \(0, 1\]"),
    (["--plant", str(PLANTS / "local_trunk_100.json"), "--model", "data/trunk_gnn.npz"],
     r"trunk_gnn.npz is a gnn model on M=4 nodes but the plant has M=100: it cannot be moved"),
    (["--plant", str(PLANTS / "local_trunk_100.json"), "--model", "data/trunk_mlp.npz"],
     r"trunk_mlp.npz is a mlp model on M=4 nodes but the plant has M=100: only a family GNN"),
])
def test_what_cannot_run_on_a_member_is_refused_by_name(capsys, argv, match, monkeypatch):
    monkeypatch.chdir(PLANTS.parents[1])
    assert main(["track", "--seconds", "0.1", *argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith("gnnmpc-lite track: error:") and re.search(match, err), err


def test_collect_evaluate_and_report_take_a_member_of_any_size(tmp_path, capsys):
    plant = ["--plant", str(PLANTS / "local_trunk_30.json"), "--nodes", "40"]
    data = tmp_path / "d40.npz"
    assert main(["collect", "--out", str(data), "--n-traj", "1", "--seconds", "1.2", *plant]) == 0
    capsys.readouterr()
    assert main(["evaluate", "--data", str(data), *plant]) == 0  # the family model, moved onto M = 40
    cap = capsys.readouterr()
    assert cap.out.splitlines()[-1].startswith("local_trunk_gnn.npz") and "+-" in cap.out
    assert main(["evaluate", "--data", str(data), "--plant", str(PLANTS / "local_trunk_100.json")]) == 2
    assert "has M=40 nodes but the plant has M=100" in capsys.readouterr().err
    family = str(PLANTS.parent / "local_trunk_gnn.npz")
    stored = Path(family).read_bytes()
    assert main(["report", family, "--data", str(data), "--max-states", "5", *plant]) == 0  # the moved model's
    out = capsys.readouterr().out
    assert "not stored: the report is of the model moved onto the 40-node member" in out
    assert Path(family).read_bytes() == stored  # printed only
    assert main(["report", family, "--data", str(data), "--max-states", "5", "--no-store", *plant]) == 0
    assert "spectral radius" in capsys.readouterr().out.lower()


def test_every_member_option_has_a_help_line(capsys):
    for command, options in (("track", ("--nodes", "--radius-frac", "--shape", "--step", "--radius-mm", "--model")),
                             ("collect", ("--nodes",)), ("evaluate", ("--nodes",)), ("report", ("--nodes",))):
        with pytest.raises(SystemExit):
            main([command, "--help"])
        text = " ".join(capsys.readouterr().out.split())
        for opt in options:
            assert re.search(re.escape(opt) + r"( [A-Z{][^ ]*)? \w", text), (command, opt)
    with pytest.raises(SystemExit):
        main(["track", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "{auto,exact,fast}" in text and "(default: auto)" in text and "step" in text


def test_track_on_the_shipped_1000_disc_member(tmp_path, capsys):  # 50 steps: about 1.5 s
    s, err = _track(capsys, tmp_path, "--plant", str(PLANTS / "local_trunk_1000.json"))
    assert "on M=1000 nodes" in err and s["qp_failures"] == 0 and s["step"] == "fast"
    assert s["mean_error_mm"] < 0.3 * s["reference_mm"]
