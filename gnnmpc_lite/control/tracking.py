r"""Closed-loop tracking: run a controller on a plant along a reference, summarise, plot, export.

The run (:func:`run_tracking`) has two phases. During the *settle* phase (``settle_seconds``) the reference
holds its first sample at rest, so the plant moves from its reset pose to the path's start; then the
*tracking* phase follows the reference for ``seconds``. Errors are the Euclidean distance of the plant's
true end-effector position (without measurement noise) from the reference at the same instant,

.. math::

    e_n = \lVert p^{M-1}(t_n) - p^{M-1,\mathrm{ref}}(t_n) \rVert_2, \qquad n = 0, \dots, T,

over the tracking phase only; step times cover every control step of both phases (the first includes
the QP solver's set-up).
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .._checks import same_period
from ..progress import ProgressBar, progress_on
from ..timing import blas_threads
from .controller import SQPRTIController
# the trunk's MPC lives in trunk_mpc; its names stay importable from here, where the closed-loop runs use them
from .trunk_mpc import (PLAIN_TUNING, TRUNK_OFFSET_FREE, TRUNK_OPTIONS, TRUNK_TUNING, TUNING_HALF_RANGE,  # noqa: F401
                        trunk_controller, trunk_ocp, warm_solver)
from .summary import TrackingSummary

__all__ = ["PLAIN_TUNING", "STEP_HOLD_S", "TRUNK_OFFSET_FREE", "TRUNK_OPTIONS", "TRUNK_TUNING", "TUNING_HALF_RANGE",
           "TrackingResult", "controller_label", "make_reference", "run_tracking", "trunk_controller", "trunk_ocp",
           "warm_solver"]


@dataclass(eq=False)
class TrackingResult:
    r"""The record of one closed-loop run (tracking phase unless said otherwise).

    Attributes
    ----------
    t : ndarray, shape (T+1,)
        Time since the start of tracking (s).
    x : ndarray, shape (T+1, M, 6)
        True plant states.
    x_ref : ndarray, shape (T+1, M, 6)
        Reference at the same instants.
    u : ndarray, shape (T, nu)
        Applied inputs.
    node : int
        Index of the tracked end-effector node.
    timings : dict of ndarray, shape (S,)
        Controller step times in seconds per :data:`~gnnmpc_lite.control.controller.TIMING_KEYS`, all ``S`` steps
        (settle and tracking).
    statuses : list of str
        QP status of every step, settle and tracking.
    qp_failures : int
        Failed QPs over the whole run, settle and tracking (the stricter count).
    plans : dict of int -> ndarray, shape (N+1, 3)
        Predicted end-effector path of the MPC plan made at tracking step ``n`` (every ``plan_every`` steps).
    settle_steps : int
    controller : str
        What ran (:func:`controller_label`), e.g. ``"SQP-RTI"``; named in the plot.
    """

    t: np.ndarray
    x: np.ndarray
    x_ref: np.ndarray
    u: np.ndarray
    node: int
    timings: dict
    statuses: list
    qp_failures: int
    plans: dict = field(default_factory=dict)
    settle_steps: int = 0
    controller: str = "MPC"

    @property
    def errors_mm(self) -> np.ndarray:
        """End-effector position error (mm), shape (T+1,)."""
        return 1e3 * np.linalg.norm(self.x[:, self.node, :3] - self.x_ref[:, self.node, :3], axis=1)

    @property
    def error_vectors_mm(self) -> np.ndarray:
        """End-effector position minus reference (mm), shape (T+1, 3): its horizontal part is ``[:, :2]``, its
        vertical part ``[:, 2]`` (a trunk's offset is mostly vertical)."""
        return 1e3 * (self.x[:, self.node, :3] - self.x_ref[:, self.node, :3])

    def error_parts(self) -> dict:
        """Mean horizontal and vertical end-effector error (mm): ``mean_xy_error_mm``, ``mean_z_error_mm`` (of
        ``|z|``) and ``mean_signed_z_mm``."""
        d = self.error_vectors_mm
        return {"mean_xy_error_mm": float(np.mean(np.hypot(d[:, 0], d[:, 1]))),
                "mean_z_error_mm": float(np.mean(np.abs(d[:, 2]))), "mean_signed_z_mm": float(np.mean(d[:, 2]))}

    def summary(self) -> TrackingSummary:
        """``mean_error_mm, max_error_mm, step_time_median_ms, step_time_p95_ms, step_time_max_ms, qp_failures``: a
        ``dict`` whose ``str`` is one line of rounded figures with units (:class:`TrackingSummary`)."""
        e, st = self.errors_mm, 1e3 * self.timings["total"]
        return TrackingSummary({
            "mean_error_mm": float(np.mean(e)),
            "max_error_mm": float(np.max(e)),
            "step_time_median_ms": float(np.median(st)),
            "step_time_p95_ms": float(np.percentile(st, 95)),
            "step_time_max_ms": float(np.max(st)),
            "qp_failures": int(self.qp_failures),
        })

    def periods(self, budget_ms: float | None = None) -> dict:
        r"""The control period's thread CPU over the tracking steps (ms): ``period_median_ms``, ``period_p95_ms``,
        ``period_p99_ms``, ``period_max_ms`` (feedback + preparation, the clock a budget is measured on,
        :mod:`gnnmpc_lite.timing`), ``feedback_median_ms``, ``feedback_p95_ms``, ``feedback_max_ms`` (from the
        measurement to the input), ``periods``; with ``budget_ms`` also ``budget_ms`` and ``over_budget`` (how many
        periods exceed it). A controller at a fixed rate is judged by its worst period, not its median."""
        n = self.u.shape[0]
        cpu = 1e3 * np.asarray(self.timings["cpu"])[-n:]
        fb = 1e3 * np.asarray(self.timings.get("feedback_cpu", self.timings["cpu"]))[-n:]
        out = {"period_median_ms": float(np.median(cpu)), "period_p95_ms": float(np.percentile(cpu, 95)),
               "period_p99_ms": float(np.percentile(cpu, 99)), "period_max_ms": float(np.max(cpu)),
               "feedback_median_ms": float(np.median(fb)), "feedback_p95_ms": float(np.percentile(fb, 95)),
               "feedback_max_ms": float(np.max(fb)), "periods": int(n)}
        if budget_ms is not None:
            out.update(budget_ms=float(budget_ms), over_budget=int(np.sum(cpu > budget_ms)))
        return out

    def timing_breakdown(self) -> dict:
        """Median and 95th percentile (ms) of every timing key: ``{key: (median, p95)}``."""
        return {k: (float(np.median(1e3 * v)), float(np.percentile(1e3 * v, 95))) for k, v in self.timings.items()}

    def plot(self, path=None, *, title: str | None = None):
        """Reference (dashed) vs trajectory in the horizontal plane with the MPC plans in grey, and the error
        over time; the right panel names the controller (:attr:`controller`) and its step times, ``title`` (e.g.
        the shape and the model) heads the figure. Saved to ``path`` if given; returns the matplotlib figure."""
        import matplotlib

        if path is not None:
            matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt

        i = self.node
        fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 4.6), gridspec_kw={"width_ratios": [1.1, 1.4]})
        for n, plan in sorted(self.plans.items()):  # wide light-grey strokes, so they show under the path
            ax.plot(1e3 * plan[:, 0], 1e3 * plan[:, 1], color="0.55", lw=3.5, alpha=0.45, zorder=1,
                    solid_capstyle="butt", label="MPC plans (horizon)" if n == min(self.plans) else None)
            ax.plot(1e3 * plan[-1, 0], 1e3 * plan[-1, 1], "o", color="0.45", ms=2.5, zorder=2)
        ax.plot(1e3 * self.x[:, i, 0], 1e3 * self.x[:, i, 1], color="C0", lw=1.3, zorder=3, label="end effector")
        ax.plot(1e3 * self.x_ref[:, i, 0], 1e3 * self.x_ref[:, i, 1], "k--", lw=1.0, zorder=4, label="reference")
        ax.set_xlabel("x [mm]")
        ax.set_ylabel("y [mm]")
        ax.set_aspect("equal", adjustable="datalim")
        ax.legend(loc="upper right", fontsize=8)
        s = self.summary()
        ax.set_title(f"end-effector error: mean {s['mean_error_mm']:.2f} mm, max {s['max_error_mm']:.2f} mm")
        d = self.error_vectors_mm
        ax2.plot(self.t, self.errors_mm, color="C3", lw=1.0, label="3-D")
        ax2.plot(self.t, np.hypot(d[:, 0], d[:, 1]), color="C0", lw=0.8, alpha=0.8, label="horizontal (x, y)")
        ax2.plot(self.t, np.abs(d[:, 2]), color="C2", lw=0.8, alpha=0.8, label="vertical |z|")
        ax2.legend(fontsize=8, loc="upper right")
        ax2.set_xlabel("t since the end of the settle phase [s]")
        ax2.set_ylabel("end-effector error [mm]")
        ax2.grid(alpha=0.3)
        ax2.set_title(f"{self.controller} step: median {s['step_time_median_ms']:.1f} ms, "
                      f"p95 {s['step_time_p95_ms']:.1f} ms")
        if title:
            fig.suptitle(title)
        fig.tight_layout()
        if path is not None:
            from ..io import save_figure

            save_figure(fig, path)
        return fig

    def to_csv(self, path) -> Path:
        """One row per tracking sample: ``t``, reference and end-effector position (m), error (mm), inputs."""
        from ..io import atomic_open

        path = Path(path)
        i, nu = self.node, self.u.shape[1]
        u = np.vstack([self.u, np.full((1, nu), np.nan)])  # no input after the last sample
        with atomic_open(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["t", "ref_x", "ref_y", "ref_z", "ee_x", "ee_y", "ee_z", "error_mm"]
                       + [f"u{j}" for j in range(nu)])
            for n in range(self.t.size):
                w.writerow([f"{self.t[n]:.4f}", *(f"{v:.6e}" for v in self.x_ref[n, i, :3]),
                            *(f"{v:.6e}" for v in self.x[n, i, :3]), f"{self.errors_mm[n]:.6g}",
                            *("" if np.isnan(v) else f"{v:.6e}" for v in u[n])])
        return path

    def to_json(self, path, budget_ms: float | None = None, extra: dict | None = None) -> Path:
        """The :meth:`summary` and the :meth:`periods` (against ``budget_ms`` if given) as one JSON object, with the
        entries of ``extra`` (e.g. the reference's size) after them."""
        from ..io import write_atomic

        out = self.summary() | self.periods(budget_ms) | dict(extra or {})
        return write_atomic(path, json.dumps(out, indent=2) + "\n")


