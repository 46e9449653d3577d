"""Real frames without an ROI or mask: the automatic workspace and heaps on the shared gqcnn frames.

PrimeSense (640x480): single objects and clutter on a tilted table, the robot's own parts at the image
bottom 140 mm above it. PhoXi (516x386): two heaps in a bin whose walls run along the image border.
Ground truth: the hand-made segmasks shipped with the frames, split into objects where the depth jumps by
more than 1 cm between neighbouring pixels (touching objects of a heap; parts under 40 pixels dropped),
built from the depth and the segmask alone (``benchmarks/_common.segmask_objects``).
"""

from __future__ import annotations

import json
import sys
from functools import cache
from pathlib import Path

import cv2
import numpy as np
import pytest

from graspalign import load_camera
from graspalign.config import DetectConfig
from graspalign.gripper import Gripper
from graspalign.heaps import HeapConfig
from graspalign.pipeline import detect
from graspalign.results import Detection

# The benchmark scripts' helpers are top-level modules of benchmarks/ (as in tests/test_benchmarks.py).
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from _common import segmask_objects  # the ground truth bench_workspace.py reports, too

REAL = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real"
PRIME, PHOXI = REAL / "gqcnn-primesense", REAL / "gqcnn-phoxi"
FRAMES = sorted(p for sub in ("single_object", "clutter") for p in (PRIME / sub).glob("depth_*.npy"))
FRAMES += sorted(PHOXI.glob("depth_*.npy"))
PARAMS = [pytest.param(p, id=f"{p.parent.name}-{p.stem}") for p in FRAMES] or [
    pytest.param(None, marks=pytest.mark.skip(reason=f"gqcnn real frames not found under {REAL}"))
]
HEAPS = [p for p in PARAMS if p.values[0] is not None and p.values[0].parent.name in ("clutter", "gqcnn-phoxi")]


def _intrinsics(frame: Path) -> Path:
    return PHOXI / "phoxi.intr" if frame.parent == PHOXI else PRIME / "primesense.intr"


def _depth(frame: Path) -> np.ndarray:
    d = np.load(frame).astype(np.float32)
    return d[..., 0] if d.ndim == 3 else d


def segmask(frame: Path) -> np.ndarray:
    i = frame.stem.split("_")[1]
    m = cv2.imread(str(frame.with_name(f"segmask_{i}.png")), cv2.IMREAD_UNCHANGED)
    assert m is not None
    return (m if m.ndim == 2 else m[..., 0]) > 0


def objects(frame: Path) -> np.ndarray:
    """Int ``(H, W)`` object labels (0: none): the segmask cut where neighbouring depths differ by > 1 cm."""
    return segmask_objects(_depth(frame), segmask(frame))


OBJECTS3 = DetectConfig(heap=HeapConfig(objects=3))  # alternatives from up to three objects


@cache
def detect_frame(frame: Path, config: DetectConfig | None = None) -> Detection:
    return detect(_depth(frame), load_camera(_intrinsics(frame)), config=config)


def _object_at(labels: np.ndarray, px: tuple[float, float]) -> int:
    u, v = round(px[0]), round(px[1])
    win = labels[max(0, v - 4) : v + 5, max(0, u - 4) : u + 5]  # within 4 px, as the dilated segmask
    vals = win[win > 0]
    return int(np.bincount(vals).argmax()) if vals.size else 0


def _extent_px(mask: np.ndarray, p: np.ndarray, d: np.ndarray, reach: float) -> float:
    """Extent (pixels) of ``mask`` along the line through pixel ``p`` in direction ``d``, within ``reach``
    pixels of ``p`` on either side: from its first to its last pixel on that stretch (0: none)."""
    d = d / np.linalg.norm(d)
    s = np.arange(-reach, reach + 0.25, 0.5)
    q = np.rint(p[None, :] + s[:, None] * d[None, :]).astype(int)
    ok = (q[:, 0] >= 0) & (q[:, 0] < mask.shape[1]) & (q[:, 1] >= 0) & (q[:, 1] < mask.shape[0])
    hit = np.zeros(len(s), bool)
    hit[ok] = mask[q[ok, 1], q[ok, 0]]
    return float(s[hit].max() - s[hit].min()) if hit.any() else 0.0


@pytest.mark.parametrize("frame", PARAMS)
def test_no_roi_best_grasp_lies_on_the_segmask_within_the_gripper(frame):
    det = detect_frame(frame)
    assert det.workspace is not None and det.workspace["source"] == "auto"
    g = det.best
    assert g is not None, "no grasp"
    sm = cv2.dilate(segmask(frame).view(np.uint8), np.ones((9, 9), np.uint8)).view(bool)  # 4 px
    u, v = round(g.pixel[0]), round(g.pixel[1])
    assert sm[v, u], f"best grasp at {(u, v)} is off the segmask"
    assert g.opening <= Gripper().max_opening + 1e-9


def _object_check(frame: Path) -> tuple[float, float] | None:
    """``(width, extent)`` (m) of the best grasp and of its object along the closing axis through the grasp
    centre, or ``None`` when no object segment lies within 4 px of the grasp centre."""
    det = detect_frame(frame)
    cam = load_camera(_intrinsics(frame))
    g = det.best
    labels = objects(frame)
    k = _object_at(labels, g.pixel)
    if k == 0:
        return None
    # Closed (lost-depth pixels inside an object are no boundary of it) and grown by the mask's 2 px tolerance.
    inst = cv2.morphologyEx((labels == k).view(np.uint8), cv2.MORPH_CLOSE, np.ones((7, 7), np.uint8))
    inst = cv2.dilate(inst, np.ones((5, 5), np.uint8)).view(bool)
    c = cam.project(g.contacts)
    px_m = float(g.position[2]) / np.sqrt(cam.fx * cam.fy)
    # On the closing line, as far as the opened jaws reach (half the opening and a finger's thickness).
    reach = (g.opening / 2 + Gripper().finger_thickness) / px_m
    return g.width, _extent_px(inst, np.asarray(g.pixel, float), c[1] - c[0], reach) * px_m


