"""Result types of detection and realignment, and their JSON schema ``graspalign/detection-v1``.

All geometry is in the camera optical frame of the input image (x right, y down, z forward), metres.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["SCHEMA", "Detection", "Grasp", "Plane", "Realignment", "Rejection", "Target"]

SCHEMA = "graspalign/detection-v1"


def _vec(a: np.ndarray | None, nd: int = 6) -> Any:
    if a is None:
        return None
    return np.round(np.asarray(a, dtype=np.float64), nd).tolist()


@dataclass(frozen=True)
class Target:
    """The selected nearest object.

    Attributes:
        pixel: ``(u, v)`` of the z_min seed pixel.
        point: the seed's 3-D point (m).
        surface_pixels: number of pixels in the target's top surface.
        height: the seed's height above the support plane (m), NaN when no plane was found.
    """

    pixel: tuple[int, int]
    point: np.ndarray
    surface_pixels: int
    height: float = float("nan")

    def to_json(self) -> dict[str, Any]:
        return {
            "pixel": [int(self.pixel[0]), int(self.pixel[1])],
            "point": _vec(self.point),
            "surface_pixels": int(self.surface_pixels),
            "height": None if not np.isfinite(self.height) else round(float(self.height), 6),
        }


@dataclass(frozen=True)
class Grasp:
    """One parallel-jaw grasp.

    Attributes:
        position: midway between the fingertips at the grasp depth (m).
        rotation: 3x3, columns (closing axis, jaw axis, approach axis), right-handed; approach points
            from the gripper into the scene.
        width: object width between the two contacts (m).
        opening: jaw opening to approach with (m), ``<= gripper.max_opening``.
        depth: how far the fingertips reach below the top surface (m).
        score: ranking score in [0, 1], higher is better (the weighted terms of ``collision.score_weights``).
        pixel: ``(u, v)`` image position of the grasp centre.
        contacts: ``(2, 3)`` the two contact points on the object's sides at the grasp depth (m).
    """

    position: np.ndarray
    rotation: np.ndarray
    width: float
    opening: float
    depth: float
    score: float
    pixel: tuple[float, float]
    contacts: np.ndarray

    @property
    def closing_axis(self) -> np.ndarray:
        return self.rotation[:, 0]

    @property
    def approach(self) -> np.ndarray:
        return self.rotation[:, 2]

    def pose(self) -> np.ndarray:
        """4x4 homogeneous transform of the grasp frame in the camera frame."""
        t = np.eye(4)
        t[:3, :3] = self.rotation
        t[:3, 3] = self.position
        return t

    def to_json(self) -> dict[str, Any]:
        return {
            "position": _vec(self.position),
            "rotation": _vec(self.rotation),
            "width": round(self.width, 6),
            "opening": round(self.opening, 6),
            "depth": round(self.depth, 6),
            "score": round(self.score, 6),
            "pixel": [round(float(x), 2) for x in self.pixel],
            "contacts": _vec(self.contacts),
        }


@dataclass(frozen=True)
class Rejection:
    """A T-beam placement that was considered and rejected, for overlays and diagnosis.

    Attributes:
        pixel: ``(u, v)`` of the placement centre.
        angle: closing direction in the image (radians, atan2(dv, du)).
        reason: one of ``"too_wide"``, ``"no_antipodal"``, ``"collision"``, ``"too_shallow"``, ``"too_tilted"``,
            ``"sloped"``.
    """

    pixel: tuple[float, float]
    angle: float
    reason: str


@dataclass(frozen=True)
class Plane:
    """A plane in the camera frame.

    Attributes:
        normal: unit normal pointing towards the camera (``normal @ point < 0``).
        point: a point on the plane (m), the inlier centroid.
        inliers: number of supporting points.
        rms: RMS point-to-plane distance of the inliers (m).
    """

    normal: np.ndarray
    point: np.ndarray
    inliers: int
    rms: float = 0.0

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distances (m) of ``(N, 3)`` points, positive on the camera's side."""
        return (np.asarray(points) - self.point) @ self.normal


