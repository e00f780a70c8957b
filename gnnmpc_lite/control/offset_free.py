r"""Offset-free tracking: a constant disturbance in the prediction, estimated from the last prediction error.

A model that is slightly wrong at a steady state (an unmodelled payload, a tip force, friction) predicts a drift
the plant does not make, and the MPC settles where the *model* tracks, leaving a constant offset. The textbook
remedy (Pannocchia & Rawlings 2003; Maeder, Borrelli & Morari 2009) augments the prediction with a constant
disturbance :math:`d` and estimates it from measurements:

.. math::

    x_{k+1} = F(x_k, u_k) + D\, w, \qquad
    D w = \begin{cases} (\Delta t\, w^i,\; w^i)_i & \text{mode "velocity" (a constant force per node)} \\
                        (w^i)_i & \text{mode "state" (any additive per-node disturbance)} \end{cases}

with :math:`w \in \mathbb R^{M \times n_w}` (``n_w = 3`` velocity increments in m/s per step, or ``n_w = n_x``).
In mode "velocity" a node state longer than :math:`[p, v]` (a memory model's actuator estimate,
:mod:`gnnmpc_lite.gnn.memory`) gets no disturbance beyond its first six entries.
The "velocity" form respects the models' integrator (:math:`p_{k+1} = p_k + \Delta t\, v_{k+1}`), so a constant
force changes the velocity and, through it, the position. After the input :math:`u(t)` is known the one-step
prediction :math:`\hat x(t+1) = F(x(t), u(t)) + D w` is stored; when :math:`x(t+1)` is measured the estimate
moves towards the least-squares disturbance of the prediction error :math:`e = x(t+1) - \hat x(t+1)`:

.. math::

    w \leftarrow w + L\, (D^\top D)^{-1} D^\top e ,

per node (a scalar gain :math:`L \in (0, 1]`, the steady-state Kalman gain of a random-walk disturbance,
:func:`kalman_gain`). At a steady state of the closed loop the error is zero, so the prediction is exact there
and the MPC's optimum is the plant's: no offset (for a reachable target and a cost without an input level term).

Where it enters. Only the affine terms: the rollout adds :math:`D w` at every stage and the linearization's
offsets become :math:`c_k + D w` (:math:`A_k, B_k` unchanged), so Theorem 1, the condensers (generic and
Toeplitz) and their oracles apply unchanged. :class:`OffsetFreeModel` wraps any model with ``step``,
``rollout`` and ``linearize`` (GNN, MLP, the delay-state baselines); ``RTIOptions(offset_free=OffsetFree(...))``
composes it. A condenser that holds its own prediction (``needs_linearization =
False``, the lifted Koopman one) cannot see the disturbance and is refused.

With a reused prediction (:class:`~gnnmpc_lite.control.options.Reuse`) the nominal is the wrapped model's own,
:math:`\hat x_{k+1} = F(\hat x_k, \hat u_k)`, shifted and reused as without the estimate, and the estimate enters
only the offsets, :math:`c_k + D w` with the :math:`w` of the current step (:func:`with_offset`). That is the exact
linearization of :math:`F + D w` at that nominal (:math:`D w` is constant, so :math:`A, B` are the same), so a reused
nominal never carries an old estimate; only the nominal differs from the fresh path's, which rolls :math:`F + D w`
out, and any nominal serves (:mod:`~gnnmpc_lite.control.nominal`). The hooks' rows and the reuse safeguard's
deviation are then taken at that nominal too.
"""

from __future__ import annotations

import inspect
import weakref
from dataclasses import dataclass

import numpy as np

from .._checks import as_float_array, as_index_array
from ..errors import NonFiniteError
from ..gnn.linear import LinearGraphDynamics

__all__ = ["OffsetFree", "OffsetFreeModel", "check_offset_free_condenser", "kalman_gain", "with_offset"]

MODES = ("velocity", "state")


def kalman_gain(process_std: float, noise_std: float) -> float:
    r"""Steady-state Kalman gain of a scalar random walk :math:`w_{t+1} = w_t + \eta_t` observed as
    :math:`y_t = w_t + \nu_t`, :math:`\eta \sim N(0, q)`, :math:`\nu \sim N(0, r)`:

    .. math::  P^- = \tfrac12\bigl(q + \sqrt{q^2 + 4 q r}\bigr), \qquad L = P^- / (P^- + r)

    (the fixed point of :math:`P^- \leftarrow P^- r / (P^- + r) + q`).

    Parameters
    ----------
    process_std : float
        :math:`\sqrt q`, how much the disturbance may change per step (> 0).
    noise_std : float
        :math:`\sqrt r`, the std of one prediction error (>= 0; 0 gives ``L = 1``).

    Returns
    -------
    float in (0, 1]
    """
    q = float(as_float_array(process_std, "process_std", ())) ** 2
    r = float(as_float_array(noise_std, "noise_std", ())) ** 2
    if not q > 0:
        raise ValueError(f"`process_std` must be > 0, got {process_std!r}")
    if r < 0:
        raise ValueError(f"`noise_std` must be >= 0, got {noise_std!r}")
    p = 0.5 * (q + np.sqrt(q * q + 4.0 * q * r))
    return float(p / (p + r))


