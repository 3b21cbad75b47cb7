"""cmgphysics: the pure-numpy physics core of cmgsim.

Kinematics of single-gimbal CMG arrays (and of the planar-arm analog), steering
laws, singularity analysis, spacecraft attitude dynamics with the Lyapunov
feedback law, and monolithic reference simulations.  Equation numbers refer to
B. S. Budiman, "Singularity avoidance algorithms for spacecraft attitude control
using single gimbal control moment gyroscopes", Texas A&M, 1991.

Imports only numpy (and scipy where noted); no FMI tooling.
"""
from .kinematics import RotorArray, cmg_array, planar_arm, pyramid, PYRAMID_SKEW_DEG
from .steering import LAWS, LAW_NAMES, SteeringParams, resolve_law, steer

__all__ = ["RotorArray", "cmg_array", "planar_arm", "pyramid", "PYRAMID_SKEW_DEG",
           "LAWS", "LAW_NAMES", "SteeringParams", "resolve_law", "steer"]
