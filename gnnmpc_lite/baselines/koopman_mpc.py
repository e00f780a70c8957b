r"""The Koopman model's lifted linear MPC with its condensing done once (the model is time-invariant).

The lifted model :math:`z_{k+1} = A z_k + B u_k` and the output :math:`y_k = C z_k` do not change from step to step,
so the condensed prediction of the outputs is fixed,

.. math::

    Y = \Phi z_0 + \Gamma U, \qquad \Phi_k = C A^k, \qquad \Gamma_{kj} = C A^{k-1-j} B \;(j < k),

and with :math:`Q_k = q_k C^\top C` the QP of :class:`~gnnmpc_lite.mpc.SQPRTIController` (Theorem 1 on the single
lifted node) is

.. math::

    H = \Gamma^\top \bar Q \Gamma + \bar R + D^\top \bar S D \ (\text{constant}), \qquad
    g = \Gamma^\top \bar Q (\Phi z_0 - Y^{\mathrm{ref}}) - [S u_{-1}; 0] ,

with :math:`Y^{\mathrm{ref}}_k = C z^{\mathrm{ref}}_k`. :class:`LiftedLinearMPC` is the controller with exactly this
QP (a test compares it with the generic condenser's ``H, g``); per step it costs one :math:`\Phi z_0` product
instead of the generic :math:`O(N^2 n_z^2 n_u)` recursion over the lifted state, which is what makes the generic
path slow at the lifted dimension the grid selects (see the README's baseline section for both timings).
"""

from __future__ import annotations

import numpy as np

from ..condensing import CondensedQP
from ..mpc import SQPRTIController
from ..ocp import rate_penalty_hessian

__all__ = ["LiftedLinearMPC", "output_prediction"]


def output_prediction(A, B, C, horizon: int):
    r""":math:`\Phi` ``(N+1, p, n_z)`` and :math:`\Gamma` ``(N+1, p, N nu)`` of the module docstring."""
    nz, nu, p = A.shape[0], B.shape[1], C.shape[0]
    Phi = np.empty((horizon + 1, p, nz))
    Gam = np.zeros((horizon + 1, p, horizon * nu))
    M = C.copy()
    CAB = []
    for k in range(horizon + 1):
        Phi[k] = M
        CAB.append(M @ B)  # C A^k B
        M = M @ A
    for k in range(1, horizon + 1):
        for j in range(k):
            Gam[k, :, j * nu:(j + 1) * nu] = CAB[k - 1 - j]
    return Phi, Gam


class LiftedLinearMPC(SQPRTIController):
    """:class:`~gnnmpc_lite.mpc.SQPRTIController` for a :class:`~.koopman.KoopmanModel` whose OCP weights are
    ``Q_k = q_k C^T C`` (as built by :func:`~.adapter.controller_for`), condensed once (module docstring).

    ``q`` ``(N+1,)`` are the output weights. The first step condenses generically once (for the constraint
    pattern); every later step builds ``g`` from the fixed matrices. The QP's ``offset`` is left at 0 (it does
    not change the minimiser).
    """

    def __init__(self, model, ocp, q, **kwargs):
        super().__init__(model, ocp, **kwargs)
        N, nu = ocp.horizon, ocp.nu
        self._Phi, self._Gam = output_prediction(model.A, model.B, model.C, N)
        qb = np.repeat(np.asarray(q, dtype=float), model.C.shape[0])
        G = self._Gam.reshape(-1, N * nu)
        self._GtQ = G.T * qb  # (N nu, 3 (N+1))
        H = self._GtQ @ G
        for k in range(N):
            H[k * nu:(k + 1) * nu, k * nu:(k + 1) * nu] += ocp.R[k]
        if self.ocp.rate is not None:
            H += rate_penalty_hessian(self.ocp.rate, N)
        self._H = H
        self._lin = None
        self._template = None

    def _nominal_and_linearization(self, x0, times):
        x_hat, u_hat = self.nominal(x0)  # the plan's lifted rollout (for plan_states and warm start)
        if self._lin is None or self._lin.horizon != u_hat.shape[0]:
            self._lin = self.model.linearize(x_hat[:-1], u_hat)  # constant: built once
        times.update(shift=0.0, linearize=0.0)
        return x_hat, u_hat, self._lin

    def _condense(self, lin, x_ref, x0, rows, cost):
        if self._template is None:  # the bound rows and their pattern, from the generic condenser once
            self._template = super()._condense(lin, x_ref, x0, rows, cost)
        tq = self._template
        y_ref = x_ref[:, 0] @ self.model.C.T  # (N+1, 3)
        resid = (self._Phi @ x0[0]) - y_ref
        g = self._GtQ @ resid.ravel()
        if self.ocp.rate is not None:
            g[:self.ocp.nu] -= self.ocp.rate @ self.u_applied
        return CondensedQP(H=self._H, g=g, C=tq.C, l=tq.l, u=tq.u, offset=0.0, C_pattern=tq.C_pattern, convex=True)
