"""MuJoCo SpiRob: spiral geometry, model builder, objects, Env, grasp metrics, batched rollouts, cable friction.

Frames and units: SI throughout; the table is the plane y = 0 (+y up), the arm's base is at the
origin pointing along +z and bends in the x–z plane; a target is o = (x, z). Tendon 0 (left,
``tL``) runs on the −x side, tendon 1 (right, ``tR``) on the +x side; pulling one curls the arm
toward its side.
"""

from sim.config import SHAPES, ObjectSpec, Obstacle, SimConfig
from sim.controls import ForceFn, force_controls
from sim.env import Env, Observation, Trajectory
from sim.errors import SimError
from sim.geometry import SpiralParams, unit_geometry
from sim.metrics import GraspResult
from sim.rollout import BatchRunner, Trial, make_trial
from sim.schedule import DEFAULT_TARGET, RampSchedule, scripted_grasp
from sim.workspace import Workspace

__all__ = [
    "DEFAULT_TARGET",
    "SHAPES",
    "BatchRunner",
    "Env",
    "ForceFn",
    "GraspResult",
    "ObjectSpec",
    "Observation",
    "Obstacle",
    "RampSchedule",
    "SimConfig",
    "SimError",
    "SpiralParams",
    "Trajectory",
    "Trial",
    "Workspace",
    "force_controls",
    "make_trial",
    "scripted_grasp",
    "unit_geometry",
]
