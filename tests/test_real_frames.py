"""Real PrimeSense frames from the gqcnn project (single objects and clutter on a table).

Ground truth: the object segmentation masks shipped with the frames (``segmask_i.png``, non-zero = object)
and the camera-to-world transform ``primesense.tf``, whose table normal the fitted support plane must match.

``primesense.tf`` is an autolab_core RigidTransform file: from-frame, to-frame, translation, then the three
rows of the rotation R that maps camera (``primesense_overhead``) coordinates to world coordinates. World
+z (the table normal, pointing up towards the camera) in the camera frame is therefore ``R.T @ e_z``, the
*third row* of R, (0.0047, -0.2199, -0.9755): 12.7 deg off the optical axis. The third *column*,
(0.2200, 0.0001, -0.9755), is the optical axis in the world, not the table normal.
"""

from __future__ import annotations

import math
from functools import cache
from pathlib import Path

import cv2
import numpy as np
import pytest

from graspalign import load_camera
from graspalign.pipeline import detect
from graspalign.results import Detection

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real" / "gqcnn-primesense"
ROI = (110, 80, 590, 350)  # the table area, (x0, y0, x1, y1)
# Contacts of round objects lie on the silhouette; the hand-made segmasks trace it to a few pixels.
CONTACT_TOL_PX = 4.0
FRAMES = sorted(p for sub in ("single_object", "clutter") for p in (DATA / sub).glob("depth_*.npy"))
_PARAMS = [pytest.param(p, id=f"{p.parent.name}-{p.stem}") for p in FRAMES] or [
    pytest.param(None, marks=pytest.mark.skip(reason=f"gqcnn-primesense frames not found under {DATA}"))
]


def read_tf(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Rotation ``(3, 3)`` and translation ``(3,)`` of an autolab_core ``.tf`` file (camera -> world)."""
    lines = [ln.split() for ln in path.read_text().splitlines() if ln.strip()]
    t = np.array(lines[2], dtype=float)
    r = np.array(lines[3:6], dtype=float)
    return r, t


def segmask_for(depth_path: Path) -> np.ndarray:
    """Bool ``(H, W)`` object mask belonging to ``depth_i.npy``."""
    i = depth_path.stem.split("_")[1]
    m = cv2.imread(str(depth_path.with_name(f"segmask_{i}.png")), cv2.IMREAD_UNCHANGED)
    assert m is not None, f"segmask for {depth_path} missing"
    return (m if m.ndim == 2 else m[..., 0]) > 0


@cache
def detect_frame(frame: Path) -> Detection:
    """Detection on one frame with the primesense intrinsics and the table ROI (cached across tests)."""
    return detect(np.load(frame), load_camera(DATA / "primesense.intr"), roi=ROI)


@pytest.fixture(scope="module")
def primesense():
    if not DATA.is_dir():
        pytest.skip(f"gqcnn-primesense data not found under {DATA}")
    return load_camera(DATA / "primesense.intr")


@pytest.fixture(scope="module")
def table_normal() -> np.ndarray:
    if not DATA.is_dir():
        pytest.skip(f"gqcnn-primesense data not found under {DATA}")
    r, _ = read_tf(DATA / "primesense.tf")
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-4)  # a rotation, rows as written
    return r[2]


def test_tf_table_normal_is_the_third_row_and_matches_the_stated_tilt(table_normal):
    # The camera sits above the table: the up normal points towards it (negative optical z) ...
    assert table_normal[2] < 0
    # ... 12.7 deg off the optical axis, as the setup describes.
    assert math.degrees(math.acos(-table_normal[2])) == pytest.approx(12.7, abs=0.1)


@pytest.mark.parametrize("frame", _PARAMS)
def test_real_frame_best_grasp_lies_on_the_object(frame, primesense):
    mask = segmask_for(frame)
    det = detect_frame(frame)
    assert det.best is not None, f"no grasp; rejections {sorted({r.reason for r in det.rejections})}"
    g = det.best
    u, v = np.rint(g.pixel).astype(int)
    assert mask[v, u], f"grasp pixel {g.pixel} is off the object mask"
    # Distance (px) of every pixel to the nearest object pixel.
    dist = cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, 5)
    for c in primesense.project(g.contacts):
        cu, cv_ = np.rint(c).astype(int)
        assert 0 <= cu < primesense.width and 0 <= cv_ < primesense.height
        assert dist[cv_, cu] <= CONTACT_TOL_PX, f"contact projects {dist[cv_, cu]:.1f} px off the mask"


@pytest.mark.parametrize("frame", _PARAMS)
def test_real_frame_support_normal_matches_the_table_normal(frame, primesense, table_normal, angle):
    det = detect_frame(frame)
    assert det.support_normal is not None
    assert angle(det.support_normal, table_normal) < 1.0
