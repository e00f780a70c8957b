r"""Node models with a memory of the input: what sheath friction, tendon slack and backlash depend on.

A plant whose response depends on how the input got where it is (Coulomb friction on the tendons, a spool that
must cross its backlash gap after a reversal, a servo that lags its command) is not a function of
:math:`(x_k, u_k)` alone. The memory model extends every node's state with an actuator estimate
:math:`z \in \mathbb R^{n_u}`, a first-order filter of the applied inputs,

.. math::

    \tilde x^i = [p^i, v^i, z^i], \qquad z^i_{k+1} = (1 - \alpha)\, z^i_k + \alpha\, u_k, \qquad
    \Delta v^i = \phi\bigl(x^i, \textstyle\sum_j \psi(x^i - x^j), [u_k,\; u_k - z^i_k]\bigr),

with :math:`\alpha \in (0, 1]` (``rate``; :math:`\alpha = 1` keeps the last input, :math:`z_k = u_{k-1}`, so
:math:`u_k - z_k` is the input's last change and its sign the direction the tendons move). The network is a plain
node model (:class:`~gnnmpc_lite.gnn.model.GNNDynamics` or the MLP) whose input is the feature
:math:`\tilde u = [u, u - z]` of width :math:`2 n_u`: it trains on a dataset whose inputs are replaced by the
features (:func:`memory_dataset`), with every loss and schedule of the library unchanged.

Locality. Node :math:`i` reads only its own copy :math:`z^i` and its neighbours' :math:`x^j`, so the linearization
keeps the graph's sparsity on the augmented state (:math:`n_x = 6 + n_u`):

.. math::

    \tilde A^{ii} = \begin{bmatrix} A^{ii} & -B^i_{\Delta} \\ 0 & (1-\alpha) I \end{bmatrix}, \quad
    \tilde A^{ij} = \begin{bmatrix} A^{ij} & 0 \\ 0 & 0 \end{bmatrix}, \quad
    \tilde B^i = \begin{bmatrix} B^i_u + B^i_{\Delta} \\ \alpha I \end{bmatrix}, \quad
    \tilde c^i = \begin{bmatrix} c^i \\ 0 \end{bmatrix},

where :math:`[B^i_u, B^i_\Delta]` is the network's input Jacobian split at :math:`n_u`. Theorem 1 and both
condensers (generic and Toeplitz) take it as any other graph model (``tests/gnn/test_memory.py`` holds them to the
dense oracle on the augmented state).

One memory per plant. Every node's copy is the same filter of the same inputs, so along any trajectory the copies
are equal; the model's nonlinear maps (:meth:`InputMemory.step`, :meth:`InputMemory.rollout`) evaluate the
network once with the common copy and refuse states whose copies differ. The linearization is the per-node map's,
whose derivative in :math:`z^i` lands on node ``i`` alone. The memory starts at the rest input (zero) at the start
of a recorded trajectory and of a closed-loop run
(:class:`~gnnmpc_lite.control.memory_state.MemoryStateController` keeps it from the inputs it applies).
"""

from __future__ import annotations

import dataclasses
import numbers

import numpy as np

from .._checks import as_float_array
from ..protocols import NX
from .linear import LinearGraphDynamics

__all__ = ["InputMemory", "memory_dataset", "memory_features"]


def _check_rate(rate) -> float:
    if isinstance(rate, bool) or not isinstance(rate, numbers.Real) or not 0.0 < float(rate) <= 1.0:
        raise ValueError(f"the memory `rate` alpha must be a number in (0, 1], got {rate!r}")
    return float(rate)


def memory_features(us, rate: float = 1.0, z0=None) -> tuple[np.ndarray, np.ndarray]:
    r"""The network inputs :math:`\tilde u_k = [u_k, u_k - z_k]` along an input sequence and the memory itself.

    Parameters
    ----------
    us : array_like, shape (..., T, nu)
        Applied inputs :math:`u_0 .. u_{T-1}` (leading axes: trajectories).
    rate : float
        :math:`\alpha \in (0, 1]` of :math:`z_{k+1} = (1 - \alpha) z_k + \alpha u_k`.
    z0 : array_like, shape (..., nu), optional
        The memory before :math:`u_0` (default zeros: the rest input).

    Returns
    -------
    features : ndarray, shape (..., T, 2 nu)
    z : ndarray, shape (..., T+1, nu)
        :math:`z_0 .. z_T`.
    """
    us = as_float_array(us, "us")
    if us.ndim < 2:
        raise ValueError(f"`us` must have shape (..., T, nu), got {us.shape}")
    a = _check_rate(rate)
    z = np.empty(us.shape[:-2] + (us.shape[-2] + 1, us.shape[-1]))
    z[..., 0, :] = 0.0 if z0 is None else as_float_array(z0, "z0", us.shape[:-2] + (us.shape[-1],))
    for k in range(us.shape[-2]):
        z[..., k + 1, :] = (1.0 - a) * z[..., k, :] + a * us[..., k, :]  # exact at a = 1: the last input
    return np.concatenate([us, us - z[..., :-1, :]], axis=-1), z