@dataclass(frozen=True)
class OffsetFree:
    r"""Settings of the disturbance estimate (see the module docstring).

    Parameters
    ----------
    gain : float
        :math:`L \in (0, 1]`: the share of the least-squares disturbance of the last prediction error taken per
        step (1: dead-beat; smaller filters measurement noise; see :func:`kalman_gain`). Default 0.2.
    mode : {"velocity", "state"}
        ``"velocity"``: a constant velocity increment per node entering as :math:`(\Delta t\, w, w)` (a force;
        needs the ``[p (3), v (3)]`` node state). ``"state"``: an additive disturbance on every state entry
        (any state, e.g. a lifted or reduced one).
    nodes : sequence of int, optional
        The nodes that carry a disturbance (default every node).
    max_abs : float, optional
        Clip each component of :math:`w` to ``[-max_abs, max_abs]`` (``None``: no clip), a guard against an
        outlier measurement.
    integral : float
        :math:`\gamma \ge 0`, the gain of the reference correction (0: off): the tracked nodes' position
        reference is shifted by :math:`b`, :math:`b \leftarrow b + \gamma\,(p^{\mathrm{ref}}_0 - p(t))` per
        measurement (integral action on the measured error; module docstring, "Model gradient").
    integral_limit : float
        Largest :math:`|b|` per component (m; anti-windup), default 5 mm.
    """

    gain: float = 0.2
    mode: str = "velocity"
    nodes: tuple | None = None
    max_abs: float | None = None
    integral: float = 0.0
    integral_limit: float = 5e-3

    def __post_init__(self):
        gain = float(as_float_array(self.gain, "gain", ()))
        if not 0.0 < gain <= 1.0:
            raise ValueError(f"`gain` must be in (0, 1], got {self.gain!r}")
        object.__setattr__(self, "gain", gain)
        if self.mode not in MODES:
            raise ValueError(f"`mode` must be one of {MODES}, got {self.mode!r}")
        if self.nodes is not None:
            nodes = tuple(int(i) for i in as_index_array(np.atleast_1d(self.nodes), "OffsetFree.nodes"))  # 1.7, True
            if not nodes:
                raise ValueError("`nodes` must name at least one node, got an empty sequence")
            object.__setattr__(self, "nodes", nodes)
        if self.max_abs is not None:
            m = float(as_float_array(self.max_abs, "max_abs", ()))
            if not m > 0:
                raise ValueError(f"`max_abs` must be > 0 or None, got {self.max_abs!r}")
            object.__setattr__(self, "max_abs", m)
        for name in ("integral", "integral_limit"):
            v = float(as_float_array(getattr(self, name), name, ()))
            if v < 0:
                raise ValueError(f"`{name}` must be >= 0, got {getattr(self, name)!r}")
            object.__setattr__(self, name, v)


