r"""The controller and the reference for any member of the local trunk family (:mod:`gnnmpc_lite.sim.local_family`).

A member's end effector reaches about a millimetre (the elastic foundation holds the discs), not the 4-node
trunk's centimetres, so the trunk's tuning and its 40 mm circle do not fit it. Everything here is scaled to the
reference's size :math:`R`, which is itself a fraction of the member's reach
(:func:`~gnnmpc_lite.sim.workspace.member_reach`): :math:`R` = :data:`RADIUS_FRACTION` x reach.

The OCP is :data:`~gnnmpc_lite.control.tracking.PLAIN_TUNING`'s (:func:`~gnnmpc_lite.control.tracking.trunk_ocp`)
with three changes:

.. math::

    q_\mathrm{pos} = q_\mathrm{pos}^\mathrm{trunk} (20\,\mathrm{mm} / R)^2, \qquad
    Q^i_{vv} \mathrel{+}= \frac{q_{v}}{M} I_3 \;\; (i = 0, \dots, M-1), \qquad
    \lvert p^{M-1} - p^{M-1}_\mathrm{rest} \rvert \le (1.75 R, 1.75 R, 2.5 R),

the position weight scaled so a given fraction of the path costs what it costs on the trunk, every node's velocity
lightly weighted (:data:`Q_VEL_TOTAL` over all nodes), and a box on the end effector around its rest position (the
paper's state constraint). The path lies on the member's reachable surface: the slanted end pieces lift the tip
quadratically in its sideways offset :math:`d`, by :math:`k d^2` with :math:`k = \mathrm{rise}(R) / R^2`
(:func:`member_lift`, :func:`~gnnmpc_lite.sim.workspace.member_rise`). This is the problem of
``benchmarks/scalability.py`` and ``benchmarks/rti.py``, and of ``gnnmpc-lite track --plant`` on a member.
"""

from __future__ import annotations

import numpy as np

from ..ocp import NodeConstraint
from .controller import SQPRTIController
from .options import EXACT, Hooks, RTIOptions
from .tracking import make_reference
from .trunk_mpc import PLAIN_TUNING, trunk_ocp, warm_solver

__all__ = ["BOX_HALF", "Q_VEL_TOTAL", "RADIUS_FRACTION", "member_controller", "member_lift", "member_radius",
           "member_reference", "reference_size"]

#: The reference's size (a circle's radius, an eight's half-width, a step's length) as a fraction of the reach.
RADIUS_FRACTION = 0.4
#: Sum over the nodes of the velocity weight (1/(m/s)^2): each node's velocity weighs ``Q_VEL_TOTAL / M``.
Q_VEL_TOTAL = 10.0
#: Half-widths of the end-effector box around its rest position, in units of the reference's size (x, y, z).
BOX_HALF = (1.75, 1.75, 2.5)


def _params(plant):
    return getattr(plant, "family_params", None)


def member_radius(n_node: int, fraction: float = RADIUS_FRACTION, params=None) -> float:
    """The reference's size (m) on the ``n_node``-disc member: ``fraction`` of
    :func:`~gnnmpc_lite.sim.workspace.member_reach` (``params``: the member's ``LocalTrunkParams``)."""
    from ..sim.workspace import member_reach

    if not (np.isfinite(fraction) and 0 < fraction <= 1):
        raise ValueError(f"the radius fraction of the reach must be in (0, 1], got {fraction}")
    return fraction * member_reach(n_node, params)


def member_lift(n_node: int, radius: float, params=None) -> float:
    """``k`` (1/m) of the member's reachable surface near its rest tip, ``z = k d^2``: the measured rise at the
    offset ``radius`` (:func:`~gnnmpc_lite.sim.workspace.member_rise`) over ``radius^2``."""
    from ..sim.workspace import member_rise

    if not (np.isfinite(radius) and radius > 0):
        raise ValueError(f"`radius` must be a finite number of metres > 0, got {radius}")
    return max(member_rise(n_node, radius, params), 0.0) / radius ** 2


def member_reference(shape: str, plant, radius: float, period: float, seconds: float):
    """The ``shape`` (``"circle"``, ``"figure8"`` or ``"step"``,
    :func:`~gnnmpc_lite.control.tracking.make_reference`) of size ``radius`` (m) around the member's rest tip, on
    its reachable surface (:func:`member_lift`)."""
    lift = member_lift(plant.n_node, radius, _params(plant))
    return make_reference(shape, 1e3 * radius, period, seconds, plant.rest_state(), plant.dt, arc=False,
                          base=getattr(plant, "base_position", None),
                          orientation=getattr(plant, "base_orientation", None), lift=lift)


def reference_size(reference, rest_pose) -> float:
    """The largest sideways offset (m) of the reference's end effector from its rest position (normal to the
    axis from the origin to the rest tip): a circle's radius, an eight's half-width, a step's length.

    Parameters
    ----------
    reference : Reference
    rest_pose : array_like, shape (M, 6)
    """
    tip = np.asarray(rest_pose, float)[-1, :3]
    axis = tip / max(float(np.linalg.norm(tip)), 1e-12)
    o = reference.x[:, -1, :3] - tip
    side = o - np.outer(o @ axis, axis)
    return float(np.max(np.linalg.norm(side, axis=1)))


def member_controller(model, plant, reference, options: RTIOptions = EXACT, radius: float | None = None, *,
                      q_vel_total: float = Q_VEL_TOTAL, hooks: Hooks | None = None, solver=None,
                      **tuning) -> SQPRTIController:
    r"""The SQP-RTI controller on a member (module docstring) with ``options``.

    Parameters
    ----------
    model : GNNDynamics
        On the member's graph (:func:`~gnnmpc_lite.registry.on_plant`).
    plant : MujocoPlant
        The member: ``u_min``, ``u_max`` (6,), ``rest_state()`` (M, 6).
    reference : Reference
    options : RTIOptions
    radius : float, optional
        The reference's size :math:`R` (m); default :func:`reference_size` of ``reference``.
    q_vel_total : float
        :data:`Q_VEL_TOTAL`.
    hooks : Hooks, optional
    solver : QPSolver, optional
        Default :func:`~gnnmpc_lite.control.tracking.warm_solver`.
    **tuning
        :data:`~gnnmpc_lite.control.tracking.PLAIN_TUNING` entries to replace (``q_pos`` replaces the scaled one).
    """
    rest = plant.rest_state()
    R = reference_size(reference, rest) if radius is None else float(radius)
    if not (np.isfinite(R) and R > 0):
        raise ValueError(f"the reference's size must be a finite number of metres > 0, got {R} (a reference that "
                         "never leaves the rest tip needs `radius=`)")
    tuning = {**PLAIN_TUNING, "q_pos": PLAIN_TUNING["q_pos"] * (0.02 / R) ** 2, **tuning}
    ocp = trunk_ocp(plant, reference, **tuning)
    M = ocp.n_node
    Q = np.array(ocp.Q)
    Q[:, :, 3:, 3:] += (q_vel_total / M) * np.eye(3)
    ee = rest[-1, :3]
    half = np.array(BOX_HALF) * R
    box = NodeConstraint(M - 1, np.hstack([np.vstack([np.eye(3), -np.eye(3)]), np.zeros((6, 3))]),
                         np.concatenate([ee + half, -(ee - half)]))
    ocp = ocp.replace(Q=Q, state_constraints=(box,))
    return SQPRTIController(model, ocp, solver=warm_solver(options) if solver is None else solver, options=options,
                            hooks=hooks)
