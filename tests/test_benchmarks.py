"""Smoke runs of the benchmark scripts (1-2 repeats, tiny inputs) and checks of their measuring helpers
against hand-built ground truth, so that the scripts cannot rot."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

# The scripts import their sibling `_common` as a top-level module (they run as `python benchmarks/x.py`);
# `import benchmarks.x` is avoided on purpose: dash (an Open3D dependency) installs a `benchmarks` package.
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import _common as C
import bench_detect
import bench_memory
import bench_planes_open3d

from graspalign.camera import Camera
from graspalign.results import Grasp
from graspalign.synthetic import Box, Scene, render, rot, shape_vertices, to_camera, top_down_pose

SMALL = Camera.from_fov(320, 240, 57.0)


# ------------------------------------------------------------------------------------------------ helpers
def test_summarize_gives_hand_computed_median_p95_and_rate() -> None:
    s = C.summarize([50.0, 10.0, 40.0, 20.0, 30.0])
    assert s["n"] == 5 and s["median"] == 30.0 and s["min"] == 10.0 and s["mean"] == 30.0
    assert s["p95"] == pytest.approx(48.0)  # 40 + 0.8 * (50 - 40), linear interpolation at rank 3.8
    assert s["fps"] == pytest.approx(1000.0 / 30.0)


def test_loglog_exponent_recovers_a_power_law() -> None:
    mp = np.array([0.0768, 0.3072, 0.9216, 2.0736])
    assert C.loglog_exponent(mp, 3.0 * mp**1.5) == pytest.approx(1.5)
    assert C.loglog_exponent(mp, 7.0 + 0.0 * mp) == pytest.approx(0.0, abs=1e-12)


def test_format_table_aligns_columns_as_markdown() -> None:
    t = C.format_table(("a", "b"), [("x", 1.234), ("yy", float("nan"))]).splitlines()
    assert t[0] == "| a  |    b |" and t[1] == "|----|------|"
    assert t[2] == "| x  | 1.23 |" and t[3] == "| yy |    - |"


def test_box_extent_is_the_side_along_a_face_normal_and_the_projection_sum_between() -> None:
    box = Box.on_table((0.04, 0.10, 0.05), yaw_deg=30.0)
    ax, ay = box.R[:, 0], box.R[:, 1]
    assert bench_detect.box_extent(box, ax) == pytest.approx(0.04)
    assert bench_detect.box_extent(box, -ay) == pytest.approx(0.10)
    diag = (ax + ay) / math.sqrt(2.0)
    assert bench_detect.box_extent(box, diag) == pytest.approx((0.04 + 0.10) / math.sqrt(2.0))


def _grasp_on(box: Box, pose: np.ndarray, closing_world: np.ndarray, centre_world: np.ndarray, width: float) -> Grasp:
    """A grasp given in the world, expressed in the camera frame of ``pose``."""
    r = pose[:3, :3]
    approach = np.array([0.0, 0.0, -1.0])
    jaw = np.cross(approach, closing_world)
    rot_cam = r.T @ np.stack([closing_world, jaw, approach], axis=1)
    return Grasp(to_camera(centre_world, pose), rot_cam, width, width + 0.01, 0.02, 1.0, (0.0, 0.0), np.zeros((2, 3)))


def test_box_grasp_errors_measure_width_centring_and_axis_against_the_box() -> None:
    pose = top_down_pose(0.65)
    box = Box.on_table((0.05, 0.09, 0.06), x=0.02, y=-0.01, yaw_deg=25.0)
    ax = box.R[:, 0]
    centre = box.c + np.array([0.0, 0.0, 0.01])
    ideal = bench_detect.box_grasp_errors(_grasp_on(box, pose, ax, centre, 0.05), box, pose)
    assert ideal["width_err_mm"] == pytest.approx(0.0, abs=1e-9)
    assert ideal["centre_closing_mm"] == pytest.approx(0.0, abs=1e-9)
    assert ideal["centre_xy_mm"] == pytest.approx(0.0, abs=1e-9)
    assert ideal["axis_err_deg"] == pytest.approx(0.0, abs=1e-5)
    off = bench_detect.box_grasp_errors(_grasp_on(box, pose, ax, centre + 0.003 * ax, 0.052), box, pose)
    assert off["width_err_mm"] == pytest.approx(2.0) and off["centre_closing_mm"] == pytest.approx(3.0)
    tilted = rot("z", 10.0) @ ax
    e = bench_detect.box_grasp_errors(_grasp_on(box, pose, tilted, centre, 0.05), box, pose)
    assert e["axis_err_deg"] == pytest.approx(10.0)
    # Jaws closing 10 deg off the face normal touch the corners: extent 50 cos 10 + 90 sin 10 mm.
    expected = 50.0 * math.cos(math.radians(10)) + 90.0 * math.sin(math.radians(10))
    assert e["width_err_mm"] == pytest.approx(50.0 - expected)


def test_dense_scene_is_deterministic_stacked_and_mutually_occluding() -> None:
    a, b = C.dense_scene(3), C.dense_scene(3)
    assert a == b and a != C.dense_scene(4)
    assert sum(shape_vertices(s)[:, 2].min() > 0.01 for s in a.shapes) >= 2  # stacked: resting above the table
    pose = top_down_pose(0.65)
    seen = render(a, SMALL, pose).labels
    occluded = 0
    for i, s in enumerate(a.shapes):
        alone = int((render(Scene((s,), table=False), SMALL, pose).labels == 0).sum())
        occluded += int((seen == i).sum()) < alone
    assert occluded >= 3  # objects overlap in the view: several are partly hidden by others


def test_real_frames_skip_with_a_message_when_the_data_is_absent(tmp_path: Path) -> None:
    frames, why = C.real_frames(tmp_path / "nowhere")
    assert frames == [] and why is not None and "nowhere" in why


# ------------------------------------------------------------------------------------------------ memory
def test_peak_rss_sees_a_known_allocation_of_one_child_only() -> None:
    big, code, _ = bench_memory.peak_rss([sys.executable, "-c", "b = bytearray(b'x') * (150 * 2**20)"])
    small, code0, _ = bench_memory.peak_rss([sys.executable, "-c", "pass"])
    assert code == 0 and code0 == 0
    assert big - small > 145 * 2**20  # the 150 MiB written by the child
    assert small < 60 * 2**20  # not our own (pytest) peak


def test_peak_rss_reports_the_exit_code_and_stderr() -> None:
    _, code, err = bench_memory.peak_rss([sys.executable, "-c", "import sys; sys.exit('boom')"])
    assert code == 1 and "boom" in err


# ------------------------------------------------------------------------------------------------ smokes
@pytest.fixture(scope="module")
def frames() -> dict[str, C.Frame]:
    return {f.name: f for f in C.synthetic_frames(C.KINECT, 0)}


def test_detect_bench_reports_every_stage_below_the_total(frames: dict[str, C.Frame]) -> None:
    res = bench_detect.bench_detect_frames([frames["box"], frames["wide_box"]], repeats=2)
    box = res["scenes"]["box"]
    assert box["grasps"] > 0 and box["stages"]["total"]["n"] == 2
    assert all(0 < s["median"] <= box["stages"]["total"]["median"] for s in box["stages"].values())
    assert "realign" in res["scenes"]["wide_box"]["stages"]  # no grasp on a too-wide box: realign runs
    assert res["pooled"]["synthetic"]["total"]["n"] == 4
    assert "wide_box" in bench_detect.detect_tables(res)


def test_realign_and_plane_benches_run_on_a_tilted_view(frames: dict[str, C.Frame]) -> None:
    f = frames["box_tilted_view"]
    r = bench_detect.bench_realign([f], repeats=1)[f.name]
    # Both times are measured and positive; their order is not asserted (one timed call each, and the
    # machine may be loaded: speed goals live in the benchmark's output, not in tests).
    assert r["found"] and r["plane_stage"]["median"] > 0 and r["end_to_end"]["median"] > 0
    assert f.name in bench_detect.realign_table({f.name: r})
    p = bench_planes_open3d.bench_planes([f], repeats=1)
    if "skipped" in p:
        pytest.skip(p["skipped"])
    row = p["frames"][f.name]
    assert row["ours_vs_truth_deg"] < 2.0 and row["points"] > 1000  # the box top, seen 30 deg tilted
    assert row["ratio_open3d_over_ours"] > 0 and f.name in bench_planes_open3d.planes_table(p)


def test_plane_bench_skips_with_a_message_without_open3d(
    frames: dict[str, C.Frame], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, "open3d", None)  # makes `import open3d` raise ImportError
    res = bench_planes_open3d.bench_planes([frames["box"]], repeats=1)
    assert "open3d" in res["skipped"] and "libusb" in res["skipped"]


def test_resolution_bench_fits_an_exponent_and_plots(tmp_path: Path) -> None:
    res = bench_detect.bench_resolution(1, sizes=((160, 120), (320, 240)), scene_name="box")
    assert [r["width"] for r in res["rows"]] == [160, 320] and math.isfinite(res["exponent"])
    png = bench_detect.plot_resolution(res, tmp_path / "r.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_downsample_bench_measures_small_errors_on_boxes() -> None:
    res = bench_detect.bench_downsample(n_boxes=2, factors=(1.0, 0.5))
    full = res["factors"]["1"]
    assert full["found"] == 2 and full["errors"]["width_err_mm"]["max_abs"] < 5.0
    assert full["errors"]["axis_err_deg"]["max_abs"] < 3.0
    assert "0.5" in bench_detect.downsample_table(res)


def test_main_writes_bench_json_with_the_machine(tmp_path: Path) -> None:
    argv = ["--repeats", "1", "--frames-per-scene", "1", "--no-real", "--sections", "detect,simulation"]
    bench_detect.main([*argv, "--out", str(tmp_path)])
    data = json.loads((tmp_path / "bench.json").read_text())
    assert data["machine"]["cpu_model"] and data["machine"]["versions"]["numpy"] == np.__version__
    assert "setup3_dense" in data["detect"]["scenes"] and "skipped" in data["simulation"]


def test_speed_probe_and_drift_smoke(tmp_path: Path) -> None:
    import bench_drift

    assert 0.0 < C.speed_probe(3) < 1000.0
    frames = C.synthetic_frames(SMALL)[:2]
    res = bench_drift.drift(0.0, frames)  # at least one pair
    assert res["pairs"] >= 1 and res["detect_ms"]["n"] == res["pairs"]
    out = bench_drift.main(["--seconds", "0", "--out", str(tmp_path)])
    assert json.loads((tmp_path / "drift.json").read_text())["pairs"] == out["pairs"]


def test_push_bench_times_a_push_on_the_box_frame(tmp_path: Path) -> None:
    import bench_push

    frames = C.synthetic_frames(SMALL)[:2]
    res = bench_push.run(1, frames)
    assert len(res["frames"]) == 2
    box = res["frames"][f"{frames[0].name}_{frames[0].group}"]
    assert box["push"] and box["travel_m"] > 0.05 and math.isfinite(box["ms"]["median"])
    assert frames[0].name in bench_push.table(res)
