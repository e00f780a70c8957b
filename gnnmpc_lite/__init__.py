"""gnnmpc-lite: Graph Neural Model Predictive Control with local condensing, in pure NumPy/SciPy.

Only ``numpy``, ``scipy`` and ``osqp`` are needed to import this package; the simulator (``mujoco``),
the hardware interface (``pyserial``) and plotting (``matplotlib``) are imported where they are used.
"""

from ._checks import NonFiniteError
from .condensing import Condenser, condense
from .linear import expand
from .qpdata import CondensedQP, CondenseStats, CPattern
from .gnn import GNNConfig, GNNDynamics, Normalization
from .graph import Graph, chain
from .hardware import DynamixelBus, SimInputPlant, TrunkRobot, hil_trunk, open_bus
from .io import load_model, save_model
from .linear import LinearGraphDynamics
from .mlp import MLP
from .mpc import TIMING_KEYS, SQPRTIController, low_pass, ocp_at
from .obstacles import Obstacle, obstacle_constraints, obstacle_distances
from .ocp import OCP, rate_penalty_hessian, tracking_ocp
from .oracles import SparseQP, dense_condense, sparse_qp
from .qp import QPError, QPResult, QPSettings, QPSolver, QPStatus
from .references import Reference, circle, figure_eight, from_trajectory, rest
from .sim import TrunkParams, quasi_periodic, random_walk
from .tracking import TRUNK_TUNING, TrackingResult, run_tracking, trunk_controller
from .terms import CostTerms, NodeConstraint, NodeRows
from .train import History, TrainConfig, fit

__version__ = "0.1.0"

__all__ = [
    "CPattern",
    "CondenseStats",
    "CondensedQP",
    "Condenser",
    "CostTerms",
    "DynamixelBus",
    "GNNConfig",
    "GNNDynamics",
    "Graph",
    "History",
    "LinearGraphDynamics",
    "MLP",
    "NodeConstraint",
    "NodeRows",
    "NonFiniteError",
    "Normalization",
    "OCP",
    "Obstacle",
    "QPError",
    "QPResult",
    "QPSettings",
    "QPSolver",
    "QPStatus",
    "Reference",
    "SQPRTIController",
    "SimInputPlant",
    "SparseQP",
    "TIMING_KEYS",
    "TRUNK_TUNING",
    "TrackingResult",
    "TrainConfig",
    "TrunkParams",
    "TrunkRobot",
    "chain",
    "circle",
    "condense",
    "dense_condense",
    "expand",
    "figure_eight",
    "fit",
    "from_trajectory",
    "hil_trunk",
    "load_model",
    "low_pass",
    "obstacle_constraints",
    "obstacle_distances",
    "ocp_at",
    "open_bus",
    "quasi_periodic",
    "random_walk",
    "rate_penalty_hessian",
    "rest",
    "run_tracking",
    "save_model",
    "sparse_qp",
    "tracking_ocp",
    "trunk_controller",
]
