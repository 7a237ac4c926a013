"""Onboard state estimation from proprioception alone (numpy, pinocchio and numba; no simulator).

An attitude filter (gyro on SO(3), roll/pitch towards gravity) and a linear Kalman filter of the base
position, velocity and the four contact points fed by the legs' kinematics (rolling spherical feet,
χ²-gated per foot): :class:`StateEstimator`. :func:`leg_odometry` is the plain baseline it is compared
with. See :mod:`agent.state_estimation.estimator` for the choice of filter, and
:mod:`agent.state_estimation.tick` for its compiled form (numba, imported at the first frame).
"""

from agent.state_estimation.config import CHI2_3DOF_99, EstimatorConfig
from agent.state_estimation.estimator import EstimateBatch, EstimationError, SensorBatch, StateEstimator
from agent.state_estimation.odometry import LegOdometry, leg_odometry

__all__ = [
    "CHI2_3DOF_99", "EstimateBatch", "EstimationError", "EstimatorConfig", "LegOdometry", "SensorBatch",
    "StateEstimator",
    "leg_odometry",
]
