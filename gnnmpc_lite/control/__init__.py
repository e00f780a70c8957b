"""The control loop: the SQP-RTI controller, its nominal, offset-free estimate and signals, references and the
closed-loop run."""

from .controller import Preparation, SQPRTIController
from .offset_free import OffsetFree
from .options import EXACT, FAST, Fresh, Hooks, RTIOptions, Reuse
from .references import Reference, circle, figure_eight, from_trajectory, rest
from .summary import TrackingSummary
from .tracking import PLAIN_TUNING, TRUNK_OPTIONS, TRUNK_TUNING, TrackingResult, run_tracking, trunk_controller

__all__ = ["EXACT", "FAST", "Fresh", "Hooks", "OffsetFree", "Preparation", "RTIOptions", "Reference", "Reuse",
           "PLAIN_TUNING", "SQPRTIController", "TRUNK_OPTIONS", "TRUNK_TUNING", "TrackingResult", "TrackingSummary", "circle", "figure_eight",
           "from_trajectory", "rest", "run_tracking", "trunk_controller"]
