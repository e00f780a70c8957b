r"""Monomial dictionaries with exact Jacobians, and ridge least squares: the shared kernel of Koopman and SSM.

A dictionary is an exponent matrix :math:`E \in \mathbb N^{K \times n}`; feature ``k`` of ``s`` is
:math:`\phi_k(s) = \prod_j s_j^{E_{kj}}` and its Jacobian entry
:math:`\partial \phi_k / \partial s_j = E_{kj}\, s_j^{E_{kj}-1} \prod_{l \ne j} s_l^{E_{kl}}`.
"""

from __future__ import annotations

import itertools

import numpy as np

__all__ = ["monomials", "poly_features", "poly_jacobian", "ridge_solve"]


def monomials(n: int, degree: int, min_degree: int = 1) -> np.ndarray:
    """Exponents of every monomial of ``n`` variables with total degree in ``[min_degree, degree]``.

    Ordered by degree, then lexicographically (degree 1 is the identity, in variable order).

    Returns
    -------
    ndarray of int, shape (K, n)
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"`n` must be a positive int, got {n!r}")
    if isinstance(degree, bool) or not isinstance(degree, (int, np.integer)) or degree < min_degree:
        raise ValueError(f"`degree` must be an int >= {min_degree}, got {degree!r}")
    rows = []
    for d in range(int(min_degree), int(degree) + 1):
        for combo in itertools.combinations_with_replacement(range(n), d):
            e = np.zeros(n, dtype=np.int64)
            for j in combo:
                e[j] += 1
            rows.append(e)
    return np.array(rows, dtype=np.int64).reshape(-1, n)


def poly_features(s: np.ndarray, exponents: np.ndarray) -> np.ndarray:
    r"""Features :math:`\phi(s)`, ``s (..., n)`` -> ``(..., K)`` (trusted inputs)."""
    out = np.ones(s.shape[:-1] + (exponents.shape[0],))
    for j in range(exponents.shape[1]):
        e = exponents[:, j]
        if np.any(e):
            out *= s[..., j:j + 1] ** e
    return out


def poly_jacobian(s: np.ndarray, exponents: np.ndarray) -> np.ndarray:
    r"""Jacobian :math:`\partial \phi / \partial s`, ``s (..., n)`` -> ``(..., K, n)`` (module docstring)."""
    K, n = exponents.shape
    pows = [s[..., j:j + 1] ** exponents[:, j] for j in range(n)]  # each (..., K)
    jac = np.zeros(s.shape[:-1] + (K, n))
    for j in range(n):
        e = exponents[:, j]
        if not np.any(e):
            continue
        col = e * s[..., j:j + 1] ** np.maximum(e - 1, 0)
        for l in range(n):
            if l != j:
                col = col * pows[l]
        jac[..., j] = col
    return jac


def ridge_solve(X: np.ndarray, Y: np.ndarray, ridge: float, penalize=None) -> np.ndarray:
    r"""Ridge regression :math:`\min_W \lVert X W - Y \rVert_F^2 + \lambda S \lVert P W \rVert_F^2`.

    ``X (S, p)``, ``Y (S, q)`` -> ``W (p, q)``. ``penalize (p,)`` masks the penalised rows (default all); the
    penalty is scaled by the number of samples ``S`` so that ``ridge`` does not depend on the data size.
    ``ridge = 0`` is plain least squares (``lstsq``, exact on consistent data).
    """
    if ridge == 0:
        return np.linalg.lstsq(X, Y, rcond=None)[0]
    G = X.T @ X
    p = np.ones(X.shape[1]) if penalize is None else np.asarray(penalize, dtype=float)
    G[np.diag_indices_from(G)] += ridge * X.shape[0] * p
    return np.linalg.solve(G, X.T @ Y)
