r"""The motor-to-tendon transmission of the hardware-like trunk: spool backlash and tendon slack.

Backlash (play, dead band). The spool is coupled to the motor shaft through a gap of total width :math:`b`
(degrees): the spool angle :math:`s` only moves when the shaft :math:`\theta` pushes it at one side of the gap,

.. math::  s_n = \min\bigl(\max(s_{n-1},\; \theta_n - b/2),\; \theta_n + b/2\bigr),

so :math:`|\theta_n - s_n| \le b/2` always, and after a reversal the shaft travels :math:`b` before the spool
follows (the play operator; Tao & Kokotovic 1996).

Tendon slack. A tendon pair whose pretension is lost winds up :math:`\sigma` mm before either tendon pulls: the
effective antagonistic contraction is the dead zone

.. math::  a^{\mathrm{eff}} = \operatorname{sign}(a)\, \max(|a| - \sigma, 0).

:func:`slack_split` turns a slack into the simulator's reduced pretension plus the remaining dead zone (a slack up
to the pretension only softens the pair near zero; beyond it both tendons are loose there).
"""

from __future__ import annotations

import numpy as np

from .._checks import as_float_array

__all__ = ["Backlash", "dead_zone", "slack_split"]


class Backlash:
    r"""The play operator per channel (module docstring).

    Parameters
    ----------
    width : float or array_like, shape (n,)
        Total gap :math:`b \ge 0` per channel (0: a rigid coupling).
    n : int
        Number of channels.
    """

    def __init__(self, width, n: int):
        self.width = np.broadcast_to(as_float_array(width, "width"), (int(n),)).copy()
        if np.any(self.width < 0):
            raise ValueError(f"`width` must be >= 0, got {self.width}")
        self.output = None

    def reset(self, value=None) -> None:
        """Centre the gap on ``value`` (n,) (``None``: on the next input)."""
        self.output = None if value is None else np.array(value, dtype=float)

    def __call__(self, theta) -> np.ndarray:
        r"""Shaft angles :math:`\theta_n` (n,) -> spool angles :math:`s_n` (n,)."""
        theta = np.asarray(theta, dtype=float)
        if self.output is None:
            self.output = theta.copy()
        half = 0.5 * self.width
        self.output = np.minimum(np.maximum(self.output, theta - half), theta + half)
        return self.output.copy()


def dead_zone(a, sigma) -> np.ndarray:
    r""":math:`\operatorname{sign}(a) \max(|a| - \sigma, 0)`, elementwise (``sigma >= 0``)."""
    a = np.asarray(a, dtype=float)
    return np.sign(a) * np.maximum(np.abs(a) - sigma, 0.0)


def slack_split(slack_mm: float, pretension_mm: float) -> tuple[float, float]:
    """``(pretension left, dead zone)`` in mm for a tendon slack of ``slack_mm`` on a pair pretensioned by
    ``pretension_mm``: the slack first eats the pretension, the rest is a dead zone around zero input."""
    slack, pre = float(slack_mm), float(pretension_mm)
    if slack < 0:
        raise ValueError(f"`slack_mm` must be >= 0, got {slack_mm!r}")
    return max(pre - slack, 0.0), max(slack - pre, 0.0)
