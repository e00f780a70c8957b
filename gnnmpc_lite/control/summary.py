"""The tracking summary: a plain ``dict`` of figures (JSON as it is) that prints as one rounded line with units."""

from __future__ import annotations

__all__ = ["TrackingSummary"]

#: The figures of :meth:`~gnnmpc_lite.control.tracking.TrackingResult.summary`, in print order, with their labels.
LABELS = {"mean_error_mm": "mean error", "max_error_mm": "max error", "step_time_median_ms": "step median",
          "step_time_p95_ms": "p95", "step_time_max_ms": "max"}


def _figure(value: float) -> str:
    """Three significant digits, no exponent for the sizes a tracking run has (0.01 ... 99999)."""
    return f"{value:.3g}" if abs(value) < 1000 else f"{value:.0f}"


class TrackingSummary(dict):
    """``{figure: value}`` of a tracking run (``mean_error_mm``, ``max_error_mm``, ``step_time_median_ms``,
    ``step_time_p95_ms``, ``step_time_max_ms``, ``qp_failures``): a ``dict`` in every respect (``json.dumps``,
    ``summary["mean_error_mm"]``, ``==`` a dict), whose ``str`` is one line of figures rounded to three
    significant digits with their units.

    Examples
    --------
    >>> print(TrackingSummary(mean_error_mm=3.21456, max_error_mm=7.9, step_time_median_ms=17.61,
    ...                       step_time_p95_ms=21.349, step_time_max_ms=30.0, qp_failures=0))
    mean error 3.21 mm, max error 7.9 mm; step median 17.6 ms, p95 21.3 ms, max 30 ms; 0 QP failures
    """

    def __str__(self) -> str:
        errors = [f"{LABELS[k]} {_figure(self[k])} mm" for k in ("mean_error_mm", "max_error_mm") if k in self]
        steps = [f"{LABELS[k]} {_figure(self[k])} ms" for k in ("step_time_median_ms", "step_time_p95_ms",
                                                               "step_time_max_ms") if k in self]
        parts = [", ".join(errors), ", ".join(steps)]
        if "qp_failures" in self:
            parts.append(f"{self['qp_failures']} QP failure" + ("" if self["qp_failures"] == 1 else "s"))
        rest = [f"{k} {_figure(v) if isinstance(v, float) else v}" for k, v in self.items()
                if k not in LABELS and k != "qp_failures"]
        return "; ".join(p for p in parts + rest if p)