def controller_label(controller) -> str:
    """A short name of what ``controller`` runs, for plots and reports: ``"SQP-RTI"`` (:class:`SQPRTIController`),
    ``"linear MPC (lifted)"`` (the Koopman MPC), with ``" on the delay state"`` (``"memory state"``) for the wrapper of
    a delay-embedded (memory) model, :class:`~gnnmpc_lite.control.encoded.EncodedStateController`; else
    ``controller.label`` if it has one, or its class name."""
    inner = getattr(controller, "inner", None)
    if inner is not None and inner is not controller:
        return f"{controller_label(inner)} on the {getattr(controller, 'state_name', 'delay state')}"
    label = getattr(controller, "label", None)
    if isinstance(label, str) and label:
        return label
    if type(getattr(controller, "condenser", None)).__name__ == "LiftedLinearCondenser":
        return "linear MPC (lifted)"  # the controller composed with the Koopman model's lifted condenser
    names = {"SQPRTIController": "SQP-RTI"}
    return names.get(type(controller).__name__, type(controller).__name__)


def _true_state(plant, measured):
    get = getattr(plant, "true_state", None)
    return np.asarray(get() if callable(get) else measured, dtype=float)


def run_tracking(plant, controller: SQPRTIController, reference, seconds: float | None = None, *,
                 settle_seconds: float = 2.0, plan_every: int = 20, seed=None, progress=None,
                 threads: int | None = 1) -> TrackingResult:
    r"""Run ``controller`` on ``plant`` along ``reference`` (settle phase, then tracking; module docstring).

    Parameters
    ----------
    plant : object
        ``dt``, ``reset(seed=None) -> x (M, 6)``, ``step(u (nu,)) -> x (M, 6)``; ``true_state()`` if it has
        one is used for the errors (e.g. ``TrunkSim`` with measurement noise).
    controller : SQPRTIController
        Reset here; its reference is replaced by the settle-padded ``reference``.
    reference : Reference
        At the plant's sampling period.
    seconds : float, optional
        Tracking duration; default the whole reference.
    settle_seconds : float
        Duration of the settle phase.
    plan_every : int
        Record the MPC plan's predicted end-effector path every this many tracking steps (0: never).
    seed : int, optional
        Passed to ``plant.reset``.
    progress : None, bool or callable
        A bar of the steps on stderr: ``None`` (default) only when stderr is a terminal, ``True`` always,
        ``False`` never (:mod:`gnnmpc_lite.progress`); a callable is called as ``progress(step, total)`` every 100
        steps instead.
    threads : int or None
        BLAS threads during the loop (:func:`blas_threads`); ``None`` leaves the BLAS default.

    Returns
    -------
    TrackingResult
    """
    if not same_period(reference.dt, plant.dt):
        raise ValueError(f"reference dt={reference.dt} must equal the plant's dt={plant.dt}")
    T = reference.n_steps - 1 if seconds is None else int(round(seconds / plant.dt))
    if T < 1:
        raise ValueError(f"`seconds` must cover at least one step, got {seconds}")
    S = int(round(settle_seconds / plant.dt))
    if not callable(progress):
        progress = ProgressBar("steps") if progress_on(progress) else None
    node = int(reference.tracked[-1])
    padded = reference.hold_start(S)
    controller.reset()
    controller.set_reference(padded)
    with blas_threads(threads):
        return _loop(plant, controller, padded, S, T, node, plan_every, seed, progress)


