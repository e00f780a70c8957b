r"""Full-body obstacle avoidance: spherical obstacles as linearized node constraints of the OCP.

Every node ``i`` at every stage ``k`` must keep clear of every sphere :math:`(o, r)`,

.. math::

    \lVert p^i_k - o \rVert_2 \ge r + \text{margin} .

This set is not convex. Around the SQP-RTI nominal :math:`\hat p^i_k` it is replaced by the supporting
half-space of the (margin-inflated) sphere whose normal points from the centre to the nominal,

.. math::

    n^{i\top}_k (p^i_k - o) \ge r + \text{margin}, \qquad
    n^i_k = \frac{\hat p^i_k - o}{\lVert \hat p^i_k - o \rVert_2} ,

written as a :class:`~gnnmpc_lite.ocp.NodeConstraint` row
:math:`-n^{i\top}_k p^i_k \le -(n^{i\top}_k o + r + \text{margin})` on the position part of :math:`x^i_k`.
Since :math:`\lVert p - o \rVert \ge n^\top (p - o)` for a unit ``n``, every point of the half-space lies
outside the sphere: the linearization is conservative, and tight at the projection
:math:`o + (r + \text{margin})\, n` of the nominal onto the sphere.

Where we deviate from the paper: the paper adds obstacle barrier *costs*; here the obstacles are hard
linear *constraints*. They keep the QP convex (a barrier's Gauss-Newton term is not exact and needs a
penalty weight to tune) and enter the condenser's constraint rows exactly (Theorem 1,
:math:`C^i_x \Gamma^i_{u,k} u \le d^i_x - C^i_x w^i_k`). The price: near an obstacle, with bounded inputs
or a poor model, the QP can become infeasible. No slack is added; the controller's fallback
(:class:`~gnnmpc_lite.mpc.SQPRTIController`: apply the shifted previous plan, reset the nominal after
repeated failures) handles it, and the failures are counted.

One row is emitted per (node, stage, obstacle) whether it is active or not, so the QP has a fixed number
of rows and :class:`~gnnmpc_lite.qp.QPSolver` keeps its OSQP workspace from step to step.
:func:`obstacle_rows` gives them in the array form (:class:`~gnnmpc_lite.terms.NodeRows`) that
``SQPRTIController(constraint_fn=...)`` returns every step; :func:`obstacle_constraints` gives the same rows as
:class:`~gnnmpc_lite.terms.NodeConstraint` objects, for reading and for a static OCP.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._checks import as_float_array, as_index_array
from .terms import NodeConstraint, NodeRows

__all__ = ["Obstacle", "obstacle_constraints", "obstacle_distances", "obstacle_rows"]


@dataclass(frozen=True, eq=False)
class Obstacle:
    """A sphere with ``center`` (3,) in metres and ``radius`` > 0 (m), validated on construction."""

    center: np.ndarray
    radius: float

    def __post_init__(self):
        c = np.array(as_float_array(self.center, "Obstacle.center", (3,)), dtype=float)
        c.setflags(write=False)
        r = float(as_float_array(self.radius, "Obstacle.radius", ()))
        if not r > 0:
            raise ValueError(f"`Obstacle.radius` must be > 0, got {r}")
        object.__setattr__(self, "center", c)
        object.__setattr__(self, "radius", r)


def _as_obstacles(obstacles) -> list[Obstacle]:
    if isinstance(obstacles, Obstacle):
        return [obstacles]
    obs = list(obstacles)
    for a, ob in enumerate(obs):
        if not isinstance(ob, Obstacle):
            raise TypeError(f"`obstacles[{a}]` must be an Obstacle, got {type(ob).__name__}")
    return obs


def obstacle_constraints(x_hat, obstacles, margin: float = 0.0, nodes=None, stages=None) -> list[NodeConstraint]:
    r"""Linearized sphere avoidance :math:`-n^{i\top}_k p^i_k \le -(n^{i\top}_k o + r + \text{margin})`
    around the nominal, :math:`n^i_k = (\hat p^i_k - o) / \lVert \hat p^i_k - o \rVert` (module docstring).

    Parameters
    ----------
    x_hat : array_like, shape (N+1, M, nx)
        Nominal node states; positions are ``x_hat[..., :3]``.
    obstacles : Obstacle or sequence of Obstacle
        ``K`` spheres.
    margin : float
        Extra clearance (m) added to every radius, ``>= 0``.
    nodes : sequence of int, optional
        Constrained nodes (default all ``M``).
    stages : sequence of int, optional
        Constrained stages in ``[1, N]`` (default all ``1..N``; stage 0 is the fixed measurement).

    Returns
    -------
    list of NodeConstraint
        One per (stage, node), in that order, each with ``K`` rows (one per obstacle, in order) and
        ``stages=(k,)``. Where a nominal coincides with a centre the normal is ``+z``.
    """
    x_hat, obs, margin, nodes, stages = _checked(x_hat, obstacles, margin, nodes, stages)
    if not obs:
        return []
    C, d = _half_spaces(x_hat, obs, margin, nodes, stages)
    return [NodeConstraint(node=int(i), C=C[a, b], d=d[a, b], stages=(int(k),))
            for a, k in enumerate(stages) for b, i in enumerate(nodes)]


def obstacle_rows(x_hat, obstacles, margin: float = 0.0, nodes=None) -> NodeRows:
    r"""The half-spaces of :func:`obstacle_constraints` at every stage ``1..N``, in array form.

    Parameters
    ----------
    x_hat : array_like, shape (N+1, M, nx)
        Nominal node states.
    obstacles : Obstacle or sequence of Obstacle
        ``K`` spheres.
    margin : float
        Extra clearance (m), ``>= 0``.
    nodes : sequence of int, optional
        Constrained nodes (default all ``M``).

    Returns
    -------
    NodeRows
        ``r = m K`` rows per stage, ordered by node, then obstacle.
    """
    x_hat, obs, margin, nodes, stages = _checked(x_hat, obstacles, margin, nodes, None)
    N, nx = x_hat.shape[0] - 1, x_hat.shape[2]
    if not obs:
        return NodeRows(np.zeros((N, 0), np.int64), np.zeros((N, 0, nx)), np.zeros((N, 0)))
    C, d = _half_spaces(x_hat, obs, margin, nodes, stages)  # (N, m, K, nx), (N, m, K)
    K = len(obs)
    node = np.broadcast_to(np.repeat(nodes, K), (N, nodes.size * K))
    return NodeRows.trusted(node, C.reshape(N, -1, nx), d.reshape(N, -1))  # well-formed by construction


def _checked(x_hat, obstacles, margin, nodes, stages):
    x_hat = as_float_array(x_hat, "x_hat")
    if x_hat.ndim != 3 or x_hat.shape[0] < 2 or x_hat.shape[2] < 3:
        raise ValueError(f"`x_hat` must have shape (N+1, M, nx) with N >= 1 and nx >= 3, got {x_hat.shape}")
    N, M = x_hat.shape[0] - 1, x_hat.shape[1]
    obs = _as_obstacles(obstacles)
    margin = float(as_float_array(margin, "margin", ()))
    if margin < 0:
        raise ValueError(f"`margin` must be >= 0, got {margin}")
    nodes = np.arange(M) if nodes is None else as_index_array(nodes, "nodes")
    if nodes.size and (nodes.min() < 0 or nodes.max() >= M):
        raise ValueError(f"`nodes` must lie in [0, {M - 1}], got {nodes.tolist()}")
    stages = np.arange(1, N + 1) if stages is None else as_index_array(stages, "stages")
    if stages.size and (stages.min() < 1 or stages.max() > N):
        raise ValueError(f"`stages` must lie in [1, {N}], got {stages.tolist()}")
    return x_hat, obs, margin, nodes, stages


def _half_spaces(x_hat, obs, margin, nodes, stages):
    """``C (S, m, K, nx)`` and ``d (S, m, K)`` of the supporting planes at the nominal (module docstring)."""
    o = np.stack([ob.center for ob in obs])  # (K, 3)
    rad = np.array([ob.radius for ob in obs]) + margin  # (K,)
    diff = x_hat[stages][:, nodes, None, :3] - o  # (S, m, K, 3)
    dist = np.linalg.norm(diff, axis=-1, keepdims=True)
    normal = np.where(dist > 0, diff / np.where(dist > 0, dist, 1.0), np.array([0.0, 0.0, 1.0]))
    C = np.zeros(normal.shape[:3] + (x_hat.shape[2],))
    C[..., :3] = -normal
    d = -(np.einsum("smkc,kc->smk", normal, o) + rad)
    return C, d


def obstacle_distances(positions, obstacles) -> np.ndarray:
    r"""Signed clearance :math:`\lVert p - o \rVert - r` of points from spheres.

    Parameters
    ----------
    positions : array_like, shape (..., 3)
    obstacles : Obstacle or sequence of Obstacle

    Returns
    -------
    ndarray, shape (..., K)
        Negative inside a sphere.
    """
    p = as_float_array(positions, "positions")
    if p.ndim < 1 or p.shape[-1] != 3:
        raise ValueError(f"`positions` must have shape (..., 3), got {p.shape}")
    obs = _as_obstacles(obstacles)
    o = np.stack([ob.center for ob in obs]) if obs else np.zeros((0, 3))
    r = np.array([ob.radius for ob in obs])
    return np.linalg.norm(p[..., None, :] - o, axis=-1) - r
