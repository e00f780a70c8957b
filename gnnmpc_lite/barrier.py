r"""The paper's obstacle costs: a relaxed log barrier per node, stage and sphere, and its convex quadratic model.

Barrier. With the clearance :math:`h = \lVert p - o \rVert - r - \text{margin}` (:mod:`gnnmpc_lite.obstacles`),
the relaxed logarithmic barrier (Hauser and Saccon's relaxation) is

.. math::

    \beta(h) = \begin{cases} -\ln h, & h \ge \delta \\
        \tfrac12 \left[\left(\frac{h - 2\delta}{\delta}\right)^2 - 1\right] - \ln \delta, & h < \delta \end{cases}

a log for :math:`h \ge \delta` and its second-order Taylor extension below, so value, slope and curvature
are continuous at :math:`\delta` (:math:`\beta'' = 1/h^2` above, :math:`1/\delta^2` below) and the cost is
finite everywhere, also inside the sphere. A far obstacle should not bend the body, so the term is cut off
smoothly at the activation distance :math:`h_a` (``h_max``): it is shifted by its tangent there,

.. math::

    b(h) = \mu \left[\beta(h) - \beta(h_a) - \beta'(h_a)(h - h_a)\right] \text{ for } h < h_a, \qquad
    b(h) = 0 \text{ for } h \ge h_a ,

which keeps value and slope continuous at :math:`h_a` (:math:`b(h_a) = b'(h_a) = 0`), leaves
:math:`b'' = \mu \beta''` unchanged below it and keeps :math:`b' < 0`, :math:`b'' > 0` for :math:`h < h_a`.
``h_max=None`` is the plain relaxed barrier :math:`\mu \beta(h)`.

Quadratic model (the Gauss-Newton step). At the SQP-RTI nominal :math:`\hat p^i_k` with unit normal
:math:`n = (\hat p - o)/\lVert \hat p - o \rVert`, :math:`dh = n^\top dp + O(\lVert dp\rVert^2)` and

.. math::

    b(h) \approx b(\hat h) + b'(\hat h)\, n^\top dp + \tfrac12 b''(\hat h) (n^\top dp)^2
    = \tfrac12 b''(\hat h) \left(n^\top dp + b'(\hat h)/b''(\hat h)\right)^2 + \text{const};

the curvature of :math:`h` itself, :math:`b'(\hat h) (I - n n^\top)/\lVert \hat p - o \rVert`, is negative
semidefinite (:math:`b' < 0`) and is dropped, which keeps the model convex. The model is a least-squares row
on node ``i``'s own state, the :class:`~gnnmpc_lite.terms.CostTerms` form
:math:`\tfrac12 \lVert L^i_k x^i_k - t^i_k \rVert^2` with

.. math::

    L^i_k = \sqrt{b''}\,[n^\top \;\; 0], \qquad t^i_k = L^i_k \hat x^i_k - b' / \sqrt{b''} .

Why Theorem 1 survives. Each row touches one node: it adds :math:`\Gamma^{i\top}_{u,k} L^{i\top}_k L^i_k
\Gamma^i_{u,k}` to ``H`` exactly where :math:`Q^i_k` does, a rank-one update of node ``i``'s weight plus a linear
term, so the QP keeps its size and the condensing stays node by node, :math:`O(M)`. The model's gradient at the
nominal is exact; the barrier's value is tracked by re-linearizing every step (one RTI iteration).
"""

from __future__ import annotations

import numpy as np

from ._checks import as_float_array
from .obstacles import _as_obstacles, check_nodes, obstacle_centres, stage_times, unit_normals
from .terms import CostTerms

__all__ = ["barrier_terms", "relaxed_log_barrier"]


def relaxed_log_barrier(h, mu: float = 1.0, delta: float = 1e-3, h_max: float | None = None):
    r"""Value, slope and curvature of the (cut-off) relaxed log barrier :math:`b(h)` of the module docstring.

    Parameters
    ----------
    h : array_like, any shape
        Clearances (m), any sign.
    mu : float
        Weight :math:`\mu > 0`.
    delta : float
        Relaxation point :math:`\delta > 0` (m): log above, quadratic below.
    h_max : float, optional
        Activation distance :math:`h_a > \delta` (m): zero beyond. ``None``: no cut-off.

    Returns
    -------
    b, db, d2b : ndarray, shape of ``h``
        :math:`b(h)`, :math:`b'(h)` and :math:`b''(h)` (``d2b`` is 0 beyond ``h_max``, where the term is off).
    """
    return _barrier(np.asarray(h, dtype=float), *_check_parameters(mu, delta, h_max))


def _barrier(h, mu, delta, h_max):
    """Trusted :func:`relaxed_log_barrier`."""
    b, db, d2b = _beta(h, delta)
    if h_max is not None:
        ba, dba, _ = _beta(np.asarray(h_max), delta)
        on = h < h_max
        b = np.where(on, b - ba - dba * (h - h_max), 0.0)
        db = np.where(on, db - dba, 0.0)
        d2b = np.where(on, d2b, 0.0)
    return mu * b, mu * db, mu * d2b


