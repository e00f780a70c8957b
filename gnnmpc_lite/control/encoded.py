r"""The face :func:`~gnnmpc_lite.control.tracking.run_tracking` drives, for a controller whose model state is not the
plant's measurement.

A delay model (Koopman, SSM: :mod:`gnnmpc_lite.baselines.adapter`) and a memory model (the node states with the
actuator memory: :mod:`gnnmpc_lite.control.memory_state`) predict a state the plant does not report. Their MPC is
an :class:`~gnnmpc_lite.control.controller.SQPRTIController` on the model's state behind
:class:`EncodedStateController`, which turns each measurement ``x (M, 6)`` into that state (:meth:`encode`), hears
the input the inner controller sends (:meth:`applied`) and offers ``step``, ``reset``, ``set_reference``,
``plan_states``, ``timings`` (the encoding included), ``statuses``, ``failures`` and ``ocp``.
"""

from __future__ import annotations

import time
from collections import deque

import numpy as np

from ..ocp import OCP

__all__ = ["EncodedStateController"]


class EncodedStateController:
    """An inner controller on a model state encoded from the plant's measurements (module docstring).

    Subclasses give :meth:`encode` (measurement -> model state), ``state_name`` (for the controller's label) and,
    as they need, :meth:`applied` and :meth:`forget`.

    Parameters
    ----------
    inner : SQPRTIController
        On the model's graph and state.
    """

    #: How :func:`~gnnmpc_lite.control.tracking.controller_label` names the state: ``"SQP-RTI on the <state_name>"``.
    state_name = "model state"

    def __init__(self, inner):
        self.inner = inner
        self.encode_times = deque(maxlen=inner.history)  # aligned with the inner controller's kept steps

    def encode(self, x) -> np.ndarray:
        """The model state of a finite measurement ``x (M, 6)``."""
        raise NotImplementedError

    def applied(self, x, u) -> None:
        """The inner controller sent ``u (nu,)`` at measurement ``x``: update what the encoding remembers."""

    def forget(self) -> None:
        """Forget what the encoding remembers (a new run)."""

    @property
    def nx(self) -> int:
        """The model state's width."""
        return int(self.inner.ocp.nx)

    @property
    def ocp(self) -> OCP:
        """The inner controller's template OCP (model coordinates)."""
        return self.inner.ocp

    @property
    def timings(self) -> dict:
        """The inner step times with the encoding added to ``total`` and ``cpu``."""
        t = self.inner.timings
        enc = np.asarray(self.encode_times)[-t["total"].size:] if t["total"].size else np.zeros(0)
        if enc.size == t["total"].size:
            t["total"] = t["total"] + enc
            t["cpu"] = t["cpu"] + enc
        return t

    @property
    def statuses(self) -> list:
        """QP status per step."""
        return self.inner.statuses

    @property
    def failures(self) -> int:
        """Failed QPs so far."""
        return self.inner.failures

    def reset(self) -> None:
        """Reset the inner controller and forget the encoding's memory."""
        self.inner.reset()
        self.forget()
        self.encode_times.clear()

    def step(self, x) -> np.ndarray:
        """Measurement ``x (M, 6)`` -> input ``(nu,)`` (finite, within bounds: the inner controller's guarantee;
        a non-finite measurement is passed on as a non-finite state, which the inner controller refuses)."""
        t0 = time.perf_counter()
        x = np.asarray(x, dtype=float)
        finite = bool(np.all(np.isfinite(x)))
        z = self.encode(x) if finite else np.full(self.ocp.Q.shape[1:3], np.nan)
        self.encode_times.append(time.perf_counter() - t0)
        u = self.inner.step(z)
        if finite:
            self.applied(x, u)
        return u
