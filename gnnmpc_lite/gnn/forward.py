r"""The GNN's forward pass with kept activations and its reverse pass: what training and the linearization run.

The one-step map of :mod:`gnnmpc_lite.gnn.model`, :math:`\Delta v^i = \phi(x^i, \sum_{j \to i} \psi(x^i - x^j), u)`,
has **two implementations** of the same forward pass:

* :func:`forward_pass` (here) builds :math:`\phi`'s whole input :math:`z^i = [x^i, m^i, u, a^i, a^i \otimes u]`
  and runs the *folded* networks (:mod:`~gnnmpc_lite.gnn.fold`: the normalisation multiplied into the first and
  last layers) in float64, optionally keeping every layer's activations. Training (:func:`backward`, which maps the
  folded gradients back to the stored parameters), the Jacobians of :mod:`~gnnmpc_lite.gnn.jacobian` and the
  sweep of :meth:`GNNDynamics.linearize_rollout <gnnmpc_lite.gnn.GNNDynamics.linearize_rollout>` (:func:`sweep`)
  use it.
* :meth:`Predictor.dv <gnnmpc_lite.gnn.predict.Predictor.dv>` is the same map rearranged for prediction (the
  static inputs folded into biases, optionally in float32): :meth:`GNNDynamics.step
  <gnnmpc_lite.gnn.GNNDynamics.step>` and :meth:`~gnnmpc_lite.gnn.GNNDynamics.rollout` use it.

``tests/gnn/test_gnn_predict.py`` holds the two equal (to ``1e-12`` relative in float64) on every configuration.
The reverse pass (:func:`backward`) follows the forward in reverse: integration -> node MLP :math:`\phi` -> sum
aggregation -> edge MLP :math:`\psi`, then the chain rule of the folding.
"""

from __future__ import annotations

import numpy as np

from .config import NX
from .fold import fold_factors, unfold_grads

__all__ = ["backward", "forward_pass", "integrate_into", "sweep"]


def forward_pass(model, x, u, keep: bool = False, out=None):
    """:math:`\\Delta v` of ``model`` (a ``GNNDynamics``) for trusted ``x (..., M, 6)``, ``u (..., nu)`` (float arrays).

    Returns ``dv (..., M, 3)`` [, activations ``(psi_acts, phi_acts)`` if ``keep``]; ``out = (psi buffers, phi
    buffers)`` receives the activations (see ``MLP.forward_cache``)."""
    f = model.folded()
    if model.node_rest is not None:  # GNNConfig.rest_offset: both networks see deviations from the rest state
        x = x - model.node_rest
    e = f.diff(x)
    if keep:
        msg, psi_acts = f.psi.forward_cache(e, None if out is None else out[0])
    else:
        msg = f.psi.forward(e)
    k, nu = msg.shape[-1], model.nu
    n_a = model.config.attr_dim
    z = np.empty(x.shape[:-1] + (NX + k + nu + model.config.phi_static_width(nu),))  # [x, messages, u, a, a u]
    z[..., :NX] = x
    z[..., NX:NX + k] = f.sum(msg)
    z[..., NX + k:NX + k + nu] = u[..., None, :]
    if n_a:
        z[..., NX + k + nu:NX + k + nu + n_a] = model.node_attr
    if model.config.attr_input:
        prod = z[..., NX + k + nu + n_a:].reshape(x.shape[:-1] + (n_a, nu))
        np.multiply(model.node_attr[:, :, None], u[..., None, None, :], out=prod)
    if not keep:
        return f.phi.forward(z)
    dv, phi_acts = f.phi.forward_cache(z, None if out is None else out[1])
    return dv, (psi_acts, phi_acts)