def _beta(h, delta):
    """The uncut relaxed log barrier and its two derivatives."""
    log = h >= delta
    hs = np.where(log, h, delta)  # keeps log() away from h <= 0 in the branch not taken
    z = (h - 2.0 * delta) / delta
    b = np.where(log, -np.log(hs), 0.5 * (z * z - 1.0) - np.log(delta))
    db = np.where(log, -1.0 / hs, z / delta)
    d2b = np.where(log, 1.0 / (hs * hs), 1.0 / (delta * delta))
    return b, db, d2b


def _check_parameters(mu, delta, h_max):
    mu = float(as_float_array(mu, "mu", ()))
    delta = float(as_float_array(delta, "delta", ()))
    if not mu > 0:
        raise ValueError(f"`mu` must be > 0, got {mu}")
    if not delta > 0:
        raise ValueError(f"`delta` must be > 0, got {delta}")
    if h_max is not None:
        h_max = float(as_float_array(h_max, "h_max", ()))
        if not h_max > delta:
            raise ValueError(f"`h_max` must be > delta={delta} (or None), got {h_max}")
    return mu, delta, h_max


def barrier_terms(x_hat, obstacles, *, mu: float = 1.0, delta: float = 1e-3, h_max: float | None = None,
                  margin: float = 0.0, nodes=None, t0: float = 0.0, dt: float = 0.0) -> CostTerms:
    r"""The barrier's convex quadratic model at the nominal, as least-squares node rows (module docstring).

    Adds :math:`\sum_{k=1}^{N} \sum_{i \in \text{nodes}} \sum_o b(h^i_{k,o})` to the OCP in its Gauss-Newton
    model :math:`\tfrac12 \lVert L^i_k x^i_k - t^i_k \rVert^2` (stage 0 is the fixed measurement: its rows are
    zero). Where a term is off (:math:`h \ge h_a`) its row is zero.

    Parameters
    ----------
    x_hat : array_like, shape (N+1, M, nx)
        Nominal node states; positions are ``x_hat[..., :3]``.
    obstacles : Obstacle or sequence of Obstacle
        ``K`` spheres; stage ``k`` sees them at time ``t0 + k dt``.
    mu, delta, h_max : float
        Barrier weight, relaxation point (m) and activation distance (m), see :func:`relaxed_log_barrier`.
    margin : float
        Subtracted from every clearance (m), ``>= 0``.
    nodes : sequence of int, optional
        Nodes with barrier terms (default all ``M``).
    t0, dt : float
        Time of stage 0 and the stage length (s).

    Returns
    -------
    CostTerms
        ``L (N+1, M, K, nx)``, ``t (N+1, M, K)``: row ``o`` of node ``i`` at stage ``k`` is obstacle ``o``'s term.
    """
    x_hat = as_float_array(x_hat, "x_hat")
    if x_hat.ndim != 3 or x_hat.shape[0] < 2 or x_hat.shape[2] < 3:
        raise ValueError(f"`x_hat` must have shape (N+1, M, nx) with N >= 1 and nx >= 3, got {x_hat.shape}")
    obs = _as_obstacles(obstacles)
    mu, delta, h_max = _check_parameters(mu, delta, h_max)
    margin = float(as_float_array(margin, "margin", ()))
    if margin < 0:
        raise ValueError(f"`margin` must be >= 0, got {margin}")
    nodes = check_nodes(nodes, x_hat.shape[1])
    N = x_hat.shape[0] - 1
    o, rad = obstacle_centres(obs, stage_times(N, t0, dt)[1:])
    return _terms(x_hat, nodes, o, rad + margin, mu, delta, h_max)


def _terms(x_hat, nodes, o, rad, mu, delta, h_max) -> CostTerms:
    """Trusted :func:`barrier_terms`: ``o (N, K, 3)`` centres at stages ``1..N``, ``rad (K,)`` inflated radii."""
    N1, M, nx = x_hat.shape
    K = o.shape[1]
    L = np.zeros((N1, M, K, nx))
    t = np.zeros((N1, M, K))
    if K == 0 or nodes.size == 0:
        return CostTerms(L, t)
    p = x_hat[1:, nodes, :3]  # (N, m, 3)
    dist, normal = unit_normals(p, o)  # (N, m, K), (N, m, K, 3)
    _, db, d2b = _barrier(dist - rad, mu, delta, h_max)
    on = d2b > 0
    root = np.sqrt(np.where(on, d2b, 1.0))
    rows = np.where(on[..., None], root[..., None] * normal, 0.0)  # (N, m, K, 3)
    L[1:, nodes, :, :3] = rows
    t[1:, nodes] = np.where(on, np.einsum("smkc,smc->smk", rows, p) - db / root, 0.0)
    return CostTerms(L, t)
