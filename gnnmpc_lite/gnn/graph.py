r"""The interaction graph of the M subsystems.

Edge ``e`` carries information from the sender ``j = senders[e]`` to the receiver ``i = receivers[e]``;
node ``i`` aggregates the messages :math:`\sum_{j \in \mathcal N(i)} \psi(x^i - x^j)` over its incoming edges.
The in-degree of ``i`` is the number of such edges, and ``d = max_degree`` bounds the cost of every per-node
operation in the local condenser (Theorem 1 of Eberhard et al.).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .._checks import as_index_array

__all__ = ["Graph", "chain", "grid"]


#: Largest number of nodes (edge keys ``receiver * M + sender`` must fit in int64).
MAX_NODES = 2**31


def _indices(value, name: str) -> np.ndarray:
    """``as_index_array`` that also refuses NaN/inf and indices beyond int64 (which would otherwise wrap to
    -9223372036854775808 and be reported as that)."""
    arr = np.asarray(value)
    if arr.dtype.kind in "fc" and not np.all(np.isfinite(arr)):
        raise ValueError(f"`{name}` must hold finite integers, got {arr[~np.isfinite(arr)][0]}")
    if arr.dtype == object and arr.ndim == 1:  # Python ints beyond 64 bits
        big = [v for v in arr.tolist() if isinstance(v, int) and not isinstance(v, bool) and not -2**63 <= v < 2**63]
        if big:
            raise ValueError(f"`{name}` must lie in [0, n_node - 1], got {big[0]}")
    if arr.dtype.kind in "uf" and arr.size and arr.ndim == 1 and arr.max() >= 2**63:
        raise ValueError(f"`{name}` must lie in [0, n_node - 1], got {int(arr.max())}")
    return as_index_array(arr, name)


@dataclass(frozen=True, eq=False)
class Graph:
    """A directed graph without self-loops or duplicate edges.

    Parameters
    ----------
    senders : array_like of int, shape (E,)
        Source node ``j`` of each edge.
    receivers : array_like of int, shape (E,)
        Target node ``i`` of each edge.
    n_node : int
        Number of nodes ``M >= 1``.

    Examples
    --------
    >>> g = Graph([0, 1], [1, 0], 2)
    >>> g.in_degree.tolist()
    [1, 1]
    """

    senders: np.ndarray
    receivers: np.ndarray
    n_node: int
    _cache: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self):
        s = _indices(self.senders, "senders")
        r = _indices(self.receivers, "receivers")
        if isinstance(self.n_node, bool) or not isinstance(self.n_node, (int, np.integer)):
            raise TypeError(f"`n_node` must be an int, got {type(self.n_node).__name__}")
        m = int(self.n_node)
        if not 1 <= m <= MAX_NODES:
            raise ValueError(f"`n_node` must lie in [1, {MAX_NODES}], got {m}")
        if s.shape != r.shape:
            raise ValueError(f"`senders` and `receivers` must have the same shape, got {s.shape} and {r.shape}")
        for name, idx in (("senders", s), ("receivers", r)):
            if idx.size and (idx.min() < 0 or idx.max() >= m):
                bad = idx[(idx < 0) | (idx >= m)][0]
                raise ValueError(f"`{name}` must lie in [0, {m - 1}] for n_node={m}, got {bad}")
        loops = np.flatnonzero(s == r)
        if loops.size:
            raise ValueError(f"self-loops are not allowed: edge {loops[0]} links node {s[loops[0]]} to itself")
        key = r * m + s
        uniq, counts = np.unique(key, return_counts=True)
        if np.any(counts > 1):
            dup = uniq[counts > 1][0]
            raise ValueError(f"duplicate edge {dup % m} -> {dup // m}")
        s.setflags(write=False)
        r.setflags(write=False)
        object.__setattr__(self, "senders", s)
        object.__setattr__(self, "receivers", r)
        object.__setattr__(self, "n_node", m)

    @property
    def n_edge(self) -> int:
        """Number of edges ``E``."""
        return int(self.senders.size)

    @property
    def in_degree(self) -> np.ndarray:
        """Incoming edges per node, shape (M,)."""
        return np.bincount(self.receivers, minlength=self.n_node)

    @property
    def max_degree(self) -> int:
        """Largest in-degree ``d`` (0 for a graph without edges)."""
        return int(self.in_degree.max()) if self.n_edge else 0

    def neighbour_table(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Padded table of incoming edges for batched gathers.

        Returns
        -------
        nbr : ndarray of int, shape (M, d)
            ``nbr[i, a]`` is the sender ``j`` of the a-th incoming edge of ``i`` (0 where padded).
        edge : ndarray of int, shape (M, d)
            The edge index ``e`` of that entry (0 where padded).
        mask : ndarray of bool, shape (M, d)
            True where the entry is a real edge.
        """
        if "table" not in self._cache:
            m, d = self.n_node, self.max_degree
            order = np.argsort(self.receivers, kind="stable")
            recv = self.receivers[order]
            slot = np.arange(order.size) - np.searchsorted(recv, recv, side="left")
            nbr = np.zeros((m, d), dtype=np.int64)
            edge = np.zeros((m, d), dtype=np.int64)
            mask = np.zeros((m, d), dtype=bool)
            nbr[recv, slot] = self.senders[order]
            edge[recv, slot] = order
            mask[recv, slot] = True
            for a in (nbr, edge, mask):
                a.setflags(write=False)
            self._cache["table"] = (nbr, edge, mask)
        return self._cache["table"]

    def permuted(self, perm) -> "Graph":
        """The same graph with node ``i`` renamed ``perm[i]``."""
        perm = _indices(perm, "perm")
        if perm.shape != (self.n_node,) or not np.array_equal(np.sort(perm), np.arange(self.n_node)):
            raise ValueError(f"`perm` must be a permutation of range({self.n_node}), got {perm.tolist()}")
        return Graph(perm[self.senders], perm[self.receivers], self.n_node)

    def __repr__(self) -> str:
        return f"Graph(n_node={self.n_node}, n_edge={self.n_edge}, max_degree={self.max_degree})"


