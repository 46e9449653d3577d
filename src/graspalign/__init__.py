"""graspalign: model-free parallel-jaw grasp detection from depth images with RANSAC plane-based
end tool realignment (Vogt, Ludwig and Schilp, CIRP ICME 2022, and beyond).

Frames: camera optical frame (x right, y down, z forward), metres. Quick start::

    import graspalign as ga
    img = ga.load_depth("depth.png", depth_scale=0.001)
    cam = ga.load_camera("camera.json")          # Open3D, gqcnn .intr or plain JSON
    det = ga.detect(img.depth, cam, ga.PRESETS["robotiq-2f85"])
    print(det.to_json())
"""

from .camera import Camera, load_camera
from .depth_io import DepthImage, load_depth, load_mask
from .errors import GraspAlignError, InputError
from .gripper import PRESETS, Gripper, load_gripper
from .loop import LoopResult, grasp_loop
from .pipeline import DetectConfig, detect, realign
from .push import Push, PushConfig, plan_push
from .results import Detection, Grasp, Plane, Realignment, Target

__version__ = "0.1.0"

__all__ = [
    "PRESETS",
    "Camera",
    "DepthImage",
    "DetectConfig",
    "Detection",
    "Grasp",
    "GraspAlignError",
    "Gripper",
    "InputError",
    "LoopResult",
    "Plane",
    "Push",
    "PushConfig",
    "Realignment",
    "Target",
    "__version__",
    "detect",
    "grasp_loop",
    "load_camera",
    "load_depth",
    "load_gripper",
    "load_mask",
    "plan_push",
    "realign",
]
