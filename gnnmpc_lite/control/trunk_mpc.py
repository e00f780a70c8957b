r"""The trunk's MPC: its weights (:data:`PLAIN_TUNING`, the default :data:`TRUNK_TUNING`), its default options
(:data:`TRUNK_OPTIONS`: Algorithm 1 as written with offset-free tracking), the OCP (:func:`trunk_ocp`, the weights
rescaled to a plant's input range) and the controller (:func:`trunk_controller`).

The OCP is the paper's tracking problem (:func:`~gnnmpc_lite.ocp.tracking_ocp`): position weight ``q_pos`` on the
reference's tracked nodes, terminal factor ``q_terminal``, input weight ``r`` and rate penalty ``rate``. The defaults
were chosen by ``benchmarks/default_tuning.py`` on tuning references that are not the reported cases, with a screen
for noise, delay and the simulated servos' lag (``docs/results/tracking.md``).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..ocp import tracking_ocp
from ..qp import QPSettings, QPSolver
from .controller import SQPRTIController
from .offset_free import OffsetFree
from .options import EXACT, Hooks, RTIOptions

__all__ = ["PLAIN_TUNING", "TRUNK_OFFSET_FREE", "TRUNK_OPTIONS", "TRUNK_TUNING", "TUNING_HALF_RANGE", "trunk_controller",
           "trunk_ocp", "warm_solver"]

#: The trunk's OCP weights with a plain input weight ``r = 1e-3``: the weights under which the models of Table I and
#: Table II are compared (``benchmarks/baselines.py``, ``benchmarks/hardware_table.py``) and from which the local
#: trunk family's member tuning is scaled (:mod:`gnnmpc_lite.control.member`). ``r`` and ``rate`` are per squared
#: fraction of the input range, stated for an input whose half-range is :data:`TUNING_HALF_RANGE` (TrunkSim's 8 mm,
#: so per mm^2 there); :func:`trunk_ocp` rescales them to each plant's input range.
PLAIN_TUNING = dict(horizon=20, q_pos=1e4, q_vel=0.0, q_terminal=1.0, r=1e-3, rate=0.3)
#: The trunk controller's default weights (N = 20 at 100 Hz), used by :func:`trunk_controller`,
#: :func:`~gnnmpc_lite.registry.controller_for` and ``gnnmpc-lite track``: :data:`PLAIN_TUNING` with a small input
#: weight and a heavier terminal weight. The trunk's height barely responds to the inputs at a fixed
#: horizontal position, so only a small ``r`` lets the offset-free estimate (:data:`TRUNK_OFFSET_FREE`) remove the
#: vertical offset (``docs/hardware_table.md``). Chosen by ``benchmarks/default_tuning.py`` on tuning references that are not the
#: reported cases (``docs/results/tracking.md``).
TRUNK_TUNING = dict(PLAIN_TUNING, r=1e-6, q_terminal=30.0)
#: Input half-range (u_max - u_min) / 2 for which the tunings' ``r`` and ``rate`` are stated.
TUNING_HALF_RANGE = 8.0
#: The trunk controller's default disturbance estimate (offset-free tracking), chosen with :data:`TRUNK_TUNING`.
TRUNK_OFFSET_FREE = OffsetFree(gain=0.1)
#: The trunk controller's default options: Algorithm 1 as written (:data:`~gnnmpc_lite.control.options.EXACT`) with
#: offset-free tracking (:data:`TRUNK_OFFSET_FREE`). ``FAST.replace(offset_free=TRUNK_OFFSET_FREE)`` is the fast
#: step with it (the reused nominal carries the current estimate in its offsets).
TRUNK_OPTIONS = EXACT.replace(offset_free=TRUNK_OFFSET_FREE)


def trunk_ocp(plant, reference, **tuning):
    r"""The trunk's tracking OCP (:func:`~gnnmpc_lite.ocp.tracking_ocp`) with :data:`TRUNK_TUNING` (``tuning``
    replaces entries: ``horizon``, ``q_pos``, ``q_vel``, ``q_terminal``, ``r``, ``rate``): position weight ``q_pos``
    (1/m^2) on the reference's tracked nodes, input weight ``r`` and rate penalty ``rate`` (per squared fraction
    of the input range: per mm^2 of input and input change on an input of half-range :data:`TUNING_HALF_RANGE`
    mm, rescaled to the plant's input range ``u_min, u_max (nu,)``).

    Parameters
    ----------
    plant : object
        ``nu``, ``u_min``, ``u_max`` (``(nu,)``).
    reference : Reference
        For the node count and the node weight pattern.
    """
    unknown = set(tuning) - set(TRUNK_TUNING)
    if unknown:
        raise TypeError(f"trunk_controller() got unexpected keyword argument(s): {', '.join(sorted(unknown))}; the "
                        f"tuning keys are {', '.join(TRUNK_TUNING)} (controller options go in `options=`)")
    tune = dict(TRUNK_TUNING, **tuning)
    unit = (TUNING_HALF_RANGE / (0.5 * (np.asarray(plant.u_max, float) - np.asarray(plant.u_min, float)))) ** 2
    ocp = tracking_ocp(tune["horizon"], reference.n_node, plant.nu, weights=reference.weights, q_pos=tune["q_pos"],
                       q_vel=tune["q_vel"], q_terminal=tune["q_terminal"], r=tune["r"], u_min=plant.u_min,
                       u_max=plant.u_max)
    if np.any(unit != 1.0):
        ocp = dataclasses.replace(ocp, R=np.diag(tune["r"] * unit))
    if tune["rate"]:
        ocp = ocp.replace(rate=float(tune["rate"]) * unit * np.ones(plant.nu))
    return ocp


def trunk_controller(model, plant, reference, *, options: RTIOptions = TRUNK_OPTIONS, hooks: Hooks | None = None,
                     solver=None, **tuning) -> SQPRTIController:
    r"""The SQP-RTI controller for the trunk: the OCP of :func:`trunk_ocp` (:data:`TRUNK_TUNING`, ``tuning``
    replaces entries), the controller's ``options`` (default :data:`TRUNK_OPTIONS`: ``EXACT`` with offset-free
    tracking; or ``EXACT``, ``FAST``, any :class:`~gnnmpc_lite.control.options.RTIOptions`) and ``hooks`` (e.g.
    obstacle avoidance, :func:`~gnnmpc_lite.obstacles.avoidance.obstacle_avoidance`).

    The rate penalty is what keeps the loop stable under one step of actuation delay. The default solver is
    :func:`warm_solver`.

    Parameters
    ----------
    model : GNNDynamics
    plant : TrunkSim or TrunkRobot
        For ``u_min``, ``u_max`` (``(nu,)``).
    reference : Reference
        For the node weight pattern.
    """
    ocp = trunk_ocp(plant, reference, **tuning)
    return SQPRTIController(model, ocp, solver=warm_solver(options) if solver is None else solver, options=options,
                            hooks=hooks)


def warm_solver(options: RTIOptions = EXACT) -> QPSolver:
    """The QP solver of the trunk's controllers, on ``options.qp_backend``: warm-started solves converge in ~10-25
    ADMM iterations, so OSQP tests convergence every 10 (``QPSettings(check_termination=10)``)."""
    return QPSolver(QPSettings(check_termination=10), backend=options.qp_backend)