# A known defect, kept visible: on PhoXi frame 1 the best grasp (the z_min box offers none) closes 25 mm across
# thin parts standing on edge between the bottle and the box, where the segmask holds only a 7 mm fragment on
# the closing line (the parts and the gaps between them read as one top surface).
KNOWN = {"gqcnn-phoxi/depth_1": "best grasp across thin standing parts wider than their segmask"}


@pytest.mark.parametrize("frame", PARAMS)
def test_no_roi_best_grasp_closes_across_its_object(frame):
    # The grasped object's segment, and the width against its extent along the closing axis: never wider
    # than the object there (2 px tolerance of the hand-made mask, 6 mm), and across it, not along it.
    why = KNOWN.get(f"{frame.parent.name}/{frame.stem}")
    got = _object_check(frame)
    if why:
        ok = got is not None and 0.6 * got[1] <= got[0] <= got[1] + 0.006
        assert not ok, f"known defect no longer occurs ({why}): remove it from KNOWN"
        pytest.xfail(why)
    if got is None:
        # Thin parts standing on edge in a heap (PhoXi frame 1) break into segments under the 40 px floor of
        # the ground truth; the next test bounds how often that may happen.
        pytest.skip("no ground-truth object segment within 4 px of the best grasp (checked in the count below)")
    width, extent = got
    assert width <= extent + 0.006, (width, extent)
    assert width >= 0.6 * extent, (width, extent)


def test_no_roi_best_grasps_on_a_ground_truth_object_segment_in_all_frames_but_one():
    if not FRAMES:
        pytest.skip(f"gqcnn real frames not found under {REAL}")
    missing = [f.parent.name + "/" + f.stem for f in FRAMES if _object_check(f) is None]
    assert len(missing) <= 1, missing


@pytest.mark.parametrize("frame", HEAPS or [pytest.param(None, marks=pytest.mark.skip(reason="no real frames"))])
def test_clutter_and_heaps_top_five_on_three_distinct_objects(frame):
    det = detect_frame(frame, OBJECTS3)
    labels = objects(frame)
    objs = {_object_at(labels, g.pixel) for g in det.grasps[:5]} - {0}
    assert len(objs) >= 3, [_object_at(labels, g.pixel) for g in det.grasps]


@pytest.mark.parametrize("frame", HEAPS or [pytest.param(None, marks=pytest.mark.skip(reason="no real frames"))])
def test_cli_detect_gives_three_distinct_objects_in_the_top_five_of_a_heap(frame, capsys):
    # What a user sees with `graspalign detect` and its defaults: the command asks for grasps on up to three
    # objects (cli.CLI_OBJECTS); `--objects 1` is the API's default, the best object's grasps only.
    from graspalign.cli import main

    labels = objects(frame)
    got = {}
    for extra in ([], ["--objects", "1"]):
        assert main(["detect", str(frame), "--intrinsics", str(_intrinsics(frame)), "--no-timing", "-q", *extra]) == 0
        doc = json.loads(capsys.readouterr().out)
        assert doc["workspace"]["source"] == "auto"
        got[len(extra)] = doc["grasps"]
    distinct = {_object_at(labels, g["pixel"]) for g in got[0][:5]} - {0}
    assert len(distinct) >= 3, [_object_at(labels, g["pixel"]) for g in got[0]]
    api = detect_frame(frame)  # the API's defaults: what --objects 1 gives, grasp for grasp
    assert [g["pixel"] for g in got[2]] == [[round(p, 2) for p in g.pixel] for g in api.grasps]
    assert got[0][0] == got[2][0]  # the best grasp is the same either way


PRIME_PARAMS = [p for p in PARAMS if p.values[0] is None or p.values[0].parent.parent == PRIME]


@pytest.mark.parametrize("frame", PRIME_PARAMS)
def test_push_on_a_real_frame_starts_on_the_table_and_slides_only_the_target(frame):
    """plan_push on the detector's target of each PrimeSense frame, inside its automatic workspace: the
    fingers start on the table (off the segmask, inside the image, not on the robot's parts at the image
    bottom) and the stroke crosses the target's ground-truth object and no other."""
    from graspalign.push import plan_push

    det = detect_frame(frame)
    cam = load_camera(_intrinsics(frame))
    push = plan_push(_depth(frame), cam, Gripper(), allowed=det.workspace_mask, target_mask=det.surface_mask)
    assert push is not None
    uv = cam.project(np.stack([push.start, push.end]))
    h, w = det.height, det.width
    u, v = np.round(uv[0]).astype(int)
    assert 0 <= u < w and 0 <= v < h
    seg = cv2.dilate(segmask(frame).view(np.uint8), np.ones((5, 5), np.uint8)).view(bool)
    assert not seg[v, u]
    assert det.workspace_mask is None or det.workspace_mask[v, u]
    labels = objects(frame)
    s = np.linspace(0.0, 1.0, 400)
    q = np.round(uv[0][None] + s[:, None] * (uv[1] - uv[0])[None]).astype(int)
    ok = (q[:, 0] >= 0) & (q[:, 0] < w) & (q[:, 1] >= 0) & (q[:, 1] < h)
    crossed = set(labels[q[ok, 1], q[ok, 0]].tolist()) - {0}
    assert crossed == {_object_at(labels, det.target.pixel)}
