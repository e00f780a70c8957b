"""gnnmpc-lite: Graph Neural Model Predictive Control with local condensing, in pure NumPy/SciPy.

Only ``numpy``, ``scipy`` and ``osqp`` are needed to import this package; the simulator (``mujoco``),
the hardware interface (``pyserial``) and plotting (``matplotlib``) are imported where they are used.
"""

from .errors import NonFiniteError
from .condensing.generic import Condenser, condense
from .gnn.model import GNNConfig, GNNDynamics, Normalization
from .gnn.graph import Graph, chain
from .hardware import TrunkRobot
from .io import load_model, save_model
from .gnn.linear import LinearGraphDynamics
from .gnn.mlp import MLP
from .control.controller import Preparation, SQPRTIController
from .control.offset_free import OffsetFree
from .control.options import EXACT, FAST, Fresh, Hooks, RTIOptions, Reuse
from .obstacles.spheres import Obstacle
from .ocp import OCP, tracking_ocp
from .protocols import Controller, DynamicsModel, Plant
from .qp.settings import QPSettings
from .qp.solver import QPSolver
from .qp.status import QPError, QPResult, QPStatus
from .qp.data import CondensedQP
from .control.references import Reference, circle, figure_eight, from_trajectory, rest
from .sim import TrunkParams, quasi_periodic, random_walk
from .terms import CostTerms, NodeConstraint, NodeRows
from .control.tracking import PLAIN_TUNING, TRUNK_OPTIONS, TRUNK_TUNING, TrackingResult, run_tracking, trunk_controller
from .train.fitting import TrainConfig, fit

__version__ = "0.1.0"

# What a user imports; everything else lives in its module (the test references in ``gnnmpc_lite.oracles``, the
# hardware in ``gnnmpc_lite.hardware``, the simulator in ``gnnmpc_lite.sim``, the baselines in
# ``gnnmpc_lite.baselines``).
__all__ = [
    "EXACT", "FAST", "Fresh", "Hooks", "OffsetFree", "Preparation", "RTIOptions", "Reuse", "Condenser", "CondensedQP", "Controller", "CostTerms", "DynamicsModel", "GNNConfig", "GNNDynamics", "Graph",
    "LinearGraphDynamics", "MLP", "NodeConstraint", "NodeRows", "NonFiniteError", "Normalization", "OCP", "Obstacle",
    "Plant", "QPError", "QPResult", "QPSettings", "QPSolver", "QPStatus", "Reference", "SQPRTIController",
    "PLAIN_TUNING", "TRUNK_OPTIONS", "TRUNK_TUNING", "TrackingResult", "TrainConfig", "TrunkParams", "TrunkRobot", "chain", "circle", "condense",
    "figure_eight", "fit", "from_trajectory", "load_model", "quasi_periodic", "random_walk", "rest", "run_tracking",
    "save_model", "tracking_ocp", "trunk_controller",
]
