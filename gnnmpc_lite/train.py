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
:math:`\rho L_H` (:mod:`gnnmpc_lite.train_rollout`) charges errors that grow over ``H`` steps; the optional
stability term :math:`\mu P` (:mod:`gnnmpc_lite.train_stability`, ``stability_weight``) charges the eigenvalues of
the rest linearization outside the radius ``stability_bound``.
The :math:`\ell_2` penalty is on the weight matrices. Gradients flow back through ``F``: integration ->
node MLP :math:`\phi` -> sum aggregation -> edge MLP :math:`\psi`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ._checks import as_float_array
from .gnn import NX, GNNDynamics, Normalization
from .train_rollout import Windows, gather_windows, rollout_loss_and_grads
from .train_stability import rest_penalty_and_grads

__all__ = ["TrainConfig", "History", "fit", "loss_and_grads", "fit_normalization", "node_weights", "train_loop"]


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
    rollout_steps : int
        :math:`H`: with ``H > 1`` the multi-step loss :math:`L_H` over windows of ``H + 1`` consecutive states is
        added (``fit(trajectories=...)`` then required); ``1`` (default) trains on the one-step loss alone.
    rollout_weight : float
        :math:`\\rho \\ge 0`, the weight of :math:`L_H`.
    rollout_batch : int or None
        Windows per minibatch (one rollout minibatch per one-step minibatch); default
        ``max(1, batch_size // rollout_steps)``, so the rollout term costs about as much as the one-step term.
    stability_weight : float
        :math:`\\mu \\ge 0`, the weight of the rest-stability penalty :math:`P`
        (:func:`gnnmpc_lite.train_stability.rest_penalty_and_grads`, ``fit(rest=...)`` then required); ``0``
        (default) leaves it off.
    stability_bound : float
        :math:`b > 0`: eigenvalues of the rest linearization with modulus above ``b`` pay (default 1).
    time_budget : float or None
        Seconds of training: the loop stops before an epoch that would end past the budget (its duration
        predicted by the longest epoch so far) and keeps the best validation epoch; ``None`` (default): no limit.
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
    rollout_steps: int = 1
    rollout_weight: float = 1.0
    rollout_batch: int | None = None
    stability_weight: float = 0.0
    stability_bound: float = 1.0
    time_budget: float | None = None

    def __post_init__(self):
        for name in ("epochs", "batch_size", "patience", "stop_patience", "rollout_steps", "rollout_batch"):
            if name == "rollout_batch" and self.rollout_batch is None:
                continue
            val = getattr(self, name)
            if isinstance(val, bool) or not isinstance(val, (int, np.integer)) or val < 1:
                raise ValueError(f"`{name}` must be a positive int, got {val!r}")
        if not self.lr > 0 or not self.min_lr >= 0 or not self.l2 >= 0:
            raise ValueError(f"need lr > 0, min_lr >= 0, l2 >= 0, got {self.lr}, {self.min_lr}, {self.l2}")
        if not 0 < self.lr_factor < 1:
            raise ValueError(f"`lr_factor` must lie in (0, 1), got {self.lr_factor}")
        if not 0 <= self.val_fraction < 1:
            raise ValueError(f"`val_fraction` must lie in [0, 1), got {self.val_fraction}")
        if not (np.isfinite(self.rollout_weight) and self.rollout_weight >= 0):
            raise ValueError(f"`rollout_weight` must be a finite float >= 0, got {self.rollout_weight!r}")
        if not (np.isfinite(self.stability_weight) and self.stability_weight >= 0):
            raise ValueError(f"`stability_weight` must be a finite float >= 0, got {self.stability_weight!r}")
        if not (np.isfinite(self.stability_bound) and self.stability_bound > 0):
            raise ValueError(f"`stability_bound` must be a finite radius > 0, got {self.stability_bound!r}")
        if self.time_budget is not None and not (np.isfinite(self.time_budget) and self.time_budget > 0):
            raise ValueError(f"`time_budget` must be None or a finite number of seconds > 0, got {self.time_budget!r}")

    @property
    def windows_per_batch(self) -> int:
        """Rollout windows per minibatch (``rollout_batch`` or its default)."""
        return self.rollout_batch or max(1, self.batch_size // self.rollout_steps)


@dataclass
class History:
    """Per-epoch record returned by :func:`fit` (lists of equal length)."""

    epoch: list = field(default_factory=list)
    train_loss: list = field(default_factory=list)
    val_loss: list = field(default_factory=list)
    lr: list = field(default_factory=list)
    elapsed: list = field(default_factory=list)
    best_epoch: int = 0  # 0: no epoch beat the starting parameters, which were kept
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
    out = model.forward_pass(x, u, keep=need_grads)  # the model's one forward pass (trusted: checked by the caller)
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
        normalize: bool = True, log=print, trajectories=None, val_trajectories=None, rest=None) -> History:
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
        Receives one line per epoch: epoch, train and validation loss, learning rate, elapsed time.
    trajectories : tuple of (x (n, T+1, M, 6), u (n, T, nu)), optional
        Training trajectories for the rollout loss (required when ``config.rollout_steps > 1``); each minibatch
        draws ``config.windows_per_batch`` windows of ``H + 1`` states at random.
    val_trajectories : tuple of (x, u), optional
        Validation trajectories: the validation loss then adds :math:`\rho L_H` over their windows (starts every
        ``H`` steps), so the best epoch is chosen on the objective trained. Otherwise it is the one-step loss.
    rest : array_like, shape (M, 6), optional
        The rest state of the stability penalty (required when ``config.stability_weight > 0``), e.g.
        ``plant.rest_state()`` or :func:`gnnmpc_lite.stability.rest_from_data`; the validation objective then adds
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


def train_loop(params, batch_loss, val_loss_fn, n_samples: int, config: TrainConfig, rng, *, log=print,
               changed=None) -> History:
    """The optimiser loop shared by every model trained here (the GNN, the MLP baseline): Adam over shuffled
    minibatches, the patience schedule on the validation loss, early stopping, the best epoch's parameters restored.

    Parameters
    ----------
    params : list of ndarray
        Updated in place.
    batch_loss : callable
        ``batch_loss(indices) -> (loss, grads)`` for one minibatch, ``grads`` in the order of ``params``.
    val_loss_fn : callable
        ``val_loss_fn() -> float``, the validation objective after each epoch.
    n_samples : int
        Training samples; each epoch visits a permutation of them drawn from ``rng``.
    config : TrainConfig
    rng : numpy.random.Generator
    log : callable or None
        One line per epoch.
    changed : callable, optional
        Called after every parameter update (e.g. ``GNNDynamics.params_changed`` to refold the networks).
    """
    opt = _Adam(params, config.lr)
    hist = History(initial_val_loss=val_loss_fn())
    # the starting point is a candidate too: a continued run (``train --init``) never ends worse than it started
    best = hist.initial_val_loss if np.isfinite(hist.initial_val_loss) else np.inf
    best_params, since_best, since_lr = [p.copy() for p in params], 0, 0
    t0, longest = time.perf_counter(), 0.0
    for epoch in range(1, config.epochs + 1):
        order = rng.permutation(n_samples)
        total = 0.0
        for start in range(0, n_samples, config.batch_size):
            b = order[start:start + config.batch_size]
            loss, grads = batch_loss(b)
            opt.step(grads)
            if changed is not None:
                changed()
            total += loss * b.size
        val_loss = val_loss_fn()
        hist.epoch.append(epoch)
        hist.train_loss.append(total / n_samples)
        hist.val_loss.append(val_loss)
        hist.lr.append(opt.lr)
        hist.elapsed.append(time.perf_counter() - t0)
        longest = max(longest, hist.elapsed[-1] - (hist.elapsed[-2] if epoch > 1 else 0.0))
        if log is not None:
            log(f"epoch {epoch:4d}  train {total / n_samples:.4e}  val {val_loss:.4e}  lr {opt.lr:.1e}  "
                f"{hist.elapsed[-1]:7.1f} s{_eta(hist, config)}")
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
        if config.time_budget is not None and epoch < config.epochs and hist.elapsed[-1] + longest > config.time_budget:
            hist.stopped = (f"time budget of {config.time_budget:g} s: epoch {epoch + 1} would end past it; kept the "
                            f"best epoch {hist.best_epoch}")
            if log is not None:
                log(f"stopped: {hist.stopped}")
            break
    for p, b in zip(params, best_params):
        p[...] = b
    if changed is not None:
        changed()
    return hist


def _eta(hist: History, config: TrainConfig) -> str:
    """``"  ETA ... s"``: the remaining epochs at the mean epoch time so far, capped by the time budget (an upper
    bound: early stopping may end sooner)."""
    done = hist.epoch[-1]
    if done >= config.epochs:
        return ""
    left = (config.epochs - done) * hist.elapsed[-1] / done
    if config.time_budget is not None:
        left = min(left, max(config.time_budget - hist.elapsed[-1], 0.0))
    return f"  ETA <= {left:.0f} s"


def _batched_loss(model, x, u, y, weight, batch: int = 4096) -> float:
    """Data term of the loss (no l2) over a whole split, in batches to bound memory."""
    total = 0.0
    for start in range(0, x.shape[0], batch):
        sl = slice(start, start + batch)
        loss, _ = loss_and_grads(model, x[sl], u[sl], y[sl], weight, 0.0, need_grads=False)
        total += loss * x[sl].shape[0]
    return total / x.shape[0]
