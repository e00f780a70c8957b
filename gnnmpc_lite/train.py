r"""Training the GNN dynamics: weighted one-step MSE, hand-written backpropagation, Adam, patience schedule.

The loss is the paper's training objective

.. math::

    L(\theta) = \frac{1}{S M} \sum_{s=1}^{S} \sum_{i=1}^{M}
        \lVert x^i_{s,+} - F^i_\theta(x_s, u_s) \rVert^2_O + \lambda \lVert \theta \rVert^2 ,

over samples :math:`(x_s, u_s, x_{s,+})`, with a diagonal weight :math:`O` on the six state components
(by default the inverse variance of the one-step increments, so positions and velocities count alike) and
the :math:`\ell_2` penalty on the weight matrices. Gradients flow back through
``F``: integration -> node MLP :math:`\phi` -> sum aggregation -> edge MLP :math:`\psi`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ._checks import as_float_array
from .gnn import NX, GNNDynamics, Normalization

__all__ = ["TrainConfig", "History", "fit", "loss_and_grads", "fit_normalization"]


@dataclass(frozen=True)
class TrainConfig:
    """Optimiser settings (defaults suit the trunk dataset).

    Parameters
    ----------
    epochs : int
        Maximum number of passes over the training split.
    batch_size : int
        Samples per minibatch.
    lr : float
        Initial Adam step size.
    l2 : float
        Weight-decay coefficient :math:`\\lambda` on the weight matrices.
    patience : int
        Epochs without validation improvement before the learning rate is multiplied by ``lr_factor``.
    lr_factor : float
        Learning-rate reduction factor in (0, 1).
    min_lr : float
        Lower bound of the learning rate.
    stop_patience : int
        Epochs without validation improvement before training stops (the best parameters are restored).
    val_fraction : float
        Fraction of the samples held out for validation (when no explicit validation set is given).
    seed : int
        Seed of the minibatch shuffles and the split.
    """

    epochs: int = 100
    batch_size: int = 256
    lr: float = 1e-3
    l2: float = 1e-6
    patience: int = 5
    lr_factor: float = 0.5
    min_lr: float = 1e-6
    stop_patience: int = 15
    val_fraction: float = 0.1
    seed: int = 0

    def __post_init__(self):
        for name in ("epochs", "batch_size", "patience", "stop_patience"):
            if not isinstance(getattr(self, name), (int, np.integer)) or getattr(self, name) < 1:
                raise ValueError(f"`{name}` must be a positive int, got {getattr(self, name)!r}")
        if not self.lr > 0 or not self.min_lr >= 0 or not self.l2 >= 0:
            raise ValueError(f"need lr > 0, min_lr >= 0, l2 >= 0, got {self.lr}, {self.min_lr}, {self.l2}")
        if not 0 < self.lr_factor < 1:
            raise ValueError(f"`lr_factor` must lie in (0, 1), got {self.lr_factor}")
        if not 0 <= self.val_fraction < 1:
            raise ValueError(f"`val_fraction` must lie in [0, 1), got {self.val_fraction}")


@dataclass
class History:
    """Per-epoch record returned by :func:`fit` (lists of equal length)."""

    epoch: list = field(default_factory=list)
    train_loss: list = field(default_factory=list)
    val_loss: list = field(default_factory=list)
    lr: list = field(default_factory=list)
    elapsed: list = field(default_factory=list)
    best_epoch: int = 0
    initial_val_loss: float = float("nan")
    stopped: str = ""  # why training stopped before ``epochs`` for a reason other than early stopping


def _check_data(x, u, y, model: GNNDynamics, name: str = ""):
    m = model.graph.n_node
    x = as_float_array(x, f"x{name}", (None, m, NX))
    s = x.shape[0]
    u = as_float_array(u, f"u{name}", (s, model.nu))
    y = as_float_array(y, f"x_next{name}", (s, m, NX))
    return x, u, y


def fit_normalization(model: GNNDynamics, x, u, x_next) -> Normalization:
    """Feature statistics of a dataset: node states, edge differences, inputs and velocity increments.

    Parameters
    ----------
    x, x_next : ndarray, shape (S, M, 6)
    u : ndarray, shape (S, nu)
    """
    x, u, x_next = _check_data(x, u, x_next, model)
    g = model.graph

    def stats(a):
        a = a.reshape(-1, a.shape[-1])
        return a.mean(axis=0), np.maximum(a.std(axis=0), 1e-8)

    x_mean, x_std = stats(x)
    e_mean, e_std = stats(x[:, g.receivers] - x[:, g.senders]) if g.n_edge else (np.zeros(NX), np.ones(NX))
    u_mean, u_std = stats(u)
    dv_mean, dv_std = stats(x_next[..., 3:] - x[..., 3:])
    return Normalization(x_mean, x_std, e_mean, e_std, u_mean, u_std, dv_mean, dv_std)


def loss_and_grads(model: GNNDynamics, x, u, x_next, weight, l2: float = 0.0, need_grads: bool = True):
    r"""Loss :math:`L(\theta)` of the module docstring and its gradient, by hand-written backpropagation.

    Parameters
    ----------
    model : GNNDynamics
    x, x_next : ndarray, shape (S, M, 6)
    u : ndarray, shape (S, nu)
    weight : ndarray, shape (6,)
        Diagonal of :math:`O`.
    l2 : float
        :math:`\lambda`.

    Returns
    -------
    loss : float
    grads : list of ndarray or None
        In the order ``psi.params + phi.params``.
    """
    s, m = x.shape[:2]
    dv, acts = model._forward(x, u, keep=True)  # the model's one forward pass (trusted: checked by the caller)
    r = model.integrate(x, dv) - x_next  # (S, M, 6)
    scale = 1.0 / (s * m)
    weights = model.psi.weights + model.phi.weights
    loss = scale * float(np.einsum("smc,smc,c->", r, r, weight)) + l2 * sum(float(np.vdot(w, w)) for w in weights)
    if not need_grads:
        return loss, None
    # p' = p + dt (v + dv), v' = v + dv  =>  dL/d dv = dL/dv' + dt dL/dp'
    d_r = 2.0 * scale * r * weight
    grads = model.backward(acts, d_r[..., 3:] + model.dt * d_r[..., :3])
    for idx, p in enumerate(model.psi.params + model.phi.params):
        if p.ndim == 2:  # the l2 term penalises weight matrices, not biases
            grads[idx] = grads[idx] + 2.0 * l2 * p
    return loss, grads


class _Adam:
    """Adam (Kingma & Ba, 2015) on a list of arrays, updated in place."""

    def __init__(self, params, lr, beta1=0.9, beta2=0.999, eps=1e-8):
        self.params, self.lr, self.b1, self.b2, self.eps = params, lr, beta1, beta2, eps
        self.m = [np.zeros_like(p) for p in params]
        self.v = [np.zeros_like(p) for p in params]
        self.t = 0

    def step(self, grads):
        self.t += 1
        c1, c2 = 1 - self.b1**self.t, 1 - self.b2**self.t
        for p, gr, m, v in zip(self.params, grads, self.m, self.v):
            m *= self.b1
            m += (1 - self.b1) * gr
            v *= self.b2
            v += (1 - self.b2) * gr * gr
            p -= self.lr * (m / c1) / (np.sqrt(v / c2) + self.eps)


def fit(model: GNNDynamics, x, u, x_next, *, config: TrainConfig | None = None, val=None, weight=None,
        normalize: bool = True, log=print) -> History:
    r"""Train ``model`` in place on one-step samples :math:`(x_s, u_s, x_{s,+})`.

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
    weight : array_like, shape (6,), optional
        Diagonal of :math:`O`; by default the inverse variance of ``x_next - x`` per component.
    normalize : bool
        Fit the model's :class:`Normalization` to the training split first.
    log : callable or None
        Receives one line per epoch: epoch, train and validation loss, learning rate, elapsed time.

    Returns
    -------
    History
    """
    config = TrainConfig() if config is None else config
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
    if weight is None:
        inc = (x_next - x).reshape(-1, NX)
        weight = 1.0 / np.maximum(inc.var(axis=0), 1e-12)
    weight = as_float_array(weight, "weight", (NX,))
    if np.any(weight < 0) or not np.any(weight > 0):  # a negative weight makes the loss unbounded below
        raise ValueError(f"`weight` must be >= 0 with at least one entry > 0, got {weight}")
    if normalize:
        model.norm = fit_normalization(model, x, u, x_next)
    params = model.psi.params + model.phi.params
    opt = _Adam(params, config.lr)
    hist = History(initial_val_loss=_batched_loss(model, xv, uv, yv, weight))
    best, best_params, since_best, since_lr = np.inf, [p.copy() for p in params], 0, 0
    t0 = time.perf_counter()
    s = x.shape[0]
    for epoch in range(1, config.epochs + 1):
        order = rng.permutation(s)
        total = 0.0
        for start in range(0, s, config.batch_size):
            b = order[start:start + config.batch_size]
            loss, grads = loss_and_grads(model, x[b], u[b], x_next[b], weight, config.l2)
            opt.step(grads)
            model.params_changed()  # the folded networks are rebuilt from the updated weights
            total += loss * b.size
        val_loss = _batched_loss(model, xv, uv, yv, weight)
        hist.epoch.append(epoch)
        hist.train_loss.append(total / s)
        hist.val_loss.append(val_loss)
        hist.lr.append(opt.lr)
        hist.elapsed.append(time.perf_counter() - t0)
        if log is not None:
            log(f"epoch {epoch:4d}  train {total / s:.4e}  val {val_loss:.4e}  lr {opt.lr:.1e}  "
                f"{hist.elapsed[-1]:7.1f} s")
        if not np.isfinite(val_loss):
            hist.stopped = f"non-finite validation loss at epoch {epoch}; kept the best epoch's parameters"
            if log is not None:
                log(f"stopped: {hist.stopped}")
            break
        if val_loss < best:
            best, since_best, since_lr, hist.best_epoch = val_loss, 0, 0, epoch
            best_params = [p.copy() for p in params]
        else:
            since_best += 1
            since_lr += 1
            if since_lr >= config.patience:
                opt.lr, since_lr = max(opt.lr * config.lr_factor, config.min_lr), 0
            if since_best >= config.stop_patience:
                break
    for p, b in zip(params, best_params):
        p[...] = b
    model.params_changed()
    return hist


def _batched_loss(model, x, u, y, weight, batch: int = 4096) -> float:
    """Data term of the loss (no l2) over a whole split, in batches to bound memory."""
    total = 0.0
    for start in range(0, x.shape[0], batch):
        sl = slice(start, start + batch)
        loss, _ = loss_and_grads(model, x[sl], u[sl], y[sl], weight, 0.0, need_grads=False)
        total += loss * x[sl].shape[0]
    return total / x.shape[0]
