r"""Node terms of the OCP: half-space constraints and least-squares cost rows, each on one node's state.

Everything here acts on a single node's state :math:`x^i_k`, which is why it condenses node by node
(Theorem 1): a constraint row needs only :math:`\Gamma^i_{u,k}`, a cost row adds
:math:`\Gamma^{i\top}_{u,k} L^{i\top}_k L^i_k \Gamma^i_{u,k}` to ``H``.

* :class:`NodeConstraint` — the friendly constructor: :math:`C^i_x x^i_k \le d^i_x` on one node at a set of
  stages, validated on construction; an OCP holds a tuple of them, flattened once to rows.
* :class:`NodeRows` — the array form the condenser consumes and a controller's ``constraint_fn`` returns every
  step: ``r`` rows per stage, row ``a`` of stage ``k`` reads ``coef[k-1, a] @ x[k, node[k-1, a]] <= rhs[k-1, a]``.
  ``rhs = +inf`` makes a row inactive, so the number of rows (and the QP's pattern) can stay fixed.
* :class:`CostTerms` — extra cost :math:`\tfrac12 \sum_{k=0}^{N} \sum_i \lVert L^i_k x^i_k - t^i_k \rVert^2`
  with ``r`` rows per node and stage, which a controller's ``cost_fn`` returns every step (Gauss-Newton
  models of barrier or output costs around the nominal). It is the OCP's linear state term in least-squares
  form: :math:`\tfrac12 \lVert L x - t \rVert^2 = \tfrac12 x^\top L^\top L x - t^\top L x + \text{const}`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._checks import as_float_array, as_index_array

__all__ = ["CostTerms", "NodeConstraint", "NodeRows"]


@dataclass(frozen=True, eq=False)
class NodeConstraint:
    r"""Half-space constraints :math:`C^i_x x^i_k \le d^i_x` on one node at a set of stages.

    Parameters
    ----------
    node : int
        The node ``i``.
    C : array_like, shape (n_c, nx)
        Rows of :math:`C^i_x`.
    d : array_like, shape (n_c,)
        Right-hand side :math:`d^i_x` (``+inf`` allowed: the row is inactive).
    stages : sequence of int, optional
        Stages ``k`` in ``[1, N]`` where the constraint holds; ``None`` (default) means all of ``1..N``.
    """

    node: int
    C: np.ndarray
    d: np.ndarray
    stages: tuple | None = None

    def __post_init__(self):
        if isinstance(self.node, bool) or not isinstance(self.node, (int, np.integer)):
            raise TypeError(f"`NodeConstraint.node` must be an int, got {type(self.node).__name__}")
        C = as_float_array(self.C, "NodeConstraint.C")
        if C.ndim != 2:
            raise ValueError(f"`NodeConstraint.C` must have shape (n_c, nx), got {C.shape}")
        d = as_float_array(self.d, "NodeConstraint.d", (C.shape[0],), finite=False)
        if np.any(np.isnan(d)) or np.any(d == -np.inf):
            raise ValueError("`NodeConstraint.d` must not hold NaN or -inf")
        stages = None if self.stages is None else tuple(int(s) for s in as_index_array(self.stages, "NodeConstraint.stages"))
        if stages is not None and len(set(stages)) != len(stages):
            raise ValueError(f"`NodeConstraint.stages` must not repeat a stage, got {list(stages)}")
        for name, val in (("node", int(self.node)), ("C", C), ("d", d), ("stages", stages)):
            object.__setattr__(self, name, val)



@dataclass(frozen=True, eq=False)
class NodeRows:
    r"""Node half-space rows in array form: ``r`` rows at each stage ``k = 1..N``.

    Row ``a`` of stage ``k`` reads :math:`\text{coef}_{k-1,a}^\top x^{\text{node}_{k-1,a}}_k \le \text{rhs}_{k-1,a}`.

    Parameters
    ----------
    node : array_like of int, shape (N, r)
    coef : array_like, shape (N, r, nx)
    rhs : array_like, shape (N, r)
        ``+inf`` allowed (an inactive row); NaN and ``-inf`` are not.
    """

    node: np.ndarray
    coef: np.ndarray
    rhs: np.ndarray

    def __post_init__(self):
        coef = as_float_array(self.coef, "NodeRows.coef")
        if coef.ndim != 3:
            raise ValueError(f"`NodeRows.coef` must have shape (N, r, nx), got {coef.shape}")
        node = np.asarray(self.node)
        if node.shape != coef.shape[:2]:
            raise ValueError(f"`NodeRows.node` must have shape (N, r)={coef.shape[:2]}, got {node.shape}")
        node = as_index_array(node.ravel(), "NodeRows.node").reshape(node.shape)
        rhs = as_float_array(self.rhs, "NodeRows.rhs", coef.shape[:2], finite=False)
        if np.any(np.isnan(rhs)) or np.any(rhs == -np.inf):
            raise ValueError("`NodeRows.rhs` must not hold NaN or -inf")
        for name, val in (("node", node), ("coef", coef), ("rhs", rhs)):
            object.__setattr__(self, name, val)

    @classmethod
    def trusted(cls, node, coef, rhs) -> "NodeRows":
        """Rows from a producer that builds them well-formed (int64 ``node``, float ``coef``/``rhs`` of matching
        shapes, no NaN): no validation, for the per-step path (e.g. :func:`~gnnmpc_lite.obstacles.obstacle_rows`)."""
        rows = object.__new__(cls)
        for name, val in (("node", node), ("coef", coef), ("rhs", rhs)):
            object.__setattr__(rows, name, val)
        return rows

    @property
    def horizon(self) -> int:
        """Number of stages ``N`` (rows for stages ``1..N``)."""
        return self.coef.shape[0]

    @property
    def n_rows(self) -> int:
        """Rows per stage ``r``."""
        return self.coef.shape[1]

    def check(self, horizon: int, n_node: int, nx: int) -> "NodeRows":
        """Refuse rows of another problem's sizes; return ``self``."""
        if self.coef.shape[0] != horizon or self.coef.shape[2] != nx:
            raise ValueError(f"`NodeRows.coef` must have shape (N, r, nx)=({horizon}, r, {nx}), got {self.coef.shape}")
        if self.node.size and (self.node.min() < 0 or self.node.max() >= n_node):
            raise ValueError(f"`NodeRows.node` must lie in [0, {n_node - 1}], got {self.node.min()}..{self.node.max()}")
        return self