@dataclass(frozen=True)
class Realignment:
    """Where to move the camera to look straight at a neighbouring surface (paper 3.2).

    Attributes:
        plane: the chosen plane.
        camera_pose: 4x4 pose of the new camera in the current camera frame; its optical axis (third
            rotation column) is ``-plane.normal``, looking at ``plane.point`` from the standoff distance.
        tilt_deg: angle between the old and the new optical axes (degrees).
        candidates: every accepted candidate plane, best first (``candidates[0] is plane``).
        slab_first: the plane is the raised side face of a slab leaning on the objects that offer the
            detection's grasps (``DetectConfig.slab_first``): the view it gives is worth taking before those
            grasps, as lifting them would drop the slab flat, wider than the gripper every way. Serialised
            only when set.
        raised_edge: the plane is not fitted but constructed: the side face below the most raised edge of a
            slab too wide every way whose side faces are out of sight (:func:`graspalign.realign.raised_edge`;
            ``plane.inliers == 0``). Serialised only when set.
    """

    plane: Plane
    camera_pose: np.ndarray
    tilt_deg: float
    candidates: tuple[Plane, ...] = ()
    slab_first: bool = False
    raised_edge: bool = False

    def to_json(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            "normal": _vec(self.plane.normal),
            "point": _vec(self.plane.point),
            "inliers": int(self.plane.inliers),
            "camera_pose": _vec(self.camera_pose),
            "tilt_deg": round(float(self.tilt_deg), 4),
        }
        if self.slab_first:
            d["slab_first"] = True
        if self.raised_edge:
            d["raised_edge"] = True
        return d


@dataclass(frozen=True)
class Detection:
    """Everything ``detect`` found in one depth image.

    Attributes:
        width, height: image size in pixels.
        target: the selected object or ``None`` when nothing stands above the support plane.
        grasps: accepted grasps, best first (possibly empty): by score, pinches after every deeper grasp
            (:func:`graspalign.grasp_search.rank_grasps`).
        realignment: filled by ``detect`` when there is no grasp (``None`` if no valid plane), and beside the
            grasps when the realignment is worth taking first (``Realignment.slab_first``).
        rejections: rejected T-beam placements (not serialised).
        contour: ``(N, 2)`` float pixel polygon of the target surface (not serialised), or ``None``.
        support_normal: unit normal of the fitted support plane in the camera frame, or ``None``.
        timing_ms: wall time per stage in milliseconds.
        workspace: what the workspace was, JSON-ready: ``{"source": "roi"|"mask"|"auto", ...}`` (``None``:
            the whole image).
        workspace_mask: bool ``(H, W)`` allowed pixels of an automatic workspace (not serialised), or ``None``.
    """

    width: int
    height: int
    target: Target | None
    grasps: tuple[Grasp, ...]
    realignment: Realignment | None = None
    rejections: tuple[Rejection, ...] = ()
    contour: np.ndarray | None = None
    surface_mask: np.ndarray | None = field(default=None, repr=False)
    support_normal: np.ndarray | None = None
    timing_ms: dict[str, float] = field(default_factory=dict)
    workspace: dict[str, Any] | None = None
    workspace_mask: np.ndarray | None = field(default=None, repr=False)

    @property
    def best(self) -> Grasp | None:
        return self.grasps[0] if self.grasps else None

    def to_dict(self, source: str | None = None) -> dict[str, Any]:
        d: dict[str, Any] = {"schema": SCHEMA}
        if source is not None:
            d["source"] = source
        d["image"] = {"width": self.width, "height": self.height}
        d["target"] = self.target.to_json() if self.target else None
        d["grasps"] = [g.to_json() for g in self.grasps]
        d["realignment"] = self.realignment.to_json() if self.realignment else None
        if self.workspace is not None:
            d["workspace"] = self.workspace
        d["timing_ms"] = {k: round(v, 3) for k, v in self.timing_ms.items()}
        return d

    def to_json(self, source: str | None = None, indent: int | None = 2) -> str:
        return json.dumps(self.to_dict(source), indent=indent)
