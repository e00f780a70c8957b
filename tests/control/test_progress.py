"""Progress of the long calls: off when stderr is not a terminal (tests, CI), on for a terminal or when asked,
controlled by ``progress=None | True | False``; the tracking summary prints rounded figures with units and stays a
dict."""

import io
import json

import numpy as np
import pytest

from gnnmpc_lite.control.controller import SQPRTIController
from gnnmpc_lite.control.references import circle
from gnnmpc_lite.control.summary import TrackingSummary
from gnnmpc_lite.control.tracking import run_tracking
from gnnmpc_lite.ocp import tracking_ocp
from gnnmpc_lite.progress import progress_on

from .test_tracking import PointMasses


class Terminal(io.StringIO):
    def isatty(self):
        return True


def _run(progress, seconds=1.0):
    plant = PointMasses()
    ref = circle(0.02, 2.0, rest_pose=plant.rest, seconds=seconds, dt=plant.dt)
    ocp = tracking_ocp(5, 2, 2, weights=ref.weights, q_pos=1e4, q_vel=1.0, r=1e-4, u_min=plant.u_min,
                       u_max=plant.u_max)
    return run_tracking(plant, SQPRTIController(plant, ocp), ref, seconds, settle_seconds=0.5, progress=progress)


def test_progress_is_on_for_a_terminal_only_unless_asked(monkeypatch):
    monkeypatch.setattr("sys.stderr", io.StringIO())
    assert progress_on(None) is False and progress_on(True) is True and progress_on(False) is False
    monkeypatch.setattr("sys.stderr", Terminal())
    assert progress_on(None) is True and progress_on(False) is False
    with pytest.raises(TypeError, match="`progress` must be None .* got str"):
        progress_on("yes")


def test_run_tracking_shows_a_bar_on_a_terminal_and_nothing_elsewhere(monkeypatch):
    log = io.StringIO()
    monkeypatch.setattr("sys.stderr", log)
    _run(None)  # not a terminal: silent
    assert log.getvalue() == ""
    term = Terminal()
    monkeypatch.setattr("sys.stderr", term)
    _run(None)
    text = term.getvalue()
    assert "\r" in text and "100/150 steps" in text  # redrawn in place ...
    assert text.endswith("\n") and "150/150 steps" in text.splitlines()[-1].rsplit("\r", 1)[-1]  # ... ends a line
    quiet = Terminal()
    monkeypatch.setattr("sys.stderr", quiet)
    _run(False)
    assert quiet.getvalue() == ""
    forced = io.StringIO()
    monkeypatch.setattr("sys.stderr", forced)
    _run(True)  # asked for, without a terminal: whole lines, no carriage returns
    lines = forced.getvalue().splitlines()
    assert "\r" not in forced.getvalue() and lines[-1].startswith("[" + "#" * 30 + "] 150/150 steps")


def test_fit_and_collect_log_to_stderr_only_when_progress_is_on(tmp_path, capsys):
    import gnnmpc_lite as gl
    from gnnmpc_lite.data import collect

    model = gl.GNNDynamics.init(gl.chain(2), 2, 0.01, seed=0)
    rng = np.random.default_rng(0)
    x, u = rng.normal(size=(40, 2, 6)), rng.normal(size=(40, 2))
    gl.fit(model, x, u, x, config=gl.TrainConfig(epochs=2))
    assert capsys.readouterr() == ("", "")  # stderr is not a terminal here
    gl.fit(model, x, u, x, config=gl.TrainConfig(epochs=2), progress=True)
    out, err = capsys.readouterr()
    assert out == "" and sum(line.startswith("epoch") for line in err.splitlines()) == 2
    plant = PointMasses()
    signal = lambda n, r: r.normal(size=(n, 2))  # noqa: E731
    collect(plant, signal, tmp_path / "d.npz", n_traj=2, steps=5, seed=0)
    assert capsys.readouterr() == ("", "")
    collect(plant, signal, tmp_path / "e.npz", n_traj=2, steps=5, seed=0, progress=True)
    assert "2/2 trajectories" in capsys.readouterr().err
    with pytest.raises(TypeError, match="progress"):
        collect(plant, signal, tmp_path / "f.npz", n_traj=1, steps=5, seed=0, progress="on")


def test_the_summary_prints_rounded_figures_with_units_and_stays_a_dict():
    s = _run(False).summary()
    assert isinstance(s, dict) and json.loads(json.dumps(s)) == s
    text = str(s)
    assert text == (f"mean error {s['mean_error_mm']:.3g} mm, max error {s['max_error_mm']:.3g} mm; step median "
                    f"{s['step_time_median_ms']:.3g} ms, p95 {s['step_time_p95_ms']:.3g} ms, max "
                    f"{s['step_time_max_ms']:.3g} ms; 0 QP failures")
    assert str(TrackingSummary(mean_error_mm=1234.5, qp_failures=1)) == "mean error 1234 mm; 1 QP failure"
