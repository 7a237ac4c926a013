"""The four proprioceptive estimators of the paper (§II-B): slip, CoT, GIA margins, elevation.

Each is a small stateful object fed consecutive batches of frames (numpy arrays, no I/O), so a log can
be replayed in any batch size; :mod:`agent.pipeline` wires them to the kinematics and the grid.
"""

from agent.estimators.cot import CotEstimator, CotWindows
from agent.estimators.elevation import Footholds, FootholdTracker, contact_points_world
from agent.estimators.slip import SlipDetector, SlipOutput, predicted_foot_velocity_base
from agent.estimators.stability import SupportTracker, gia_margins, gia_vector

__all__ = [
    "CotEstimator", "CotWindows", "FootholdTracker", "Footholds", "SlipDetector", "SlipOutput",
    "SupportTracker", "contact_points_world", "gia_margins", "gia_vector", "predicted_foot_velocity_base",
]
