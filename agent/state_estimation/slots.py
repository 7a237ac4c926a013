"""Slots of the compiled filter's arrays (:mod:`agent.state_estimation.tick`): its state ``st``, its
configuration ``cf`` and a frame's output ``out``. Here, without numba, so the estimator can read the
outputs without importing the compiler."""

# ---- slots of the state array ``st`` -------------------------------------------------------------
S_Q = 0  # attitude quaternion (x, y, z, w), 4 slots, not sign-normalised
S_BIAS = 4  # gyro bias, 3
S_GPREV = 7  # previous raw gyro sample, 3
S_HAS_GPREV = 10
S_T_ATT = 11  # previous sample's time (attitude)
S_HAS_T_ATT = 12
S_FAVG = 13  # running average of the mission-frame specific force, 3
S_HAS_FAVG = 16
S_CPREV = 17  # previous contact flags, 4 (0/1)
S_TD = 21  # touchdown times, 4 (-inf before any)
S_ANCH = 25  # anchored feet, a 4-bit code
S_HOLD = 26  # hold_until_s, 4
S_T_KF = 30  # previous tick's time (Kalman filter)
S_HAS_T_KF = 31
S_T_SUP = 32  # last supported time
S_HAS_T_SUP = 33
S_NORMAL = 34  # ground normal, 3
S_TICKS = 37  # updates done (the symmetrisation's counter)
N_SLOTS = 38

# ---- slots of the configuration array ``cf`` -------------------------------------------------------
C_TILT_GAIN, C_TILT_GATE, C_BIAS_TAU, C_TILT_AVG, C_STILL_QD, C_BLANK, C_GATE, C_MAX_GAP, C_RV, C_RP = range(10)
C_ROLLING = 10  # 1: rolling feet, 0: point feet
C_SLOPE = 11  # 1: the ground normal from the footholds
C_RADIUS = 12  # the four foot radii
N_CONFIG = 16

# ---- slots of the output array ``out`` -------------------------------------------------------------
O_P, O_Q, O_V, O_W, O_BIAS, O_COV, O_CHI2, O_TRUSTED, O_USED, O_REJECTED = 0, 3, 7, 10, 13, 16, 34, 38, 42, 46
N_OUT = 50