def _loop(plant, controller, padded, S, T, node, plan_every, seed, progress) -> TrackingResult:
    x_ref = padded.window(S, T + 1)
    x = plant.reset(seed=seed)
    xs = np.empty((T + 1,) + x.shape)
    us = np.empty((T, controller.ocp.nu))
    plans = {}
    for n in range(S + T):
        if n == S:
            xs[0] = _true_state(plant, x)
        u = controller.step(x)
        k = n - S
        if k >= 0:
            us[k] = u
            if plan_every and k % plan_every == 0:
                pred = controller.plan_states()
                if pred is not None:
                    plans[k] = pred[:, node, :3]
        x = plant.step(u)
        if k >= 0:
            xs[k + 1] = _true_state(plant, x)
        if progress is not None and ((n + 1) % 100 == 0 or n + 1 == S + T):
            progress(n + 1, S + T)
    return TrackingResult(t=np.arange(T + 1) * plant.dt, x=xs, x_ref=x_ref, u=us, node=node,
                          timings=controller.timings, statuses=list(controller.statuses),
                          qp_failures=controller.failures, plans=plans, settle_steps=S,
                          controller=controller_label(controller))


#: ``make_reference("step", ...)``: how long the end effector holds the path's start before the step (s; half the
#: run if that is shorter).
STEP_HOLD_S = 1.0


