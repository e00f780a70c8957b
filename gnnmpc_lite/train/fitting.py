r"""Training the GNN dynamics: weighted one-step MSE (plus an optional rollout loss), hand-written backpropagation,
Adam, patience schedule.

The loss is the paper's training objective with a weight per node and state component,

.. math::

    L(\theta) = \frac{1}{S M} \sum_{s=1}^{S} \sum_{i=1}^{M}
        \lVert x^i_{s,+} - F^i_\theta(x_s, u_s) \rVert^2_{O_i} + \lambda \lVert \theta \rVert^2
        \;[+\, \rho\, L_H(\theta)] \;[+\, \mu\, P(\theta)],

over samples :math:`(x_s, u_s, x_{s,+})`, with a diagonal weight :math:`O_i` per node ``i``. By default
:math:`O_i` is the inverse variance of node ``i``'s *own* one-step increments, so every node is fitted to its
own scale: on a hanging trunk the node next to the base moves ~14x less than the tip, and a weight pooled over
nodes fits it to ~half its own scale, which leaves spurious slow modes in the linearization (issue 14).
The paper's pooled weight is still available as ``weight`` of shape ``(6,)``. The optional rollout term
:math:`\rho L_H` (:mod:`gnnmpc_lite.train.rollout`) charges errors that grow over ``H`` steps; the optional
stability term :math:`\mu P` (:mod:`gnnmpc_lite.train.penalty`, ``stability_weight``) charges the eigenvalues of
the rest linearization outside the radius ``stability_bound``.
The :math:`\ell_2` penalty is on the weight matrices. Gradients flow back through ``F``: integration ->
node MLP :math:`\phi` -> sum aggregation -> edge MLP :math:`\psi`.
"""

from __future__ import annotations

import sys

import numpy as np

from .._checks import as_float_array
from ..progress import progress_on
from ..gnn.model import NX, GNNDynamics, Normalization
from .rollout import Windows, gather_windows, rollout_loss_and_grads
from .loop import History, TrainConfig, train_loop
from .penalty import rest_penalty_and_grads

__all__ = ["TrainConfig", "History", "fit", "loss_and_grads", "fit_normalization", "node_weights", "train_loop"]


def _check_data(x, u, y, model: GNNDynamics, name: str = ""):
    m = model.graph.n_node
    x = as_float_array(x, f"x{name}", (None, m, NX))
    s = x.shape[0]
    u = as_float_array(u, f"u{name}", (s, model.nu))
    y = as_float_array(y, f"x_next{name}", (s, m, NX))
    return x, u, y


def fit_normalization(model: GNNDynamics, x, u, x_next) -> Normalization:
    """Feature statistics of a dataset: node states, edge differences, inputs and velocity increments.

    The state and edge statistics are those of the networks' inputs (``x - node_rest`` with
    ``GNNConfig.rest_offset``). They are pooled over nodes (and edges), deliberately: the networks are shared by all nodes, so
    one model runs on a graph of any size (issue 13), and a per-node normalisation would tie it to ``M``.
    Per-node scales enter through the loss weight instead (:func:`node_weights`).

    Parameters
    ----------
    x, x_next : ndarray, shape (S, M, 6)
    u : ndarray, shape (S, nu)
    """
    x, u, x_next = _check_data(x, u, x_next, model)
    g = model.graph
    x_phi = x if model.node_rest is None else x - model.node_rest  # what the networks see (GNNConfig.rest_offset)

    def stats(a):
        a = a.reshape(-1, a.shape[-1])
        return a.mean(axis=0), np.maximum(a.std(axis=0), 1e-8)

    x_mean, x_std = stats(x_phi)
    e_mean, e_std = stats(x_phi[:, g.receivers] - x_phi[:, g.senders]) if g.n_edge else (np.zeros(NX), np.ones(NX))
    u_mean, u_std = stats(u)
    dv_mean, dv_std = stats(x_next[..., 3:] - x[..., 3:])
    return Normalization(x_mean, x_std, e_mean, e_std, u_mean, u_std, dv_mean, dv_std)


def node_weights(x, x_next) -> np.ndarray:
    r"""Default loss weight: :math:`O_{i,c} = 1 / \operatorname{Var}_s(x^i_{s,+,c} - x^i_{s,c})`, shape ``(M, 6)``.

    Each node's own increment variance, so the base node of a trunk (increments ~14x smaller than the tip's)
    is fitted to its own scale. A component that never changes (variance below 1e-12) gets weight ``1e12``.

    Parameters
    ----------
    x, x_next : array_like, shape (S, M, 6)
    """
    x = as_float_array(x, "x", (None, None, NX))
    x_next = as_float_array(x_next, "x_next", x.shape)
    return 1.0 / np.maximum((x_next - x).var(axis=0), 1e-12)


