r"""Stability-aware training: a penalty on the eigenvalues of the rest linearization outside a radius.

A model fitted to excited data can be open-loop unstable at rest (an eigenvalue of the linearization
:math:`A = \partial F / \partial x` at the rest state :math:`x_r` with zero input outside the unit circle,
:mod:`gnnmpc_lite.train.stability`), because the excited data hardly visit that state. ``TrainConfig(stability_weight=mu)``
adds to the training objective of :mod:`gnnmpc_lite.train`

.. math::

    \mu\, P(\theta), \qquad P(\theta) = \sum_{j=1}^{6M} \max\bigl(0,\ |\lambda_j(A(\theta))| - b\bigr)^2 ,

with :math:`A(\theta)` the dense ``(6M, 6M)`` linearization at :math:`(x_r, 0)` (Section III-B of Eberhard et al.)
and :math:`b` the radius (``stability_bound``, default ``1 - 1e-3``). A squared hinge is zero on a stable model and
smooth where an eigenvalue crosses :math:`b`; every eigenvalue outside pays, so pushing one inward does not let
another escape.

Gradient. For a simple eigenvalue :math:`\lambda` with right and left eigenvectors :math:`w`, :math:`y`
(:math:`A w = \lambda w`, :math:`y^H A = \lambda y^H`), first-order perturbation theory gives
:math:`d\lambda = y^H\, dA\, w / (y^H w)` and :math:`d|\lambda| = \operatorname{Re}(\bar\lambda\, d\lambda) / |\lambda|`,
so

.. math::

    \frac{\partial P}{\partial \theta} = \sum_{|\lambda_j| > b} \operatorname{Re}\bigl(q_j^H\,
        \tfrac{\partial A}{\partial \theta}\, w_j\bigr), \qquad
    q_j = \overline{c_j}\, y_j, \quad c_j = \frac{2 (|\lambda_j| - b)\, \bar\lambda_j}{|\lambda_j|\, y_j^H w_j},

and :math:`\operatorname{Re}(q^H\, \partial A\, w) = \Re q^\top \partial A\, \Re w + \Im q^\top \partial A\, \Im w`:
real bilinear forms :math:`q^\top A(\theta)\, w`. With the semi-implicit Euler step
(:meth:`~gnnmpc_lite.gnn.GNNDynamics.integrate`) only :math:`\Delta v` depends on :math:`\theta`, so
:math:`\partial_\theta\, q^\top A w = \partial_\theta\, d^\top (\partial \Delta v / \partial x)\, w` with
:math:`d^i = q^i_v + \Delta t\, q^i_p` per node, and the directional derivative is a central difference,

.. math::

    \partial_\theta\, d^\top \tfrac{\partial \Delta v}{\partial x} w
    = \frac{\partial_\theta\, d^\top \Delta v(x_r + \epsilon w) - \partial_\theta\, d^\top \Delta v(x_r - \epsilon w)}
        {2 \epsilon} ,

two vector-Jacobian products of one batched :meth:`~gnnmpc_lite.gnn.GNNDynamics.backward` call. The networks are
piecewise linear (ReLU), so the parameter gradient of :math:`d^\top \Delta v(x)` is piecewise linear in :math:`x`
and the central difference is exact unless a ReLU switches within :math:`\pm \epsilon w` (``epsilon`` is
``1e-4`` of the smallest state scale of the normalisation): no second derivatives are written by hand.
``tests/test_stability_penalty.py`` checks the gradient against finite differences in :math:`\theta`.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg
import scipy.sparse

from .._checks import as_float_array
from ..gnn.model import NX, GNNDynamics

__all__ = ["rest_jacobian", "rest_penalty_and_grads"]


def rest_jacobian(model: GNNDynamics, rest) -> np.ndarray:
    """The dense linearization :math:`A` ``(6M, 6M)`` of ``model`` at ``rest`` ``(M, 6)`` with zero input.

    Rows and columns are ordered as ``rest.reshape(-1)`` (node-major), as in :mod:`gnnmpc_lite.train.stability`."""
    lin = model.linearize(np.asarray(rest, dtype=float)[None], np.zeros((1, model.nu)))
    return lin.sparse_A(0).toarray()


def _rest_blocks(model: GNNDynamics, rest) -> list:
    """``[(rows, A[rows][:, rows])]`` per connected component of ``model.graph`` (rows node-major, as in
    :func:`rest_jacobian`): :math:`A` is block diagonal on a disjoint union, so its eigenvalues are the blocks'."""
    from scipy.sparse.csgraph import connected_components

    g, m = model.graph, model.graph.n_node
    lin = model.linearize(np.asarray(rest, dtype=float)[None], np.zeros((1, model.nu)))
    A = lin.sparse_A(0).tocsr()
    adj = scipy.sparse.coo_matrix((np.ones(len(g.senders)), (g.senders, g.receivers)), shape=(m, m))
    n_comp, label = connected_components(adj, directed=False)
    if n_comp == 1:
        return [(np.arange(NX * m), A.toarray())]
    out = []
    for c in range(n_comp):
        rows = (NX * np.flatnonzero(label == c)[:, None] + np.arange(NX)).reshape(-1)
        out.append((rows, A[rows][:, rows].toarray()))
    return out