class OffsetFreeModel:
    r"""A model whose prediction carries the disturbance estimate: :math:`F(x, u) + D w` (module docstring).

    Parameters
    ----------
    model : object
        ``dt``, ``nu``, ``rollout(x0 (M, nx), us (T, nu))``, ``linearize(xs (N, M, nx), us (N, nu))``, optionally
        ``step(x, u)`` (else one stage of ``rollout``) and ``linearize_frozen``; anything else is read through.
    settings : OffsetFree, optional

    Attributes
    ----------
    w : ndarray, shape (M, 3) or (M, nx)
        The disturbance estimate (velocity increments in m/s per step, or state units per step).
    """

    def __init__(self, model, settings: OffsetFree | None = None):
        settings = OffsetFree() if settings is None else settings
        if not isinstance(settings, OffsetFree):
            raise TypeError(f"`settings` must be an OffsetFree, got {type(settings).__name__}")
        for name in ("rollout", "linearize"):
            if not callable(getattr(model, name, None)):
                raise TypeError(f"offset-free tracking needs a model with `{name}`, {type(model).__name__} has none")
        self.inner, self.settings = model, settings
        step = getattr(model, "step", None)  # a delay-state baseline has only rollout: one stage of it
        self._step = step if callable(step) else (lambda x, u: model.rollout(x, np.asarray(u, float)[None])[-1])
        self.dt, self.nu = float(model.dt), int(model.nu)
        self._frozen = getattr(model, "linearize_frozen", None)
        sweep = getattr(model, "linearize_rollout", None)  # the one-pass sweep, where it can carry the disturbance
        self._sweeps = sweep is not None and "offset" in inspect.signature(sweep).parameters
        self._shape = None  # (M, nx), known at the first measurement or prediction
        self.w = None
        self.b = None  # reference correction (M, 3), m
        self._pred = None  # F(x(t), u(t)) + D w: the prediction of the next measurement
        self._fresh = None  # the measurement the reference correction has not yet seen
        self._handed = None  # (lin, its with_estimate result) last handed to the condenser

    def __getattr__(self, name):  # graph, n_node, kind, ... of the wrapped model
        if name in ("inner", "settings", "_step", "_sweeps"):
            raise AttributeError(name)
        if name == "linearize_rollout":  # the one-pass sweep, where the wrapped model's carries the disturbance
            if not self._sweeps:
                raise AttributeError(name)
            return self._linearize_rollout
        return getattr(self.inner, name)

    def _linearize_rollout(self, x0, us):
        r"""``(xs (N+1, M, nx), lin)`` in one sweep of the wrapped model: :math:`x_{k+1} = F(x_k, u_k) + D w` and
        its linearization with offsets :math:`c_k + D w` (equal to :meth:`rollout` and :meth:`linearize` to
        rounding)."""
        d = self.disturbance()
        return self.inner.linearize_rollout(x0, us, offset=None if np.isscalar(d) else d)

    # ------------------------------------------------------------------ the disturbance term
    def _setup(self, shape) -> None:
        if self._shape is not None:
            return
        m, nx = shape
        s = self.settings
        if s.mode == "velocity" and nx < 6:
            raise ValueError(f"`mode='velocity'` needs node states that start with [p (3), v (3)], got nx={nx}; use "
                             "mode='state'")
        if s.nodes is not None and (min(s.nodes) < -m or max(s.nodes) >= m):
            raise ValueError(f"`nodes` must be node indices in [0, {m - 1}], got {list(s.nodes)}")
        self._shape = (m, nx)
        self._mask = np.zeros((m, 1))
        self._mask[list(range(m)) if s.nodes is None else list(s.nodes)] = 1.0
        self.w = np.zeros((m, 3 if s.mode == "velocity" else nx))
        self.b = np.zeros((m, min(3, nx)))

    def disturbance(self) -> np.ndarray:
        r""":math:`D w`, the per-step additive state disturbance ``(M, nx)`` (zeros before the first measurement)."""
        if self.w is None:
            return 0.0
        if self.settings.mode == "velocity":  # zero beyond [p, v] (a memory model's actuator state is known)
            m, nx = self._shape
            return np.concatenate([self.dt * self.w, self.w, np.zeros((m, nx - 6))], axis=1)
        return self.w.copy()

    def reset(self) -> None:
        """Forget the estimate and the stored prediction."""
        if self.w is not None:
            self.w[:] = 0.0
            self.b[:] = 0.0
        self._pred = self._fresh = None
        self._handed = None

    def with_estimate(self, lin: LinearGraphDynamics) -> LinearGraphDynamics:
        r"""The wrapped model's linearization ``lin`` with offsets :math:`c_k + D w` of the current estimate (a reused
        nominal, module docstring). Where ``lin`` is the last one shifted by a stage (``lin.shifted_from``), so is the
        result of the last result, and a condenser may shift its input responses (they read only ``A``, ``B``)."""
        out = with_offset(lin, self.disturbance())
        parent, last = getattr(lin, "shifted_from", None), self._handed
        if out is not lin and parent is not None and last is not None and parent() is last[0]:
            object.__setattr__(out, "shifted_from", weakref.ref(last[1]))
        self._handed = (lin, out)
        return out

    def observe(self, x) -> None:
        r"""Measurement :math:`x(t+1)` ``(M, nx)`` (trusted, finite): update :math:`w` from the stored prediction's
        error (no update without one)."""
        self._fresh = x
        if self._pred is None:
            return
        e = x - self._pred
        if self.settings.mode == "velocity":  # least squares of e onto (dt I, I) per node
            delta = (self.dt * e[:, :3] + e[:, 3:6]) / (1.0 + self.dt ** 2)
        else:
            delta = e
        self.w += self.settings.gain * self._mask * delta
        if self.settings.max_abs is not None:
            np.clip(self.w, -self.settings.max_abs, self.settings.max_abs, out=self.w)
        self._pred = None

    def applied(self, x, u) -> None:
        r"""The input ``u (nu,)`` sent at measurement ``x (M, nx)``: store :math:`\hat x(t+1) = F(x, u) + D w`
        (``x`` non-finite: nothing to predict from)."""
        x = np.asarray(x, dtype=float)
        if not np.all(np.isfinite(x)):
            self._pred = None
            return
        self._setup(x.shape)
        try:
            pred = self.step(x, u)
        except (NonFiniteError, FloatingPointError, np.linalg.LinAlgError):  # the model failed: skip one update
            pred = None
        self._pred = pred if pred is not None and np.all(np.isfinite(pred)) else None

    def shifted_reference(self, x_ref, Q) -> np.ndarray:
        r"""The reference window ``x_ref (N+1, M, nx)`` with the tracked nodes' positions shifted by :math:`b`
        (``Q (N+1, M, nx, nx)``: a node is tracked where its stage-0..N position weight is nonzero). The first call
        after a measurement updates :math:`b` from that measurement (see :attr:`OffsetFree.integral`)."""
        s = self.settings
        if not s.integral:
            return x_ref
        x_meas, self._fresh = self._fresh, None
        if x_meas is not None:
            self._setup(x_meas.shape)
            k = min(3, x_meas.shape[1])
            tracked = np.any(np.diagonal(Q, axis1=2, axis2=3)[..., :k] > 0, axis=(0, 2))[:, None]
            self.b += s.integral * tracked * (x_ref[0, :, :k] - x_meas[:, :k])
            np.clip(self.b, -s.integral_limit, s.integral_limit, out=self.b)
        if self.b is None:
            return x_ref
        out = np.array(x_ref, dtype=float)
        out[:, :, :self.b.shape[1]] += self.b
        return out

    # ------------------------------------------------------------------ the model's face
    def step(self, x, u) -> np.ndarray:
        """:math:`F(x, u) + D w`, shape like ``x`` (batched over leading axes as the wrapped model allows)."""
        return self._step(x, u) + self.disturbance()

    def rollout(self, x0, us) -> np.ndarray:
        r"""``(T+1, M, nx)`` from ``x0 (M, nx)`` under ``us (T, nu)``: :math:`x_{k+1} = F(x_k, u_k) + D w`."""
        x0 = np.asarray(x0, dtype=float)
        us = np.asarray(us, dtype=float)
        xs = np.empty((us.shape[0] + 1,) + x0.shape)
        xs[0] = x0
        d = self.disturbance()
        for k in range(us.shape[0]):
            xs[k + 1] = self._step(xs[k], us[k]) + d
        return xs

    def linearize(self, xs, us) -> LinearGraphDynamics:
        r"""The wrapped model's linearization with offsets :math:`c_k + D w` (:math:`A_k, B_k` unchanged)."""
        lin = self.inner.linearize(xs, us)
        return with_offset(lin, self.disturbance())

    def linearize_frozen(self, xs, us) -> LinearGraphDynamics:
        r"""Frozen sensitivities: the wrapped model's, whose offsets :math:`c_k = \hat x_{k+1} - A \hat x_k - B \hat
        u_k` keep the nominal ``xs`` (this model's rollout, disturbance included) exact."""
        if self._frozen is None:
            raise TypeError(f"{type(self.inner).__name__} has no `linearize_frozen`")
        return self._frozen(xs, us)


def with_offset(lin: LinearGraphDynamics, d) -> LinearGraphDynamics:
    """``lin`` with offsets ``c_k + d`` for every stage (``d`` ``(M, nx)`` or 0); the matrices are shared."""
    if np.isscalar(d) and d == 0.0:
        return lin
    c = lin.c + d
    if lin.time_invariant:
        return LinearGraphDynamics.stationary(lin.A_self[0], lin.A_edge[0], lin.B[0], c, lin.graph)
    return LinearGraphDynamics(lin.A_self, lin.A_edge, lin.B, c, lin.graph)


def check_offset_free_condenser(condenser) -> None:
    """Refuse a condenser that cannot see the disturbance: one that holds its own prediction (``needs_linearization
    = False``, the lifted Koopman one) never condenses the offsets :math:`c_k + D w`."""
    if condenser is not None and not getattr(condenser, "needs_linearization", True):
        raise ValueError(f"`offset_free` needs a condenser that condenses the linearization; "
                         f"{type(condenser).__name__} holds its own prediction (pass lifted_fast=False)")