def _check_weight(weight, m: int) -> np.ndarray:
    """``weight`` (6,) or (M, 6) -> (M, 6), refusing negative or all-zero weights."""
    w = as_float_array(weight, "weight")
    if w.shape not in ((NX,), (m, NX)):
        raise ValueError(f"`weight` must have shape (6,) or (M, 6)=({m}, 6), got {w.shape}")
    if np.any(w < 0) or not np.any(w > 0):  # a negative weight makes the loss unbounded below
        raise ValueError(f"`weight` must be >= 0 with at least one entry > 0, got {w.tolist()}")
    return np.broadcast_to(w, (m, NX)).copy()


def loss_and_grads(model: GNNDynamics, x, u, x_next, weight, l2: float = 0.0, need_grads: bool = True):
    r"""Loss :math:`L(\theta)` of the module docstring (one-step term) and its gradient, by hand-written backpropagation.

    Parameters
    ----------
    model : GNNDynamics
    x, x_next : ndarray, shape (S, M, 6)
    u : ndarray, shape (S, nu)
    weight : ndarray, shape (M, 6) or (6,)
        Diagonal of :math:`O_i` per node, or one diagonal shared by all nodes.
    l2 : float
        :math:`\lambda`.

    Returns
    -------
    loss : float
    grads : list of ndarray or None
        In the order ``psi.params + phi.params``.
    """
    s, m = x.shape[:2]
    out = model.forward_pass(x, u, keep=need_grads)  # the training forward pass, activations kept (trusted: checked by the caller)
    dv, acts = out if need_grads else (out, None)
    r = model.integrate(x, dv) - x_next  # (S, M, 6)
    scale = 1.0 / (s * m)
    weights = model.psi.weights + model.phi.weights
    loss = scale * float(np.sum(r * r * weight)) + l2 * sum(float(np.vdot(w, w)) for w in weights)
    if not need_grads:
        return loss, None
    # p' = p + dt (v + dv), v' = v + dv  =>  dL/d dv = dL/dv' + dt dL/dp'
    d_r = 2.0 * scale * r * weight
    grads = model.backward(acts, d_r[..., 3:] + model.dt * d_r[..., :3])
    _add_l2(model, grads, l2)
    return loss, grads


def _add_l2(model, grads, l2):
    for idx, p in enumerate(model.psi.params + model.phi.params):
        if p.ndim == 2 and l2:  # the l2 term penalises weight matrices, not biases
            grads[idx] = grads[idx] + 2.0 * l2 * p


