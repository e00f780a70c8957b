r"""Full-body obstacle avoidance in closed loop: the controller hooks, the scenarios and a judged run.

:func:`obstacle_avoidance` turns a list of (moving) :class:`~gnnmpc_lite.obstacles.Obstacle` into the pair
``(constraint_fn, cost_fn)`` of :class:`~gnnmpc_lite.mpc.SQPRTIController`, for one of four methods:

* ``"none"`` — no hooks;
* ``"barrier"`` — the paper's method: a relaxed log barrier per node, stage and sphere in the cost, in its
  convex Gauss-Newton model (:mod:`gnnmpc_lite.barrier`);
* ``"halfspace"`` — hard linearized half-spaces per node, stage and sphere (:mod:`gnnmpc_lite.obstacles`);
* ``"both"`` — the barrier, with the half-spaces at a smaller margin as a safety net.

Both hooks predict every obstacle at stage ``k`` of the OCP solved at controller step ``n`` at time
:math:`t = (n + k)\,\Delta t`; :func:`run_scenario` moves the MuJoCo obstacles along the same paths (mocap,
set every control step) so the prediction is exact, and lets MuJoCo judge (:mod:`gnnmpc_lite.sim.judge`).

Defaults (:data:`TRUNK_AVOIDANCE`, for the trunk's 4 node discs of radius 25 mm, 85 mm apart, tracked with
``q_pos = 1e4`` on the end effector): the clearance ``h`` of a node is measured from its disc centre, so
``margin`` = 30 mm covers the disc radius plus 5 mm (and a sphere up to 20 mm beside a node's height); below
:math:`\delta` = 5 mm the barrier turns quadratic; beyond the activation distance :math:`h_a` = 40 mm it adds
nothing, so a sphere further than ~85 mm from a node centre leaves the trunk alone. :math:`\mu = 2`
balances the end effector's tracking weight: its push :math:`\mu (1/h - 1/h_a)` about equals the tracking
pull :math:`q_p e` of a 40 mm deviation (the sphere-plus-disc clearance) at :math:`h` = 5 mm. Tried on the
paper's scenarios: :math:`\mu` = 0.01 does not keep the sphere off the end effector; 1, 2 and 5 do, with more clearance and more end-effector deviation as
:math:`\mu` grows (notebook 06, section 5, draws the trade-off).
"""

from __future__ import annotations

import numpy as np

from ._checks import as_float_array, reject_unknown
from .barrier import _check_parameters, _terms
from .obstacles import _as_obstacles, check_nodes, obstacle_centres, obstacle_rows, stage_times

__all__ = ["METHODS", "TRUNK_AVOIDANCE", "obstacle_avoidance"]

#: The avoidance methods of :func:`obstacle_avoidance`.
METHODS = ("none", "barrier", "halfspace", "both")

#: Defaults for the trunk (module docstring): barrier weight, relaxation point and activation distance (m),
#: the node margin (m) of the barrier and of the half-spaces alone, and the safety net's margin with ``"both"``.
TRUNK_AVOIDANCE = dict(mu=2.0, delta=5e-3, h_max=4e-2, margin=3e-2, hard_margin=2.5e-2)


def obstacle_avoidance(obstacles, dt: float, method: str = "barrier", *, nodes=None, **params):
    r"""The controller hooks ``(constraint_fn, cost_fn)`` of an avoidance ``method`` (module docstring).

    Parameters
    ----------
    obstacles : Obstacle or sequence of Obstacle
        ``K`` spheres with their predicted paths (time ``t`` = controller step times ``dt``).
    dt : float
        The controller's period (s).
    method : {"none", "barrier", "halfspace", "both"}
    nodes : sequence of int, optional
        Nodes that avoid (default all).
    **params
        Override :data:`TRUNK_AVOIDANCE`: ``mu``, ``delta``, ``h_max`` (``None``: no cut-off), ``margin`` (m,
        both the barrier's and the half-spaces' with ``"halfspace"``), ``hard_margin`` (m, the half-spaces'
        with ``"both"``).

    Returns
    -------
    constraint_fn, cost_fn : callable or None
        ``fn(x_hat (N+1, M, nx), step)`` returning :class:`~gnnmpc_lite.terms.NodeRows` and
        :class:`~gnnmpc_lite.terms.CostTerms`; ``None`` where the method has none.
    """
    if method not in METHODS:
        raise ValueError(f"`method` must be one of {METHODS}, got {method!r}")
    reject_unknown({k: v for k, v in params.items() if k not in TRUNK_AVOIDANCE}, "obstacle_avoidance()")
    p = dict(TRUNK_AVOIDANCE, **params)
    obs = _as_obstacles(obstacles)
    dt = float(as_float_array(dt, "dt", ()))
    if not dt > 0:
        raise ValueError(f"`dt` must be > 0, got {dt}")
    mu, delta, h_max = _check_parameters(p["mu"], p["delta"], p["h_max"])
    margins = {}
    for name in ("margin", "hard_margin"):
        margins[name] = float(as_float_array(p[name], name, ()))
        if margins[name] < 0:
            raise ValueError(f"`{name}` must be >= 0, got {margins[name]}")
    chosen = None if nodes is None else list(nodes)
    constraint_fn = cost_fn = None
    if method in ("halfspace", "both") and obs:
        hard = margins["margin"] if method == "halfspace" else margins["hard_margin"]

        def constraint_fn(x_hat, step):
            return obstacle_rows(x_hat, obs, hard, chosen, t0=step * dt, dt=dt)

    if method in ("barrier", "both") and obs:
        rad = np.array([ob.radius for ob in obs]) + margins["margin"]
        cache = {}

        def cost_fn(x_hat, step):
            N, M = x_hat.shape[0] - 1, x_hat.shape[1]
            if M not in cache:
                cache[M] = check_nodes(chosen, M)
            o, _ = obstacle_centres(obs, stage_times(N, step * dt, dt)[1:])
            return _terms(x_hat, cache[M], o, rad, mu, delta, h_max)

    return constraint_fn, cost_fn