def memory_dataset(ds, rate: float = 1.0):
    """``ds`` with its inputs replaced by the memory features (:func:`memory_features`, the memory starting at the
    rest input of every trajectory): the training set of an :class:`InputMemory` network, ``u (n, T, 2 nu)``."""
    features, _ = memory_features(ds.u, rate)
    return dataclasses.replace(ds, u=features, meta=dict(ds.meta, memory_rate=_check_rate(rate)))


class InputMemory:
    r"""A node model whose node states carry the actuator memory :math:`z` (module docstring).

    Parameters
    ----------
    inner : GNNDynamics or MLPDynamics
        A node-state model whose input is the feature :math:`[u, u - z]`: ``inner.nu = 2 nu``.
    rate : float
        :math:`\alpha \in (0, 1]`.

    Attributes
    ----------
    nu : int
        The plant's inputs.
    nx : int
        ``6 + nu``, the augmented node state.
    """

    def __init__(self, inner, rate: float = 1.0):
        for name in ("step", "rollout", "linearize"):
            if not callable(getattr(inner, name, None)):
                raise TypeError(f"the memory's network needs `{name}`, {type(inner).__name__} has none")
        if int(inner.nu) % 2:
            raise ValueError(f"the network's input must be the feature [u, u - z] of even width 2 nu, got nu="
                             f"{inner.nu}")
        self.inner, self.rate = inner, _check_rate(rate)
        self.nu = int(inner.nu) // 2
        self.nx = NX + self.nu
        self.dt = float(inner.dt)
        self.kind = getattr(inner, "kind", "gnn")

    def __repr__(self) -> str:
        return f"InputMemory({type(self.inner).__name__}, nu={self.nu}, rate={self.rate:g})"

    @property
    def graph(self):
        """The network's graph."""
        return self.inner.graph

    @property
    def n_node(self) -> int:
        """Number of plant nodes ``M``."""
        return int(self.inner.graph.n_node)

    def with_forward_dtype(self, dtype: str) -> "InputMemory":
        """The same memory model predicting in ``dtype`` (the network's
        :meth:`~gnnmpc_lite.gnn.model.GNNDynamics.with_forward_dtype`; the fast step's ``precision``)."""
        return InputMemory(self.inner.with_forward_dtype(dtype), self.rate)

    # ------------------------------------------------------------------ states
    def augment(self, x, z) -> np.ndarray:
        """The model state ``(..., M, 6 + nu)`` of node states ``x (..., M, 6)`` and the memory ``z (..., nu)``."""
        z = np.broadcast_to(np.asarray(z, dtype=float)[..., None, :], x.shape[:-1] + (self.nu,))
        return np.concatenate([x, z], axis=-1)

    def split(self, xa) -> tuple[np.ndarray, np.ndarray]:
        """``(x (..., M, 6), z (..., nu))`` of a model state ``(..., M, 6 + nu)`` whose nodes hold one memory."""
        xa = as_float_array(xa, "x", (..., self.n_node, self.nx))
        z = xa[..., 0, NX:]
        if not np.array_equal(xa[..., NX:], np.broadcast_to(z[..., None, :], xa.shape[:-1] + (self.nu,))):
            raise ValueError("the nodes' memory copies differ: a state of this model carries one actuator memory, "
                             "the same z on every node (InputMemory.augment builds one)")
        return xa[..., :NX], z

    # ------------------------------------------------------------------ the model's face
    def step(self, x, u) -> np.ndarray:
        r""":math:`\tilde x_{k+1}` ``(..., M, 6 + nu)`` of ``x (..., M, 6 + nu)`` and ``u (..., nu)``."""
        xp, z = self.split(x)
        u = as_float_array(u, "u", xp.shape[:-2] + (self.nu,))
        nxt = self.inner.step(xp, np.concatenate([u, u - z], axis=-1))
        return self.augment(nxt, (1.0 - self.rate) * z + self.rate * u)

    def rollout(self, x0, us) -> np.ndarray:
        """``(T+1, M, 6 + nu)`` from ``x0 (M, 6 + nu)`` under ``us (T, nu)``: the network's rollout on the
        features."""
        xp, z0 = self.split(x0)
        us = as_float_array(us, "us", (None, self.nu))
        features, z = memory_features(us, self.rate, z0)
        return self.augment(self.inner.rollout(xp, features), z)

    def linearize(self, xs, us) -> LinearGraphDynamics:
        r"""The augmented linearization (module docstring) along ``xs (N, M, 6 + nu)``, ``us (N, nu)``."""
        xp, z = self.split(xs)
        us = as_float_array(us, "us", (xp.shape[0], self.nu))
        return self._augmented(self.inner.linearize(xp, np.concatenate([us, us - z], axis=-1)))

    def linearize_rollout(self, x0, us, *, offset=None) -> tuple[np.ndarray, LinearGraphDynamics]:
        r"""The nominal rollout and its augmented linearization in the network's one sweep (where it has one);
        ``offset (M, 6 + nu)``: a constant added to every predicted state, zero on the memory (the offset-free
        disturbance acts on the node states)."""
        xp, z0 = self.split(x0)
        us = as_float_array(us, "us", (None, self.nu))
        features, z = memory_features(us, self.rate, z0)
        inner_offset = None
        if offset is not None:
            offset = as_float_array(offset, "offset", (self.n_node, self.nx))
            if np.any(offset[:, NX:]):
                raise ValueError("the offset must be zero on the memory z (the memory is known exactly)")
            inner_offset = offset[:, :NX]
        sweep = getattr(self.inner, "linearize_rollout", None)
        if callable(sweep):
            xs, lin = sweep(xp, features, offset=inner_offset)
        else:
            xs = self.inner.rollout(xp, features)
            if inner_offset is not None:
                raise TypeError(f"{type(self.inner).__name__} has no one-pass sweep to carry an offset")
            lin = self.inner.linearize(xs[:-1], features)
        return self.augment(xs, z), self._augmented(lin)

    def linearize_frozen(self, xs, us) -> LinearGraphDynamics:
        """Frozen sensitivities (stage 0's Jacobians, the offsets keeping the nominal ``xs (N+1, M, 6 + nu)``
        exact), time-invariant on the augmented state."""
        xp, z = self.split(xs)
        us = as_float_array(us, "us", (xp.shape[0] - 1, self.nu))
        features = np.concatenate([us, us - z[:-1]], axis=-1)
        return self._augmented(self.inner.linearize_frozen(xp, features))

    def _augmented(self, lin: LinearGraphDynamics) -> LinearGraphDynamics:
        nu, a = self.nu, self.rate
        stages = 1 if lin.time_invariant else lin.horizon
        Bn = lin.B[:stages]
        n, m, e = stages, lin.graph.n_node, lin.graph.n_edge
        A_self = np.zeros((n, m, self.nx, self.nx))
        A_self[..., :NX, :NX] = lin.A_self[:stages]
        A_self[..., :NX, NX:] = -Bn[..., nu:]
        A_self[..., NX:, NX:] = (1.0 - a) * np.eye(nu)
        A_edge = np.zeros((n, e, self.nx, self.nx))
        A_edge[..., :NX, :NX] = lin.A_edge[:stages]
        B = np.zeros((n, m, self.nx, nu))
        B[..., :NX, :] = Bn[..., :nu] + Bn[..., nu:]
        B[..., NX:, :] = a * np.eye(nu)
        c = np.zeros((lin.horizon, m, self.nx))
        c[..., :NX] = lin.c
        if lin.time_invariant:
            return LinearGraphDynamics.stationary(A_self[0], A_edge[0], B[0], c, lin.graph)
        return LinearGraphDynamics(A_self, A_edge, B, c, lin.graph)

    # ------------------------------------------------------------------ data
    def feature_dataset(self, ds):
        """:func:`memory_dataset` of ``ds`` at this model's rate: the network's open-loop data (Table I scores the
        memory model as ``inner`` on it, the memory from the recorded inputs)."""
        return memory_dataset(ds, self.rate)
