"""Published facts about the Franka Emika Panda, in one place.

Everything that models the arm (the URDF in ``models/panda``, the numpy kinematics of
:mod:`mpic_drake.robot.kinematics`, the controllers' limits) reads its numbers from here, so the
model, the MPC's internal model and the limits can never disagree.

Sources:
  [Franka-DH]   Franka Control Interface documentation, "Robot and interface specifications":
                Denavit-Hartenberg parameters (Craig's modified convention) and the flange offset.
  [Franka-Lim]  Same documentation, "Limits for Panda": joint position, velocity and torque limits.
  [Gaz2019]     C. Gaz, M. Cognetti, A. Oliva, P. Robuffo Giordano, A. De Luca, "Dynamic
                Identification of the Franka Emika Panda Robot With Retrieval of Feasible
                Parameters Using Penalty-Based Optimization", IEEE RA-L 4(4), 2019, Table
                of identified dynamic parameters (masses, centres of mass and inertias in the
                DH link frames, inertias about the centre of mass).
  [Gold2022]    T. Gold, A. Voelz, K. Graichen, "Model predictive interaction control for robotic
                manipulation tasks", IEEE T-RO 39(1), 2022, and the authors' implementation:
                low-level PD gains (docs/architecture.md §4.3).
"""

from __future__ import annotations

import numpy as np

NUM_JOINTS = 7

# [Franka-DH] modified DH rows (a_{i-1}, d_i, alpha_{i-1}) for joints 1..7; theta_i = q_i.
# Transform of link i in link i-1: RotX(alpha) * TransX(a) * RotZ(q_i) * TransZ(d).
DH_A = np.array([0.0, 0.0, 0.0, 0.0825, -0.0825, 0.0, 0.088])
DH_D = np.array([0.333, 0.0, 0.316, 0.0, 0.384, 0.0, 0.0])
DH_ALPHA = np.array([0.0, -np.pi / 2, np.pi / 2, np.pi / 2, -np.pi / 2, np.pi / 2, np.pi / 2])
# [Franka-DH] flange frame (panda_link8): d = 0.107 m along link 7's z, no rotation.
FLANGE_D = 0.107

# [Franka-Lim] joint limits.
Q_MIN = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
Q_MAX = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
V_MAX = np.array([2.1750, 2.1750, 2.1750, 2.1750, 2.6100, 2.6100, 2.6100])
TAU_MAX = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])

# [Gaz2019] identified inertial parameters of links 1..7 in the DH link frames.
LINK_MASS = np.array([4.970684, 0.646926, 3.228604, 3.587895, 1.225946, 1.666555, 0.735522])
LINK_COM = np.array([
    [3.875e-03, 2.081e-03, -4.762e-02],
    [-3.141e-03, -2.872e-02, 3.495e-03],
    [2.7518e-02, 3.9252e-02, -6.6502e-02],
    [-5.317e-02, 1.04419e-01, 2.7454e-02],
    [-1.1953e-02, 4.1065e-02, -3.8437e-02],
    [6.0149e-02, -1.4117e-02, -1.0517e-02],
    [1.0517e-02, -4.252e-03, 6.1597e-02],
])
# Rows: Ixx, Iyy, Izz, Ixy, Ixz, Iyz about the centre of mass, in kg m^2.
LINK_INERTIA = np.array([
    [7.0337e-01, 7.0661e-01, 9.1170e-03, -1.3900e-04, 6.7720e-03, 1.9169e-02],
    [7.9620e-03, 2.8110e-02, 2.5995e-02, -3.9250e-03, 1.0254e-02, 7.0400e-04],
    [3.7242e-02, 3.6155e-02, 1.0830e-02, -4.7610e-03, -1.1396e-02, -1.2805e-02],
    [2.5853e-02, 1.9552e-02, 2.8323e-02, 7.7960e-03, -1.3320e-03, 8.6410e-03],
    [3.5549e-02, 2.9474e-02, 8.6270e-03, -2.1170e-03, -4.0370e-03, 2.2900e-04],
    [1.9640e-03, 4.3540e-03, 5.4330e-03, 1.0900e-04, -1.1580e-03, 3.4100e-04],
    [1.2516e-02, 1.0027e-02, 4.8150e-03, -4.2800e-04, -1.1960e-03, -7.4100e-04],
])

# [Gold2022] low-level PD gains, tau = K_p (q_d - q) + K_d (qdot_d - qdot) + g(q).
KP = np.array([600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0])
KD = np.array([50.0, 50.0, 50.0, 20.0, 20.0, 20.0, 10.0])

# A comfortable configuration in front of the robot (tool pointing down), used as default q0.
Q_HOME = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 1.9, np.pi / 4])


# Default initial configuration: the peg's tip 5 cm above the default board's hole entrance
# (0.6, 0, 0.04) m, the tool pointing straight down with its x axis along the board's x axis
# (RotX(pi) in world). Found by IK on the DH chain from panda_params.Q_HOME (rounded to 1e-4 rad,
# TCP within 0.03 mm); elbow at z = 0.597 m. The shorter connector tools end ~2 cm higher.
Q0_ABOVE_BOARD = [-0.1091, 0.3732, 0.1128, -2.0272, -0.0606, 2.3973, 0.0407]