def backward(model, activations, d_dv, *, need_x: bool = False):
    r"""Gradient of a loss with :math:`\partial \ell / \partial \Delta v` = ``d_dv`` (..., M, 3) through ``model``,
    summed over the batch.

    ``activations`` come from ``forward_pass(model, x, u, keep=True)``. Returns the gradients in the order
    ``psi.params + phi.params`` of the *stored* (unfolded) parameters: integration -> node MLP
    :math:`\phi` -> sum aggregation -> edge MLP :math:`\psi`, then the chain rule of the folding.

    With ``need_x`` it also returns :math:`\partial \ell / \partial x` (..., M, 6) through :math:`\Delta v`
    only (not through ``GNNDynamics.integrate``), per sample: :math:`\phi` sees :math:`x^i` directly and
    :math:`\psi` sees :math:`e^{ij} = x^i - x^j`, so node ``i`` collects
    :math:`\partial \ell / \partial z^i_{x} + \sum_{j \to i} \partial \ell / \partial e^{ij}
    - \sum_{i \to k} \partial \ell / \partial e^{ki}` (backpropagation through a rollout needs it).

    Returns
    -------
    grads : list of ndarray
    d_x : ndarray, shape (..., M, 6), only if ``need_x``
    """
    f, g, k = model.folded(), model.graph, model.psi.n_out
    psi_acts, phi_acts = activations
    (r_psi, mu_psi), (r_phi, mu_phi) = fold_factors(model.norm, model.psi.n_out, model.config)
    phi_grads, d_z = f.phi.backward(phi_acts, d_dv)
    d_x = d_z[..., :NX].copy() if need_x else None
    if g.n_edge:
        d_msg = d_z[..., g.receivers, NX:NX + k]  # each edge's message feeds only its receiver's sum
        psi_grads, d_e = f.psi.backward(psi_acts, d_msg, need_input=need_x)
        psi_grads = unfold_grads(psi_grads, r_psi, mu_psi)
        if need_x:  # e = x[receivers] - x[senders]: scatter-add with both signs, node axis first
            d_xt, d_et = np.moveaxis(d_x, -2, 0), np.moveaxis(d_e, -2, 0)
            np.add.at(d_xt, g.receivers, d_et)
            np.subtract.at(d_xt, g.senders, d_et)
    else:
        psi_grads = [np.zeros_like(p) for p in model.psi.params]
    grads = psi_grads + unfold_grads(phi_grads, r_phi, mu_phi, model.norm.dv_std)
    return (grads, d_x) if need_x else grads


def integrate_into(x, dv, dt, out) -> None:
    r"""Semi-implicit Euler :math:`v' = v + \Delta v`, :math:`p' = p + \Delta t\, v'` of ``x (..., M, 6)`` and
    ``dv (..., M, 3)``, written into ``out`` (same shape as ``x``) without temporaries."""
    np.add(x[..., 3:], dv, out=out[..., 3:])
    np.multiply(out[..., 3:], dt, out=out[..., :3])
    out[..., :3] += x[..., :3]


def sweep(model, x0, us, offset=None):
    """The rollout of ``model`` from trusted ``x0 (M, 6)`` under ``us (N, nu)`` through :func:`forward_pass`,
    keeping the activations: ``xs (N+1, M, 6)`` and ``([psi layer (N, E, w)], [phi layer (N, M, w)])``, the
    activations written straight into one ``(N, ...)`` array per layer (the Jacobians' forward pass). The states
    equal :meth:`~gnnmpc_lite.gnn.GNNDynamics.rollout`'s to rounding: that one runs the prediction path.
    ``offset`` (trusted ``(M, 6)``, optional) is added to every predicted state: :math:`x_{k+1} = F(x_k, u_k) + d`,
    the offset-free disturbance (:mod:`gnnmpc_lite.control.offset_free`)."""
    n = us.shape[0]
    xs = np.empty((n + 1,) + x0.shape)
    xs[0] = x0
    f, e = model.folded(), model.graph.n_edge
    widths = lambda net: [net.n_in] + [w.shape[1] for w in net.weights[:-1]]  # noqa: E731
    stacked = ([np.empty((n, e, w)) for w in widths(f.psi)], [np.empty((n, x0.shape[0], w)) for w in widths(f.phi)])
    for k in range(n):  # the activations go straight into one (N, ...) array per layer
        out = ([a[k] for a in stacked[0]], [a[k] for a in stacked[1]])
        dv, _ = forward_pass(model, xs[k], us[k], keep=True, out=out)
        integrate_into(xs[k], dv, model.dt, xs[k + 1])
        if offset is not None:
            xs[k + 1] += offset
    return xs, stacked
