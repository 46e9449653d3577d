"""graspalign: model-free parallel-jaw grasp detection from depth images with RANSAC plane-based
end tool realignment (Vogt, Ludwig and Schilp, CIRP ICME 2022, and beyond).

Frames: camera optical frame (x right, y down, z forward), metres.
"""

from .camera import Camera, load_camera
from .errors import GraspAlignError, InputError
from .gripper import PRESETS, Gripper, load_gripper
from .results import Detection, Grasp, Plane, Realignment, Target

__version__ = "0.1.0"

__all__ = [
    "PRESETS",
    "Camera",
    "Detection",
    "Grasp",
    "GraspAlignError",
    "Gripper",
    "InputError",
    "Plane",
    "Realignment",
    "Target",
    "__version__",
    "load_camera",
    "load_gripper",
]
