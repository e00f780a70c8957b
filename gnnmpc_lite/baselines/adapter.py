r"""MPC for every model kind: the controllers behind ``gnnmpc-lite track --model`` and the baseline benchmark.

* GNN and MLP: the plant's node states are the model's state; :func:`~gnnmpc_lite.control.tracking.trunk_controller`
  as is (:func:`gnnmpc_lite.registry.controller_for` chooses) (the MLP's linearization lives on the complete graph, so the condenser works densely).
* Koopman: a single node whose state is the lifted :math:`z`; the OCP weights :math:`Q = q\, C^\top C` (the tip is
  :math:`C z`), the reference is lifted by :meth:`~.koopman.KoopmanModel.lifted_reference`. Constant ``A, B``.
* SSM: a single node with the reduced state :math:`\eta`; the tip :math:`y(\eta)` is the nonlinear decoder, so the
  tracking cost is Gauss-Newton in the output, added through the controller's ``cost_fn``:

  .. math::

      \tfrac12 \lVert L_k \eta_k - t_k \rVert^2, \qquad L_k = \sqrt{q_k}\, J_k, \quad
      t_k = \sqrt{q_k}\,\bigl(y^{\mathrm{ref}}_k - y(\hat\eta_k) + J_k \hat\eta_k\bigr), \quad
      J_k = \partial y / \partial \eta\,(\hat\eta_k) ,

  i.e. :math:`\tfrac{q_k}{2} \lVert y(\hat\eta_k) + J_k(\eta_k - \hat\eta_k) - y^{\mathrm{ref}}_k \rVert^2`.

:class:`DelayStateController` wraps the inner :class:`~gnnmpc_lite.control.controller.SQPRTIController` of a delay model: it
turns each plant measurement (``(M, 6)``) into the model's state with the true past measurements (the delay
buffer) and hands the plant reference to the model's coordinates; :class:`~gnnmpc_lite.control.encoded.EncodedStateController`
gives it the face :func:`~gnnmpc_lite.control.tracking.run_tracking` uses, so the tracking loop runs it unchanged.
Its step times include the encoding.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from .._checks import reject_unknown
from ..control.controller import SQPRTIController
from ..control.encoded import EncodedStateController
from ..ocp import OCP
from ..control.options import EXACT, Hooks, RTIOptions
from ..control.tracking import TRUNK_TUNING, warm_solver

__all__ = ["DelayStateController", "delay_state_controller"]


class DelayStateController(EncodedStateController):
    """A delay model's MPC on the plant's measurements (module docstring).

    Parameters
    ----------
    model : KoopmanModel or SSMModel
    inner : SQPRTIController
        On the model's single-node graph and state.
    q_output : ndarray, shape (N+1,), optional
        Output weights per stage for the Gauss-Newton cost (SSM); ``None`` for Koopman (weights in ``inner.ocp``).
    """

    state_name = "delay state"

    def __init__(self, model, inner: SQPRTIController, q_output=None):
        super().__init__(inner)
        self.model = model
        self.q_output = None if q_output is None else np.sqrt(np.asarray(q_output, dtype=float))
        self._hist = deque(maxlen=max(model.delays, 1))
        self._y_ref = None

    def forget(self) -> None:
        """Forget the delay buffer."""
        self._hist.clear()

    def set_reference(self, reference) -> None:
        """Track the end-effector path of ``reference`` (a ``Reference`` on the plant's nodes)."""
        x = np.asarray(getattr(reference, "x", reference), dtype=float)
        if x.ndim != 3 or x.shape[1:] != (self.model.n_node, 6):
            raise ValueError(f"`reference` must have shape (T, M, 6) with M={self.model.n_node}, got {x.shape}")
        self._y_ref = x[:, -1, :3].copy()
        if hasattr(self.model, "lifted_reference"):
            z_ref = self.model.lifted_reference(self._y_ref)[:, None]
        else:
            z_ref = np.zeros((x.shape[0], 1, self.model.nx))
        self.inner.set_reference(z_ref)

    def encode(self, x) -> np.ndarray:
        """The model state ``(1, nx)`` of measurement ``x (M, 6)`` with the buffered past measurements."""
        d = self.model.delays
        history = np.array(self._hist) if d and len(self._hist) == d else None
        return self.model.encode(x, history)

    state = encode

    def applied(self, x, u) -> None:
        """Buffer the measurement ``x`` for the next steps' delays."""
        if self.model.delays:
            self._hist.appendleft(x.copy())

    def plan_states(self, x0=None):
        """The plan's predicted end effector as ``(N+1, M, 6)`` (node ``M-1`` positions; NaN elsewhere)."""
        pred = self.inner.plan_states()
        if pred is None:
            return None
        out = np.full((pred.shape[0], self.model.n_node, 6), np.nan)
        out[:, -1, :3] = self.model.output(pred)
        return out

    # ------------------------------------------------------------------ Gauss-Newton output cost (SSM)
    def cost_fn(self, z_hat, step):
        """:class:`~gnnmpc_lite.ocp.CostTerms` of the output cost around the nominal ``z_hat (N+1, 1, nx)``."""
        from ..terms import CostTerms

        n1 = z_hat.shape[0]
        idx = np.clip(np.arange(step + self.inner.options.reference_shift, step + self.inner.options.reference_shift + n1), 0,
                      self._y_ref.shape[0] - 1)
        J = self.model.output_jacobian(z_hat)  # (N+1, 3, nx)
        y = self.model.output(z_hat)
        w = self.q_output[:, None]
        L = (w[:, :, None] * J)[:, None]
        t = (w * (self._y_ref[idx] - y + np.einsum("kar,kr->ka", J, z_hat[:, 0])))[:, None]
        return CostTerms(L=L, t=t)


def delay_state_controller(model, plant, *, options: RTIOptions = EXACT, lifted_fast: bool = True, **tuning):
    r"""The trunk MPC of a delay model (Koopman or SSM; module docstring) with
    :data:`~gnnmpc_lite.control.tracking.TRUNK_TUNING` (``tuning`` overrides ``q_pos``, ``r``, ``rate``,
    ``horizon``, ``q_terminal``); :func:`gnnmpc_lite.registry.controller_for` is the door for every kind.

    ``options.offset_free`` (an :class:`~gnnmpc_lite.control.offset_free.OffsetFree`, ``mode="state"``): the
    disturbance is on the model's own state, and the Koopman MPC then condenses every step. ``lifted_fast``
    (Koopman only): condense once (:class:`~.koopman_mpc.LiftedLinearCondenser`, the same QP) instead of every step.
    """
    kind = model.kind
    if options.offset_free is not None:
        lifted_fast = False
    tune = dict(TRUNK_TUNING)
    tune.pop("q_vel")
    reject_unknown({k: None for k in set(tuning) - set(tune)}, "delay_state_controller()")
    tune.update(tuning)
    N, nx, nu = tune["horizon"], model.nx, plant.nu
    q = np.full(N + 1, float(tune["q_pos"]))
    q[-1] *= tune["q_terminal"]
    if kind == "koopman":
        Q = q[:, None, None, None] * (model.C.T @ model.C)[None, None]
    else:
        Q = np.zeros((N + 1, 1, nx, nx))
    rate = tune["rate"]
    ocp = OCP(horizon=N, Q=Q, R=tune["r"] * np.eye(nu), u_min=plant.u_min, u_max=plant.u_max,
              rate=None if not rate else np.full(nu, float(rate)))
    solver = warm_solver(options)
    if kind == "koopman":
        if lifted_fast:
            from .koopman_mpc import lifted_linear_mpc

            return DelayStateController(model, lifted_linear_mpc(model, ocp, q, solver=solver, options=options))
        return DelayStateController(model, SQPRTIController(model, ocp, solver=solver, options=options))
    holder = {}
    hooks = Hooks(cost_fn=lambda z, k: holder["c"].cost_fn(z, k))
    inner = SQPRTIController(model, ocp, solver=solver, options=options, hooks=hooks)
    holder["c"] = ctrl = DelayStateController(model, inner, q_output=q)
    return ctrl