def fit(model: GNNDynamics, x, u, x_next, *, config: TrainConfig | None = None, val=None, weight=None,
        normalize: bool = True, log=None, trajectories=None, val_trajectories=None, rest=None,
        progress=None) -> History:
    r"""Train ``model`` in place on one-step samples :math:`(x_s, u_s, x_{s,+})` [and rollout windows].

    Parameters
    ----------
    model : GNNDynamics
        Trained in place; on return it holds the parameters of the best validation epoch.
    x, x_next : array_like, shape (S, M, 6)
        States and successor states.
    u : array_like, shape (S, nu)
        Inputs.
    config : TrainConfig, optional
    val : tuple of (x, u, x_next), optional
        Explicit validation split; otherwise ``config.val_fraction`` of the samples is held out at random.
    weight : array_like, shape (M, 6) or (6,), optional
        Diagonal of :math:`O_i` per node (or shared); default :func:`node_weights` of the training split.
    normalize : bool
        Fit the model's :class:`Normalization` to the training split first (pooled over nodes: see
        :func:`fit_normalization`).
    log : callable or None
        Receives one line per epoch: epoch, train and validation loss, learning rate, elapsed time (and the stop);
        given, it is used whatever ``progress`` says.
    progress : None or bool
        Without ``log``: print those lines to stderr, ``None`` only when stderr is a terminal
        (:mod:`gnnmpc_lite.progress`), ``True`` always, ``False`` never.
    trajectories : tuple of (x (n, T+1, M, 6), u (n, T, nu)), optional
        Training trajectories for the rollout loss (required when ``config.rollout_steps > 1``); each minibatch
        draws ``config.windows_per_batch`` windows of ``H + 1`` states at random.
    val_trajectories : tuple of (x, u), optional
        Validation trajectories: the validation loss then adds :math:`\rho L_H` over their windows (starts every
        ``H`` steps), so the best epoch is chosen on the objective trained. Otherwise it is the one-step loss.
    rest : array_like, shape (M, 6), optional
        The rest state of the stability penalty (required when ``config.stability_weight > 0``), e.g.
        ``plant.rest_state()`` or :func:`gnnmpc_lite.train.stability.rest_from_data`; the validation objective then adds
        :math:`\mu P` too.

    Returns
    -------
    History
        ``val_loss`` is the data term (no :math:`\ell_2`) and ``train_loss`` the minibatch objective, each with
        the rollout term when it is on.
    """
    config = TrainConfig() if config is None else config
    if not isinstance(config, TrainConfig):
        raise TypeError(f"`config` must be a TrainConfig, got {type(config).__name__}")
    if log is not None and not callable(log):
        raise TypeError(f"`log` must be a callable or None, got {type(log).__name__}")
    if progress_on(progress) and log is None:
        def log(line):
            print(line, file=sys.stderr, flush=True)
    x, u, x_next = _check_data(x, u, x_next, model)
    rng = np.random.default_rng(config.seed)
    if val is None:
        order = rng.permutation(x.shape[0])
        n_val = int(round(config.val_fraction * x.shape[0]))
        if n_val < 1:
            raise ValueError(f"validation split is empty: {x.shape[0]} samples x val_fraction {config.val_fraction}")
        vi, ti = order[:n_val], order[n_val:]
        xv, uv, yv = x[vi], u[vi], x_next[vi]
        x, u, x_next = x[ti], u[ti], x_next[ti]
    else:
        xv, uv, yv = _check_data(*val, model, name="_val")
    if xv.shape[0] == 0 or x.shape[0] == 0:
        raise ValueError(f"need training and validation samples, got {x.shape[0]} and {xv.shape[0]}")
    h = config.rollout_steps
    roll = val_roll = None
    if h > 1:
        if trajectories is None:
            raise ValueError(f"`trajectories` (x (n, T+1, M, 6), u (n, T, nu)) are required with rollout_steps={h}")
        roll = Windows(model, trajectories, h, "trajectories")
        if val_trajectories is not None:
            val_roll = Windows(model, val_trajectories, h, "val_trajectories")
    weight = node_weights(x, x_next) if weight is None else _check_weight(weight, model.graph.n_node)
    if normalize:
        model.norm = fit_normalization(model, x, u, x_next)
    rho, mu = config.rollout_weight, config.stability_weight
    if mu:
        if rest is None:
            raise ValueError(f"`rest` (M, 6) is required with stability_weight={mu}")
        rest = as_float_array(rest, "rest", (model.graph.n_node, NX))

    rest_rho = [float("nan")]  # the spectral radius at rest after the last epoch, shown in its log line

    def val_objective():
        loss = _batched_loss(model, xv, uv, yv, weight)
        if val_roll is not None and rho:
            loss += rho * val_roll.loss(model, weight, val_roll.starts[::h])
        if mu:
            penalty, _, rest_rho[0] = rest_penalty_and_grads(model, rest, config.stability_bound, need_grads=False)
            loss += mu * penalty
        return loss

    def log_line(line):
        log(line + (f"  rho at rest {rest_rho[0]:.5f}" if mu and line.startswith("epoch") else ""))

    def batch_loss(b):
        loss, grads = loss_and_grads(model, x[b], u[b], x_next[b], weight, config.l2)
        if roll is not None and rho:
            pick = roll.starts[rng.integers(0, len(roll.starts), config.windows_per_batch)]
            r_loss, r_grads = rollout_loss_and_grads(model, *gather_windows(roll.x, roll.u, pick, h), weight)
            loss += rho * r_loss
            grads = [g + rho * rg for g, rg in zip(grads, r_grads)]
        if mu:
            s_loss, s_grads, _ = rest_penalty_and_grads(model, rest, config.stability_bound)
            loss += mu * s_loss
            grads = [g + mu * sg for g, sg in zip(grads, s_grads)]
        return loss, grads

    return train_loop(model.psi.params + model.phi.params, batch_loss, val_objective, x.shape[0], config, rng,
                      log=None if log is None else log_line, changed=model.params_changed)


def _batched_loss(model, x, u, y, weight, batch: int = 4096) -> float:
    """Data term of the loss (no l2) over a whole split, in batches to bound memory."""
    total = 0.0
    for start in range(0, x.shape[0], batch):
        sl = slice(start, start + batch)
        loss, _ = loss_and_grads(model, x[sl], u[sl], y[sl], weight, 0.0, need_grads=False)
        total += loss * x[sl].shape[0]
    return total / x.shape[0]
