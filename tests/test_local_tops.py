"""The silhouette fallback measures each placement from its own top (``DetectConfig.local_tops``,
``grasp_search._local_drops``).

Ground truth the tests build: a can of 33 mm radius lying tilted 35 deg (its top too steep to approach
along its normal, so its silhouette is searched, measured from its highest point), and ray-cast planes of
known height for the drops themselves.
"""

from __future__ import annotations

import numpy as np
import pytest

from graspalign.config import DetectConfig
from graspalign.grasp_search import LOCAL_TOP_STEP, _local_drops
from graspalign.heaps import HeapConfig
from graspalign.pipeline import detect
from graspalign.synthetic import Box, Cylinder, Scene, render, rot, to_world, top_down_pose
from graspalign.tbeam import BeamCandidate

T = top_down_pose(0.6)
R, L, TILT = 0.033, 0.16, 35.0
ROT = rot("z", 20.0) @ rot("y", 90.0 - TILT)
AXIS = ROT[:, 2]
CENTRE = np.array([0.0, 0.0, L / 2 * np.sin(np.radians(TILT)) + R * np.cos(np.radians(TILT))])  # low end on the table
CAN = Cylinder(R, L, tuple(CENTRE), ROT)
SINGLE = HeapConfig(rescue=False, objects=1)


def _below_surface(p: np.ndarray) -> float:
    """How far (m) the world point ``p`` lies below the can's top surface, vertically over it."""
    t = float(np.dot(p[:2] - CENTRE[:2], AXIS[:2]) / np.dot(AXIS[:2], AXIS[:2]))
    axis_z = CENTRE[2] + t * AXIS[2]
    return axis_z + R / np.cos(np.radians(TILT)) - float(p[2])


def test_every_silhouette_grasp_of_a_tilted_can_closes_below_its_surface(kinect, gripper):
    depth = render(Scene((CAN,)), kinect, T).depth
    on = detect(depth, kinect, gripper, config=DetectConfig(heap=SINGLE, top_k=20))
    off = detect(depth, kinect, gripper, config=DetectConfig(heap=SINGLE, top_k=20, local_tops=False))
    assert on.grasps and off.grasps
    # Measured from its own top, every grasp's fingertips reach at least the minimum depth into the can
    # (and the table stays below them) ...
    for g in on.grasps:
        p = to_world(g.position, T)
        assert _below_surface(p) >= gripper.min_depth - 0.002 and p[2] > 0.0
    # ... where measured from the can's highest point, a pinch at its lower part closes above it.
    assert min(_below_surface(to_world(g.position, T)) for g in off.grasps) < gripper.min_depth - 0.002


def _plane_depth(kinect, height: float) -> np.ndarray:
    """A flat top ``height`` above the table over the whole view (a box far wider than the image)."""
    return render(Scene((Box.on_table((2.0, 2.0, height)),)), kinect, T).depth


def test_the_drop_is_the_height_between_the_plane_and_the_placements_own_top(kinect, gripper):
    z = _plane_depth(kinect, 0.05)
    n = np.array([0.0, 0.0, -1.0])  # the support's normal in the camera frame (towards the camera)
    c = BeamCandidate((320.0, 240.0), (1.0, 0.0), 40.0, 1.0, "edge")
    top_cam = 0.6 - 0.05  # the top's depth from the camera (m)
    for above in (0.0, 0.005, 0.013, 0.0215, 0.035, 0.084):  # 84 mm: beyond the fingers' reach from the plane
        point = np.array([0.0, 0.0, top_cam - above])  # the plane measured from lies ``above`` over the top
        drop = _local_drops(z, kinect, [c], n, point, gripper)[0]
        # The lowest plane of the steps that still lies above the top (near the plane: the plane itself).
        assert drop == pytest.approx(np.floor(above / LOCAL_TOP_STEP + 1e-6) * LOCAL_TOP_STEP, abs=1e-9)
        assert 0.0 <= above - drop < LOCAL_TOP_STEP + 1e-6
    assert _local_drops(z, kinect, [], n, point, gripper).shape == (0,)


def test_a_top_with_grasps_is_unchanged(kinect, gripper):
    """Local tops only act in the silhouette fallback: a box whose top offers grasps gets the same ones."""
    z = render(Scene((Box.on_table((0.06, 0.04, 0.05), yaw_deg=25.0),)), kinect, T).depth
    on, off = detect(z, kinect, gripper), detect(z, kinect, gripper, config=DetectConfig(local_tops=False))
    assert on.grasps and [g.to_json() for g in on.grasps] == [g.to_json() for g in off.grasps]
