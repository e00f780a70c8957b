r"""Stability report of a trained model: spectral radii of its linearization and open-loop errors.

A model that is accurate over one step can still be open-loop unstable: its linearization
:math:`x_{k+1} \approx A_k x_k + B_k u_k + c_k` (Section III-B of Eberhard et al.) has an eigenvalue outside the
unit circle, and a rollout drifts away however small the one-step error. Physical robots that hang at rest are
stable there, so a trustworthy model should be too. The report holds

* :math:`\rho(A)` at rest: the spectral radius of the dense :math:`A` (``(6M, 6M)``, built from
  :meth:`~gnnmpc_lite.linear.LinearGraphDynamics.sparse_A`) linearized at a rest state with zero input, and the
  number of eigenvalues with :math:`|\lambda| > 1 + \mathrm{tol}`;
* :math:`\rho(A_k)` along validation data: median, 90th percentile and maximum over sampled states and inputs;
* the open-loop end-effector RMSE (the metric of Table I, :func:`gnnmpc_lite.data.open_loop_rmse`) over
  held-out windows of each horizon (0.5 s and 1 s by default): mean, median and maximum.

The model is called *open-loop unstable* when :math:`\rho(A) > 1 + \mathrm{tol}` at rest (``tol = 1e-3``).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, fields

import numpy as np

from ._checks import as_float_array
from .data import Dataset, open_loop_rmse, windows

__all__ = ["StabilityReport", "rest_from_data", "spectral_radius", "stability_report"]

NX = 6


def spectral_radius(lin, k: int = 0) -> float:
    r""":math:`\max_j |\lambda_j(A_k)|` of stage ``k`` of a ``LinearGraphDynamics``, from the dense ``(6M, 6M)`` matrix."""
    return float(np.max(np.abs(np.linalg.eigvals(lin.sparse_A(k).toarray()))))


def rest_from_data(x) -> np.ndarray:
    """A rest state ``(M, 6)`` from trajectories ``x (n, T+1, M, 6)``: the median of their initial states, velocity 0.

    :func:`gnnmpc_lite.data.collect` records ``plant.reset()`` as each trajectory's first state, which is the rest
    pose for the plants of this package; pass ``plant.rest_state()`` instead when a plant is at hand.
    """
    x = as_float_array(x, "x", (None, None, None, NX))
    rest = np.median(x[:, 0], axis=0)
    rest[:, 3:] = 0.0
    return rest


@dataclass(frozen=True)
class StabilityReport:
    """Figures of :func:`stability_report` (module docstring); plain floats and tuples, so it round-trips as JSON.

    Attributes
    ----------
    rho_rest : float
        Spectral radius at rest with zero input.
    n_unstable_rest : int
        Eigenvalues at rest with modulus above ``1 + tol``.
    rho_val_median, rho_val_p90, rho_val_max : float
        Spectral radii along the validation data (NaN when no validation data was given).
    n_val_states : int
        Validation states linearized.
    horizons_s : tuple of float
        Open-loop horizons (seconds).
    rmse_mean_mm, rmse_median_mm, rmse_max_mm : tuple of float
        End-effector RMSE per horizon over the held-out windows (mm).
    n_windows : tuple of int
        Windows per horizon.
    tol : float
        Margin of the stability verdict.
    """

    rho_rest: float
    n_unstable_rest: int
    rho_val_median: float = float("nan")
    rho_val_p90: float = float("nan")
    rho_val_max: float = float("nan")
    n_val_states: int = 0
    horizons_s: tuple = ()
    rmse_mean_mm: tuple = ()
    rmse_median_mm: tuple = ()
    rmse_max_mm: tuple = ()
    n_windows: tuple = ()
    tol: float = 1e-3

    @property
    def unstable(self) -> bool:
        """True if the model is open-loop unstable at rest, :math:`\\rho > 1 + \\mathrm{tol}`."""
        return bool(self.rho_rest > 1.0 + self.tol)

    def to_json(self) -> str:
        """The report as a JSON object (NaN written as ``null``)."""
        d = {k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in asdict(self).items()}
        return json.dumps(d, sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> "StabilityReport":
        """Inverse of :meth:`to_json`; refuses unknown or missing fields by name."""
        d = json.loads(text)
        names = {f.name for f in fields(cls)}
        if not isinstance(d, dict) or set(d) - names or {"rho_rest", "n_unstable_rest"} - set(d):
            raise ValueError(f"a stability report needs fields {sorted(names)}, got {sorted(d) if isinstance(d, dict) else d!r}")
        d = {k: (float("nan") if v is None else tuple(v) if isinstance(v, list) else v) for k, v in d.items()}
        return cls(**d)

    def lines(self) -> list[str]:
        """Human-readable summary, one figure per line, a warning first if unstable."""
        out = []
        if self.unstable:
            out.append(f"WARNING: the model is open-loop unstable: spectral radius at rest {self.rho_rest:.4f} > "
                       f"1 + {self.tol:g} ({self.n_unstable_rest} eigenvalue(s) outside); rollouts will drift")
        out.append(f"spectral radius at rest: {self.rho_rest:.5f} ({self.n_unstable_rest} eigenvalue(s) > 1 + {self.tol:g})")
        if self.n_val_states:
            out.append(f"spectral radius along {self.n_val_states} validation states: median {self.rho_val_median:.5f}, "
                       f"90 % {self.rho_val_p90:.5f}, max {self.rho_val_max:.5f}")
        for h, mean, med, mx, n in zip(self.horizons_s, self.rmse_mean_mm, self.rmse_median_mm, self.rmse_max_mm,
                                       self.n_windows):
            out.append(f"open-loop EE RMSE over {h:g} s ({n} windows): mean {mean:.3f} mm, median {med:.3f} mm, "
                       f"max {mx:.3f} mm")
        return out


def stability_report(model, rest, x_val=None, u_val=None, *, horizons_s=(0.5, 1.0), max_states: int = 200,
                     node: int = -1, tol: float = 1e-3) -> StabilityReport:
    r"""Spectral radii of ``model``'s linearization and its open-loop errors (module docstring).

    Parameters
    ----------
    model : GNNDynamics
        Any model with ``dt``, ``nu``, ``linearize(xs, us)`` and ``rollout(x0, us)``.
    rest : array_like, shape (M, 6)
        A rest state (e.g. ``plant.rest_state()`` or :func:`rest_from_data`); linearized with zero input.
    x_val : array_like, shape (n, T+1, M, 6), optional
        Held-out trajectories (their states for the radii, their windows for the RMSE).
    u_val : array_like, shape (n, T, nu), optional
        Their inputs.
    horizons_s : sequence of float
        Open-loop window lengths in seconds (windows that do not fit in ``T`` steps are skipped).
    max_states : int
        Validation states linearized, evenly spaced over the data.
    node : int
        The end-effector node of the RMSE.
    tol : float
        Stability margin: unstable means :math:`\rho > 1 + \mathrm{tol}`.

    Returns
    -------
    StabilityReport
    """
    m = model.graph.n_node
    rest = as_float_array(rest, "rest", (m, NX))
    lin = model.linearize(rest[None], np.zeros((1, model.nu)))
    eig = np.abs(np.linalg.eigvals(lin.sparse_A(0).toarray()))
    fig = dict(rho_rest=float(eig.max()), n_unstable_rest=int(np.sum(eig > 1.0 + tol)), tol=float(tol))
    if x_val is None:
        return StabilityReport(**fig)
    x_val = as_float_array(x_val, "x_val", (None, None, m, NX))
    u_val = as_float_array(u_val, "u_val", (x_val.shape[0], x_val.shape[1] - 1, model.nu))
    n, t = u_val.shape[:2]
    pick = np.unique(np.linspace(0, n * t - 1, min(int(max_states), n * t)).astype(int))
    lin = model.linearize(x_val[:, :-1].reshape(-1, m, NX)[pick], u_val.reshape(-1, model.nu)[pick])
    rho = np.array([spectral_radius(lin, k) for k in range(lin.horizon)])
    fig.update(rho_val_median=float(np.median(rho)), rho_val_p90=float(np.quantile(rho, 0.9)),
               rho_val_max=float(rho.max()), n_val_states=int(rho.size))
    ds = Dataset(x_val, u_val, np.arange(n), model.dt, {})
    hs, means, meds, maxs, counts = [], [], [], [], []
    for h in horizons_s:
        steps = int(round(float(h) / model.dt))
        if not 1 <= steps <= t:
            continue
        rmse = 1e3 * open_loop_rmse(model, *windows(ds, steps), node=node)
        hs.append(float(h)), means.append(float(rmse.mean())), meds.append(float(np.median(rmse)))
        maxs.append(float(rmse.max())), counts.append(int(rmse.size))
    return StabilityReport(**fig, horizons_s=tuple(hs), rmse_mean_mm=tuple(means), rmse_median_mm=tuple(meds),
                           rmse_max_mm=tuple(maxs), n_windows=tuple(counts))