def chain(n_node: int) -> Graph:
    """A chain ``0 - 1 - ... - (M-1)`` with every neighbour pair linked both ways.

    Parameters
    ----------
    n_node : int
        Number of nodes ``M``.

    Returns
    -------
    Graph
        ``2 (M - 1)`` edges; edges ``2k`` and ``2k+1`` are ``k -> k+1`` and ``k+1 -> k``.
    """
    if isinstance(n_node, bool) or not isinstance(n_node, (int, np.integer)):
        raise TypeError(f"`n_node` must be an int, got {type(n_node).__name__}")
    if n_node < 1:
        raise ValueError(f"`n_node` must be >= 1, got {n_node}")
    k = np.arange(n_node - 1)
    senders = np.stack([k, k + 1], axis=1).ravel()
    receivers = np.stack([k + 1, k], axis=1).ravel()
    return Graph(senders, receivers, int(n_node))


def grid(nx: int, ny: int, order=None) -> Graph:
    """An ``nx`` x ``ny`` grid: node ``(i, j)`` (column ``i``, row ``j``) linked both ways to its four neighbours
    ``(i +- 1, j)`` and ``(i, j +- 1)``; ``d = 4`` once ``nx, ny >= 3``.

    Parameters
    ----------
    nx, ny : int
        Columns and rows, each ``>= 1``.
    order : array_like of int, shape (nx ny,), optional
        ``order[n]`` is the row-major cell ``j nx + i`` that becomes node ``n`` (default the identity:
        node ``j nx + i``); a permutation of ``range(nx ny)``.

    Returns
    -------
    Graph
        ``2 ((nx - 1) ny + nx (ny - 1))`` edges: every horizontal link, then every vertical one, each as the
        pair ``a -> b``, ``b -> a``.

    Examples
    --------
    >>> g = grid(3, 3)
    >>> g.n_edge, g.max_degree, int(g.in_degree[4])
    (24, 4, 4)
    """
    for name, v in (("nx", nx), ("ny", ny)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
            raise TypeError(f"`{name}` must be an int, got {type(v).__name__}")
        if v < 1:
            raise ValueError(f"`{name}` must be >= 1, got {v}")
    nx, ny = int(nx), int(ny)
    cell = np.arange(nx * ny).reshape(ny, nx)
    a = np.concatenate([cell[:, :-1].ravel(), cell[:-1, :].ravel()])
    b = np.concatenate([cell[:, 1:].ravel(), cell[1:, :].ravel()])
    senders = np.stack([a, b], axis=1).ravel()
    receivers = np.stack([b, a], axis=1).ravel()
    if order is not None:
        order = _indices(order, "order")
        if order.shape != (nx * ny,) or not np.array_equal(np.sort(order), np.arange(nx * ny)):
            raise ValueError(f"`order` must be a permutation of range({nx * ny}), got shape {order.shape}")
        node = np.empty(nx * ny, dtype=np.int64)
        node[order] = np.arange(nx * ny)  # cell -> node
        senders, receivers = node[senders], node[receivers]
    return Graph(senders, receivers, nx * ny)
