"""Plain records a model file stores as JSON, without pickles: the stability report of a trained model (what
:func:`~gnnmpc_lite.train.stability.stability_report` computes, :func:`~gnnmpc_lite.io.load_report` reads) and the
stamp of the plant it was trained on (:func:`~gnnmpc_lite.fingerprint.plant_fingerprint`,
:func:`~gnnmpc_lite.io.load_plant_stamp`)."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, fields

import numpy as np

__all__ = ["PlantStamp", "StabilityReport"]


@dataclass(frozen=True)
class StabilityReport:
    """Figures of :func:`~gnnmpc_lite.train.stability.stability_report`; plain floats and tuples, so it round-trips as JSON.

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
    data : str
        What the figures were computed on (a dataset file and its trajectories; ``""``: not recorded).
    computed : str
        When, as an ISO 8601 UTC time (``""``: not recorded).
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
    data: str = ""
    computed: str = ""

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

    def provenance(self) -> str:
        """Where and when the figures were computed, as a phrase (``"computed on X at T"``), or that it is unknown."""
        if not (self.data or self.computed):
            return "its data and time were not recorded"
        return "computed" + (f" on {self.data}" if self.data else "") + (f" at {self.computed}" if self.computed
                                                                          else "")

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


@dataclass(frozen=True)
class PlantStamp:
    """The plant a model was trained on, as its file records it (:func:`~gnnmpc_lite.io.load_plant_stamp`).

    Attributes
    ----------
    fingerprint : str
        16 hex digits of the SHA-256 of the plant's canonical description
        (:func:`~gnnmpc_lite.fingerprint.plant_fingerprint`).
    plant : str
        A name for messages (the description file and its ``name``, or the built-in trunk).
    family : bool
        True for a family generator: the fingerprint leaves out the member's size, so every member matches.
    wraps : str, optional
        The fingerprint of the plant whose physics this one wraps (the ``hil`` profile wraps the built-in trunk with
        its actuators and sensing): a model of that plant is accepted on this one, with a note.
    """

    fingerprint: str
    plant: str
    family: bool = False
    wraps: str | None = None

    def __post_init__(self):
        if not (isinstance(self.fingerprint, str) and len(self.fingerprint) == 16
                and all(c in "0123456789abcdef" for c in self.fingerprint)):
            raise ValueError(f"`fingerprint` must be 16 lower-case hex digits, got {self.fingerprint!r}")
        if not isinstance(self.plant, str):
            raise TypeError(f"`plant` must be a str, got {type(self.plant).__name__}")
        if not isinstance(self.family, bool):
            raise TypeError(f"`family` must be a bool, got {type(self.family).__name__}")
        if self.wraps is not None and not (isinstance(self.wraps, str) and len(self.wraps) == 16):
            raise ValueError(f"`wraps` must be None or a 16-digit fingerprint, got {self.wraps!r}")

    def to_json(self) -> str:
        """The stamp as a JSON object (``wraps`` only where it is set)."""
        d = asdict(self)
        if d["wraps"] is None:
            del d["wraps"]
        return json.dumps(d, sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> "PlantStamp":
        """Inverse of :meth:`to_json`; refuses unknown or missing fields by name (``wraps`` is optional)."""
        d = json.loads(text)
        names = {f.name for f in fields(cls)}
        if not isinstance(d, dict) or set(d) - names or names - {"wraps"} - set(d):
            raise ValueError(f"a plant stamp needs fields {sorted(names)}, got "
                             f"{sorted(d) if isinstance(d, dict) else type(d).__name__}")
        return cls(**d)