def rest_penalty_and_grads(model: GNNDynamics, rest, bound: float, need_grads: bool = True):
    r"""Penalty :math:`P(\theta)` of the module docstring and its gradient.

    Parameters
    ----------
    model : GNNDynamics
    rest : array_like, shape (M, 6)
        The rest state :math:`x_r`, linearized with zero input.
    bound : float
        The radius :math:`b > 0` above which an eigenvalue pays.
    need_grads : bool
        Also return the gradient.

    Returns
    -------
    penalty : float
    grads : list of ndarray or None
        :math:`\partial P / \partial \theta` in the order ``psi.params + phi.params`` (zeros when ``P = 0``).
    rho : float
        The spectral radius :math:`\max_j |\lambda_j|` at rest.
    """
    m = model.graph.n_node
    rest = as_float_array(rest, "rest", (m, NX))
    if not (np.isfinite(bound) and bound > 0):
        raise ValueError(f"`bound` must be a finite radius > 0, got {bound!r}")
    blocks = _rest_blocks(model, rest)
    if not need_grads:
        mod = np.concatenate([np.abs(np.linalg.eigvals(a)) for _, a in blocks])
        return float(np.sum(np.maximum(mod - bound, 0.0) ** 2)), None, float(mod.max())
    params = model.psi.params + model.phi.params
    penalty, top, pairs_q, pairs_w = 0.0, 0.0, [], []
    for idx, a in blocks:  # a disjoint union's eigenpairs are its components', zero elsewhere
        lam, yl, wr = scipy.linalg.eig(a, left=True, right=True)
        mod = np.abs(lam)
        top = max(top, float(mod.max()))
        out = mod > bound
        penalty += float(np.sum((mod[out] - bound) ** 2))
        for j in np.flatnonzero(out):
            y, w = yl[:, j], wr[:, j]
            yw = np.vdot(y, w)  # y^H w
            if abs(yw) < 1e-6 * np.linalg.norm(y) * np.linalg.norm(w):  # (nearly) defective: no first-order formula
                continue
            c = 2.0 * (mod[j] - bound) * np.conj(lam[j]) / (mod[j] * yw)
            q = np.conj(c) * y
            for part_q, part_w in ((q.real, w.real), (q.imag, w.imag)):
                full_q, full_w = np.zeros(NX * m), np.zeros(NX * m)
                full_q[idx], full_w[idx] = part_q, part_w
                pairs_q.append(full_q), pairs_w.append(full_w)
    if not pairs_q:
        return penalty, [np.zeros_like(p) for p in params], top
    q = np.array(pairs_q).reshape(-1, m, NX)
    w = np.array(pairs_w).reshape(-1, m, NX)
    eps = 1e-4 * float(np.min(model.norm.x_std))
    xs = np.concatenate([rest + eps * w, rest - eps * w])  # (2K, M, 6)
    d = q[..., 3:] + model.dt * q[..., :3]  # (K, M, 3)
    _, acts = model.forward_pass(xs, np.zeros((xs.shape[0], model.nu)), keep=True)
    grads = model.backward(acts, np.concatenate([d, -d]) / (2.0 * eps))
    return penalty, grads, top