@dataclass(frozen=True, eq=False)
class CostTerms:
    r"""Least-squares node cost rows :math:`\tfrac12 \sum_{k=0}^{N} \sum_i \lVert L^i_k x^i_k - t^i_k \rVert^2`.

    Parameters
    ----------
    L : array_like, shape (N+1, M, r, nx)
        Rows :math:`L^i_k` (zeros where a node has no term).
    t : array_like, shape (N+1, M, r)
        Targets :math:`t^i_k`.
    """

    L: np.ndarray
    t: np.ndarray

    def __post_init__(self):
        L = as_float_array(self.L, "CostTerms.L")
        if L.ndim != 4:
            raise ValueError(f"`CostTerms.L` must have shape (N+1, M, r, nx), got {L.shape}")
        t = as_float_array(self.t, "CostTerms.t", L.shape[:3])
        object.__setattr__(self, "L", L)
        object.__setattr__(self, "t", t)

    def check(self, horizon: int, n_node: int, nx: int) -> "CostTerms":
        """Refuse terms of another problem's sizes; return ``self``."""
        want = (horizon + 1, n_node)
        if self.L.shape[:2] != want or self.L.shape[3] != nx:
            raise ValueError(f"`CostTerms.L` must have shape (N+1, M, r, nx)=({horizon + 1}, {n_node}, r, {nx}), "
                             f"got {self.L.shape}")
        return self