def make_reference(shape: str, radius_mm: float, period: float, seconds: float, rest_pose, dt: float,
                   arc: bool = True, base=None, orientation=None, lift: float = 0.0):
    """The CLI's reference: a circle of radius ``radius_mm``, a figure-eight of half-width ``radius_mm``, or a step
    of ``radius_mm`` along ``x`` after :data:`STEP_HOLD_S` (or half of ``seconds``) at the start (``period`` is
    not used by the step); ``arc``: on the trunk's reachable surface, ``lift``: on the surface a sideways offset
    ``d`` raises by ``lift d^2`` (1/m, with ``arc=False``); ``base``, ``orientation``: the plant's base point (3,)
    and frame (3, 3), default the origin and the world frame; see :mod:`gnnmpc_lite.control.references`."""
    from .references import circle, figure_eight, step

    kw = dict(rest_pose=rest_pose, seconds=seconds, dt=dt, arc=arc, base=base, orientation=orientation, lift=lift)
    if shape == "step":
        return step(1e-3 * radius_mm, min(STEP_HOLD_S, 0.5 * seconds), **kw)
    make = {"circle": circle, "figure8": figure_eight}.get(shape)
    if make is None:
        raise ValueError(f"`shape` must be 'circle', 'figure8' or 'step', got {shape!r}")
    return make(1e-3 * radius_mm, period, **kw)
