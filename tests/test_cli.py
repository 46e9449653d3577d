"""The ``graspalign`` command line: behaviour checked against scenes whose geometry the tests build."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from graspalign import __version__
from graspalign.camera import Camera
from graspalign.cli import main, run_demo
from graspalign.depth_io import save_depth_png
from graspalign.overlay import BEST_COLOR
from graspalign.synthetic import (
    Box,
    DepthNoise,
    Prism,
    Scene,
    demo_scenes,
    face_normals,
    render,
    rot,
    shape_vertices,
    to_camera,
    top_down_pose,
)

KINECT = Camera.from_fov(640, 480, 57)
HEIGHT = 0.65  # camera above the table (m)
POSE = top_down_pose(HEIGHT)
# The box: 60 x 40 x 50 mm, yaw 20 deg, slightly off the optical axis; its narrow side is 40 mm.
BOX = Box.on_table((0.06, 0.04, 0.05), x=0.02, y=-0.01, yaw_deg=20.0)
BOX_TOP_DEPTH = HEIGHT - 0.05
SCHEMA_KEYS = ["schema", "source", "image", "target", "grasps", "realignment", "workspace", "timing_ms"]
GRASP_KEYS = {"position", "rotation", "width", "opening", "depth", "score", "pixel", "contacts"}
ERR = "graspalign: error: "


def box_depth(camera: Camera = KINECT, seed: int = 0) -> np.ndarray:
    return render(Scene((BOX,)), camera, POSE, noise=DepthNoise(), rng=seed).depth


def run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, list[str]]:
    """``main(argv)`` in-process: exit code, stdout, stderr lines."""
    rc = main(argv)
    cap = capsys.readouterr()
    return rc, cap.out, cap.err.splitlines()


def error_lines(err: list[str]) -> list[str]:
    return [line for line in err if line.startswith(ERR)]


def assert_grasp_on_box(doc: dict, camera: Camera = KINECT) -> None:
    """The best grasp closes across the box's 40 mm side, centred on the box, below its top."""
    assert list(doc) == SCHEMA_KEYS
    assert doc["schema"] == "graspalign/detection-v1"
    assert doc["image"] == {"width": camera.width, "height": camera.height}
    assert doc["grasps"], "no grasp on a free-standing 40 mm wide box"
    best = doc["grasps"][0]
    assert set(best) == GRASP_KEYS
    assert abs(best["width"] - 0.040) <= 0.006
    centre = to_camera(BOX.c[None], POSE)[0]
    pos = np.array(best["position"])
    assert np.linalg.norm(pos[:2] - centre[:2]) < 0.015
    assert BOX_TOP_DEPTH < pos[2] < BOX_TOP_DEPTH + 0.045
    short_axis = to_camera(BOX.R[:, 1][None], np.diag([1.0, -1.0, -1.0, 1.0]))[0]  # rotation only
    closing = np.array(best["rotation"])[:, 0]
    assert abs(closing @ short_axis) > math.cos(math.radians(10.0))
    assert doc["target"] is not None and abs(doc["target"]["height"] - 0.05) < 0.006


# --------------------------------------------------------------------------------------------- success
def test_detect_one_npy_prints_schema_json_with_a_grasp_across_the_box(tmp_path, capsys):
    np.save(tmp_path / "box.npy", box_depth())
    rc, out, err = run(["detect", str(tmp_path / "box.npy")], capsys)
    assert rc == 0
    doc = json.loads(out)
    assert doc["source"] == str(tmp_path / "box.npy")
    assert_grasp_on_box(doc)
    assert doc["realignment"] is None  # only filled when there is no grasp
    assert len(err) == 1 and "box.npy" in err[0] and "grasps" in err[0] and "assumed --fov 57" in err[0]


def test_console_script_entry_point_detects_the_box(tmp_path):
    np.save(tmp_path / "box.npy", box_depth())
    exe = Path(sys.executable).with_name("graspalign")
    res = subprocess.run(
        [str(exe), "detect", "box.npy", "--top-k", "2"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert res.returncode == 0, res.stderr
    doc = json.loads(res.stdout)
    assert_grasp_on_box(doc)
    assert len(doc["grasps"]) <= 2
    assert "Traceback" not in res.stderr and len(res.stderr.splitlines()) == 1


def test_out_dir_gets_json_and_overlay_png_per_input_and_fingers_are_drawn(tmp_path, capsys):
    np.save(tmp_path / "a.npy", box_depth(seed=1))
    np.save(tmp_path / "b.npy", box_depth(seed=2))
    out = tmp_path / "res"
    rc, stdout, err = run(
        ["detect", str(tmp_path / "a.npy"), str(tmp_path / "b.npy"), "--out", str(out), "--overlay"], capsys
    )
    assert rc == 0 and stdout == ""
    assert sorted(p.name for p in out.iterdir()) == ["a.json", "a.png", "b.json", "b.png"]
    assert len(err) == 2 and all("res" in line for line in err)
    for stem in "ab":
        doc = json.loads((out / f"{stem}.json").read_text())
        assert_grasp_on_box(doc)
        png = cv2.imread(str(out / f"{stem}.png"))
        assert png.shape == (480, 640, 3)
        # Centre of each finger footprint: opening/2 + thickness/2 along the closing axis (Robotiq 12 mm).
        g = doc["grasps"][0]
        pos, closing = np.array(g["position"]), np.array(g["rotation"])[:, 0]
        for side in (-1, 1):
            u, v = KINECT.project(pos + side * (g["opening"] / 2 + 0.006) * closing)
            assert tuple(png[round(v), round(u)]) == BEST_COLOR


def test_several_inputs_without_out_give_one_json_line_each_with_source(tmp_path, capsys):
    paths = []
    for seed in (3, 4):
        paths.append(str(tmp_path / f"s{seed}.npy"))
        np.save(paths[-1], box_depth(seed=seed))
    rc, out, _ = run(["detect", *paths], capsys)
    assert rc == 0
    lines = out.splitlines()
    assert len(lines) == 2
    docs = [json.loads(line) for line in lines]
    assert [d["source"] for d in docs] == paths
    for d in docs:
        assert_grasp_on_box(d)


def test_16bit_png_in_tenths_of_mm_with_depth_scale(tmp_path, capsys):
    save_depth_png(tmp_path / "box.png", box_depth(), depth_scale=0.0001)
    rc, out, _ = run(["detect", str(tmp_path / "box.png"), "--depth-scale", "0.0001"], capsys)
    assert rc == 0
    assert_grasp_on_box(json.loads(out))


# A camera unlike the default: longer focal length and an off-centre principal point.
ODD_CAM = Camera(640, 480, 700.0, 690.0, 331.0, 233.0)
INTRINSICS = {
    "open3d.json": {
        "width": 640,
        "height": 480,
        "intrinsic_matrix": [700.0, 0.0, 0.0, 0.0, 690.0, 0.0, 331.0, 233.0, 1.0],
    },
    "primesense.intr": {
        "_fx": 700.0,
        "_fy": 690.0,
        "_cx": 331.0,
        "_cy": 233.0,
        "_width": 640,
        "_height": 480,
        "_skew": 0.0,
        "_frame": "cam",
    },
    "plain.json": {"fx": 700.0, "fy": 690.0, "cx": 331.0, "cy": 233.0, "width": 640, "height": 480},
}


@pytest.mark.parametrize("name", sorted(INTRINSICS))
def test_intrinsics_file_formats_give_metric_grasps(tmp_path, capsys, name):
    np.save(tmp_path / "box.npy", box_depth(ODD_CAM))
    (tmp_path / name).write_text(json.dumps(INTRINSICS[name]))
    rc, out, err = run(["detect", str(tmp_path / "box.npy"), "--intrinsics", str(tmp_path / name)], capsys)
    assert rc == 0
    assert_grasp_on_box(json.loads(out), ODD_CAM)
    assert "assumed" not in err[0]


def test_fov_option_and_npz_K_set_the_camera(tmp_path, capsys):
    cam45 = Camera.from_fov(640, 480, 45.0)
    depth = box_depth(cam45)
    np.save(tmp_path / "box.npy", depth)
    rc, out, _ = run(["detect", str(tmp_path / "box.npy"), "--fov", "45"], capsys)
    assert rc == 0
    assert_grasp_on_box(json.loads(out), cam45)
    np.savez(tmp_path / "box.npz", depth=depth, K=cam45.K)
    rc, out, err = run(["detect", str(tmp_path / "box.npz")], capsys)
    assert rc == 0 and "assumed" not in err[0]
    assert_grasp_on_box(json.loads(out), cam45)


def test_empty_table_gives_no_target_empty_grasps_and_exit_0(tmp_path, capsys):
    np.save(tmp_path / "table.npy", render(Scene(()), KINECT, POSE, noise=DepthNoise(), rng=0).depth)
    rc, out, err = run(["detect", str(tmp_path / "table.npy")], capsys)
    assert rc == 0
    doc = json.loads(out)
    assert doc["target"] is None and doc["grasps"] == [] and doc["realignment"] is None
    assert error_lines(err) == []


def test_detect_fills_realignment_when_a_tilted_plate_is_too_wide(tmp_path, capsys):
    # 150 x 120 mm plate, wider than the 85 mm gripper both ways, its top tilted 30 deg about world y.
    plate = Box((0.15, 0.12, 0.02), (0.0, 0.0, 0.05), rot("y", 30.0))
    np.save(tmp_path / "plate.npy", render(Scene((plate,)), KINECT, POSE, noise=DepthNoise(), rng=0).depth)
    rc, out, err = run(["detect", str(tmp_path / "plate.npy")], capsys)
    assert rc == 0
    doc = json.loads(out)
    assert doc["grasps"] == []
    r = doc["realignment"]
    # Facing the too-wide top again offers nothing: the realignment faces the raised end's side, square on
    # (the plate's -x face, tilted 30 deg up: 60 deg off the camera axis), to grasp across the 20 mm.
    side = to_camera(-plate.R[:, 0][None], np.diag([1.0, -1.0, -1.0, 1.0]))[0]
    assert math.degrees(math.acos(min(1.0, np.dot(r["normal"], side)))) < 5.0
    assert abs(r["tilt_deg"] - 60.0) < 5.0
    assert "realign tilt" in err[0]


def test_detect_reports_a_leaning_slab_to_be_taken_first(tmp_path, capsys):
    # A 200 x 140 x 40 mm box tilted 25 deg, its low edge on the table and its underside on a 40 x 260 x 50 mm
    # bar that sticks out on both sides: the bar offers grasps, and the box's raised side is to be faced first.
    R = rot("y", -25.0)
    x0, run_ = -0.10, 0.05 / math.tan(math.radians(25.0))
    v = shape_vertices(Box((0.2, 0.14, 0.04), (0.0, 0.0, 0.0), R))
    lo = v[np.argmin(v[:, 2])]
    box = Box((0.2, 0.14, 0.04), (x0 - lo[0], 0.0, -lo[2]), R)
    bar = Box((0.04, 0.26, 0.05), (x0 + run_ + 0.02, 0.0, 0.025))
    np.save(tmp_path / "lean.npy", render(Scene((box, bar)), KINECT, POSE, noise=DepthNoise(), rng=0).depth)
    rc, out, err = run(["detect", str(tmp_path / "lean.npy")], capsys)
    assert rc == 0
    doc = json.loads(out)
    assert doc["grasps"] and doc["realignment"]["slab_first"] is True
    assert "a leaning slab first: realign tilt" in err[0]


def test_detect_reports_the_raised_edge_of_a_box_lying_on_a_hidden_block(tmp_path, capsys):
    # A 200 x 140 x 40 mm box lying flat on a 100 x 60 x 50 mm block hidden under its middle: no grasp from
    # above and no side face in view; the realignment looks at its raised edge from the side.
    scene = Scene((Box.on_table((0.2, 0.14, 0.04), z0=0.05), Box.on_table((0.1, 0.06, 0.05))))
    np.save(tmp_path / "raised.npy", render(scene, KINECT, POSE, noise=DepthNoise(), rng=0).depth)
    rc, out, err = run(["detect", str(tmp_path / "raised.npy")], capsys)
    assert rc == 0
    doc = json.loads(out)
    r = doc["realignment"]
    assert doc["grasps"] == [] and r["raised_edge"] is True and r["inliers"] == 0 and "slab_first" not in r
    assert 60.0 <= r["tilt_deg"] <= 75.0
    assert "(a raised edge, from the side)" in err[0]


def test_realign_on_a_lying_prism_faces_one_of_its_slanted_sides(tmp_path, capsys):
    tri = np.array([[-0.03, 0.0], [0.03, 0.0], [0.0, 0.03 * math.sqrt(3.0)]])
    prism = Prism.lying(tri, 0.10, yaw_deg=15.0)
    np.save(tmp_path / "prism.npy", render(Scene((prism,)), KINECT, POSE, noise=DepthNoise(), rng=0).depth)
    rc, _, err = run(["realign", str(tmp_path / "prism.npy"), "--out", str(tmp_path / "r"), "--overlay"], capsys)
    assert rc == 0
    doc = json.loads((tmp_path / "r" / "prism.json").read_text())
    assert list(doc) == SCHEMA_KEYS and doc["grasps"] == []
    assert abs(doc["target"]["height"] - 0.03 * math.sqrt(3.0)) < 0.006
    normals = to_camera(face_normals(prism)[:3], np.diag([1.0, -1.0, -1.0, 1.0]))
    slanted = normals[normals[:, 2] < -0.1]  # the two faces seen by the camera (the third lies on the table)
    assert len(slanted) == 2
    r = doc["realignment"]
    angle = min(math.degrees(math.acos(min(1.0, float(np.dot(r["normal"], n))))) for n in slanted)
    assert angle < 5.0
    assert abs(r["tilt_deg"] - 60.0) < 5.0
    assert (tmp_path / "r" / "prism.png").is_file()
    assert "realign tilt" in err[0]


def test_gripper_file_too_narrow_for_the_box_finds_no_grasp(tmp_path, capsys):
    np.save(tmp_path / "box.npy", box_depth())
    small = {"max_opening": 0.03, "finger_width": 0.01, "finger_thickness": 0.008, "finger_depth": 0.03}
    (tmp_path / "small.json").write_text(json.dumps(small))
    rc, out, _ = run(["detect", str(tmp_path / "box.npy"), "--gripper", str(tmp_path / "small.json")], capsys)
    assert rc == 0
    assert json.loads(out)["grasps"] == []  # 40 mm > 30 mm opening
    rc, out, _ = run(["detect", str(tmp_path / "box.npy"), "--gripper", "franka-hand", "--top-k", "1"], capsys)
    doc = json.loads(out)
    assert rc == 0 and len(doc["grasps"]) == 1 and doc["grasps"][0]["opening"] <= 0.080 + 1e-9


def test_mask_and_roi_restrict_the_target_to_the_allowed_pixels(tmp_path, capsys):
    tall = Box.on_table((0.04, 0.04, 0.08), x=-0.08)  # left in the image (optical x = world x)
    short = Box.on_table((0.04, 0.04, 0.04), x=0.08)
    depth = render(Scene((tall, short)), KINECT, POSE, noise=DepthNoise(), rng=0).depth
    np.save(tmp_path / "two.npy", depth)
    right = np.zeros((480, 640), np.uint8)
    right[:, 320:] = 255
    cv2.imwrite(str(tmp_path / "right.png"), right)
    found = []
    for opt in ([], ["--mask", str(tmp_path / "right.png")], ["--roi", "320,0,640,480"]):
        rc, out, _ = run(["detect", str(tmp_path / "two.npy"), *opt], capsys)
        assert rc == 0
        t = json.loads(out)["target"]
        found.append((t["height"], t["pixel"][0]))
    (h_all, u_all), *restricted = found
    assert abs(h_all - 0.08) < 0.006 and u_all < 320  # without restriction: the taller box
    for h, u in restricted:
        assert abs(h - 0.04) < 0.006 and u >= 320


def test_repeated_stems_do_not_overwrite_each_other(tmp_path, capsys):
    for d, seed in (("x", 5), ("y", 6)):
        (tmp_path / d).mkdir()
        np.save(tmp_path / d / "depth.npy", box_depth(seed=seed))
    out = tmp_path / "o"
    rc, _, _ = run(
        ["detect", str(tmp_path / "x" / "depth.npy"), str(tmp_path / "y" / "depth.npy"), "--out", str(out)], capsys
    )
    assert rc == 0
    assert json.loads((out / "depth.json").read_text())["source"].endswith(str(Path("x") / "depth.npy"))
    assert json.loads((out / "depth-2.json").read_text())["source"].endswith(str(Path("y") / "depth.npy"))


# ------------------------------------------------------------------------------------------- bad input
def _bad_missing(tmp: Path) -> tuple[str, list[str], str]:
    return str(tmp / "missing.npy"), [], "no such file"


def _bad_corrupt(tmp: Path) -> tuple[str, list[str], str]:
    (tmp / "corrupt.npy").write_bytes(b"\x93NUMPY\x01\x00garbage that is not a header")
    return str(tmp / "corrupt.npy"), [], "npy"


def _bad_nan(tmp: Path) -> tuple[str, list[str], str]:
    np.save(tmp / "nan.npy", np.full((480, 640), np.nan, np.float32))
    return str(tmp / "nan.npy"), [], "no valid depth"


def _bad_size(tmp: Path) -> tuple[str, list[str], str]:
    np.save(tmp / "small.npy", np.full((240, 320), 0.6, np.float32))
    (tmp / "cam.json").write_text(json.dumps(KINECT.to_dict()))
    return str(tmp / "small.npy"), ["--intrinsics", str(tmp / "cam.json")], "320x240"


def _bad_roi(tmp: Path) -> tuple[str, list[str], str]:
    np.save(tmp / "small.npy", np.full((240, 320), 0.6, np.float32))
    return str(tmp / "small.npy"), ["--roi", "0,0,400,300"], "ROI"


@pytest.mark.parametrize(
    "make",
    [_bad_missing, _bad_corrupt, _bad_nan, _bad_size, _bad_roi],
    ids=["missing", "corrupt_npy", "all_nan", "intrinsics_size", "roi_outside"],
)
def test_bad_input_gives_one_error_line_exit_2_and_the_good_input_is_still_written(tmp_path, capsys, make):
    bad, opts, problem = make(tmp_path)
    np.save(tmp_path / "good.npy", box_depth())
    out = tmp_path / "out"
    rc, stdout, err = run(["detect", bad, str(tmp_path / "good.npy"), "--out", str(out), *opts], capsys)
    assert stdout == ""
    assert rc == 2
    errors = error_lines(err)
    assert len(errors) == 1, err
    assert errors[0].startswith(f"{ERR}{bad}: ") and problem in errors[0]
    assert all(line.startswith(str(tmp_path / "good.npy")) for line in err if line not in errors)
    assert not any("Traceback" in line for line in err)
    assert_grasp_on_box(json.loads((out / "good.json").read_text()))
    assert sorted(p.name for p in out.iterdir()) == ["good.json"]


@pytest.mark.parametrize(
    ("opts", "problem"),
    [
        (["--roi", "10,20,30"], "--roi"),
        (["--roi", "50,0,40,100"], "--roi"),
        (["--top-k", "0"], "--top-k"),
        (["--gripper", "no-such-gripper"], "no-such-gripper: not a gripper preset"),
        (["--depth-scale", "0"], "--depth-scale"),
        (["--overlay"], "--overlay"),
        (["--fov", "200"], "--fov"),
        (["--mask", "no-such-mask.png"], "no-such-mask.png"),
    ],
)
def test_bad_option_gives_one_error_line_and_exit_2(tmp_path, capsys, opts, problem):
    np.save(tmp_path / "good.npy", box_depth())
    rc, out, err = run(["detect", str(tmp_path / "good.npy"), *opts], capsys)
    assert rc == 2 and out == ""
    assert len(err) == 1 and err[0].startswith(ERR) and problem in err[0]


def test_help_shows_examples_and_version_prints_it(capsys):
    assert main(["--help"]) == 0
    assert "examples:" in capsys.readouterr().out
    assert main(["detect", "--help"]) == 0
    assert "graspalign detect scene.npy --intrinsics" in capsys.readouterr().out
    assert main(["--version"]) == 0
    from graspalign import _native

    built = [k.lstrip("_") for k, on in _native.status().items() if on]  # built: tests/test_ccollision.py
    kernels = ", ".join(built) if built else "none, numpy paths"
    assert capsys.readouterr().out.strip() == f"graspalign {__version__} (compiled kernels: {kernels})"


def test_version_says_when_the_numpy_paths_run() -> None:
    """GRASPALIGN_NO_C=1 at import selects every numpy path, and --version says so."""
    env = dict(os.environ, GRASPALIGN_NO_C="1")
    out = subprocess.run(
        [sys.executable, "-m", "graspalign.cli", "--version"], env=env, capture_output=True, text=True, check=True
    ).stdout.strip()
    assert out == f"graspalign {__version__} (compiled kernels: none, numpy paths)"


# ------------------------------------------------------------------------------------------------- demo
def test_demo_writes_json_and_overlay_per_scene_and_prints_a_table(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)  # the real frames are then found next to the repository
    rc, out, err = run(["demo", "--out", "d"], capsys)
    assert rc == 0, err
    names = list(demo_scenes(KINECT))
    files = {p.name for p in (tmp_path / "d").iterdir()}
    for n in names:
        assert {f"{n}.json", f"{n}.png"} <= files
        assert json.loads((tmp_path / "d" / f"{n}.json").read_text())["schema"] == "graspalign/detection-v1"
    rows = out.splitlines()
    assert rows[0].split()[:2] == ["scene", "target"]
    table_scenes = [r.split()[0] for r in rows[2:]]
    assert table_scenes[: len(names)] == names
    real = [s for s in table_scenes if s.startswith("real_")]
    assert len(table_scenes) == len(names) + len(real)
    assert all(f"{s}.json" in files for s in real)
    # The box (60 x 40 mm) is grasped across its 40 mm side.
    box = json.loads((tmp_path / "d" / "box.json").read_text())
    assert abs(box["grasps"][0]["width"] - 0.040) <= 0.006


def test_demo_noise_is_seeded_so_reruns_give_the_same_results(tmp_path):
    for d in ("a", "b"):
        assert run_demo(tmp_path / d, real=False) == 0
    for p in (tmp_path / "a").glob("*.json"):
        a, b = (json.loads((tmp_path / d / p.name).read_text()) for d in "ab")
        a.pop("timing_ms"), b.pop("timing_ms")
        assert a == b


# ------------------------------------------------------------------------------ inputs never overwritten
def _digest(paths: list[Path]) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in paths}


def test_overlay_next_to_its_png_input_goes_to_stem_overlay_png_and_the_input_keeps_its_bytes(tmp_path, capsys):
    """`detect frames/d.png --out frames --overlay` used to replace the depth image with its overlay."""
    frames = tmp_path / "frames"
    save_depth_png(frames / "d.png", box_depth())
    before = (frames / "d.png").read_bytes()
    rc, _, err = run(["detect", str(frames / "d.png"), "--out", str(frames), "--overlay"], capsys)
    assert rc == 0, err
    assert (frames / "d.png").read_bytes() == before
    assert sorted(p.name for p in frames.iterdir()) == ["d.json", "d.overlay.png", "d.png"]
    assert cv2.imread(str(frames / "d.overlay.png")).shape == (480, 640, 3)  # the 8-bit colour overlay
    assert_grasp_on_box(json.loads((frames / "d.json").read_text()))
    assert str(frames / "d.overlay.png") in err[0]  # the summary says where it went
    # the depth image still loads as the same depth
    rc, stdout, _ = run(["detect", str(frames / "d.png")], capsys)
    assert rc == 0 and json.loads(stdout)["grasps"]


def test_input_reached_through_a_symlinked_directory_or_a_hard_link_is_not_overwritten(tmp_path, capsys):
    frames = tmp_path / "frames"
    save_depth_png(frames / "d.png", box_depth())
    before = (frames / "d.png").read_bytes()
    (tmp_path / "link").symlink_to(frames)  # link/d.png is frames/d.png
    rc, _, err = run(["detect", str(tmp_path / "link" / "d.png"), "--out", str(frames), "--overlay"], capsys)
    assert rc == 0, err
    assert (frames / "d.png").read_bytes() == before and (frames / "d.overlay.png").is_file()
    out = tmp_path / "out"
    out.mkdir()
    os.link(frames / "d.png", out / "d.png")  # out/d.png is the same inode as the input
    rc, _, err = run(["detect", str(frames / "d.png"), "--out", str(out), "--overlay"], capsys)
    assert rc == 0, err
    assert (out / "d.png").read_bytes() == before and os.path.samefile(out / "d.png", frames / "d.png")
    assert sorted(p.name for p in out.iterdir()) == ["d.json", "d.overlay.png", "d.png"]


def test_json_output_named_like_the_intrinsics_file_goes_to_stem_detection_json(tmp_path, capsys):
    np.save(tmp_path / "d.npy", box_depth())
    cam = tmp_path / "d.json"
    cam.write_text(json.dumps(KINECT.to_dict()))
    before = cam.read_bytes()
    rc, _, err = run(["detect", str(tmp_path / "d.npy"), "--intrinsics", str(cam), "--out", str(tmp_path)], capsys)
    assert rc == 0, err
    assert cam.read_bytes() == before
    assert_grasp_on_box(json.loads((tmp_path / "d.detection.json").read_text()))


def test_mask_named_like_the_overlay_is_kept(tmp_path, capsys):
    np.save(tmp_path / "d.npy", box_depth())
    cv2.imwrite(str(tmp_path / "d.png"), np.full((480, 640), 255, np.uint8))
    before = (tmp_path / "d.png").read_bytes()
    rc, _, err = run(
        ["detect", str(tmp_path / "d.npy"), "--mask", str(tmp_path / "d.png"), "--out", str(tmp_path), "--overlay"],
        capsys,
    )
    assert rc == 0, err
    assert (tmp_path / "d.png").read_bytes() == before and (tmp_path / "d.overlay.png").is_file()


def test_when_the_renamed_output_is_an_input_too_nothing_is_written_and_exit_2(tmp_path, capsys):
    """Inputs d.png and d.overlay.png, overlays into their own directory: d's overlay can go to neither name."""
    for name in ("d.png", "d.overlay.png"):
        save_depth_png(tmp_path / name, box_depth())
    before = _digest(sorted(tmp_path.iterdir()))
    rc, stdout, err = run(
        ["detect", str(tmp_path / "d.png"), str(tmp_path / "d.overlay.png"), "--out", str(tmp_path), "--overlay"],
        capsys,
    )
    assert rc == 2 and stdout == ""
    assert len(err) == 1 and err[0].startswith(f"{ERR}{tmp_path / 'd.png'}: would overwrite an input"), err
    assert "nothing was written" in err[0]
    assert _digest(sorted(tmp_path.iterdir())) == before  # no JSON of the first input either


def test_an_output_name_taken_by_another_output_is_renamed_too(tmp_path, capsys):
    """x.png's overlay is renamed x.overlay.png, the plain overlay name of the input x.overlay.npy, whose
    overlay then goes to x.overlay.overlay.png: no output replaces an input or another output."""
    save_depth_png(tmp_path / "x.png", box_depth())
    np.save(tmp_path / "x.overlay.npy", box_depth(seed=1))
    before = _digest(sorted(tmp_path.iterdir()))
    rc, _, err = run(
        ["detect", str(tmp_path / "x.png"), str(tmp_path / "x.overlay.npy"), "--out", str(tmp_path), "--overlay"],
        capsys,
    )
    assert rc == 0, err
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "x.json",
        "x.overlay.json",
        "x.overlay.npy",
        "x.overlay.overlay.png",
        "x.overlay.png",
        "x.png",
    ]
    assert _digest([tmp_path / n for n in before]) == before
    assert json.loads((tmp_path / "x.overlay.json").read_text())["source"] == str(tmp_path / "x.overlay.npy")


def test_demo_never_writes_over_a_real_frame(tmp_path, capsys):
    """A real-frame output name that is (a hard link to) the frame itself: that frame is refused with one
    error line and exit 2, its bytes kept; the other outputs are written."""
    src = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "real" / "gqcnn-primesense"
    if not (src / "primesense.intr").is_file():
        pytest.skip(f"{src} not present (shared gqcnn data)")
    root = tmp_path / "real"
    (root / "single").mkdir(parents=True)
    (root / "primesense.intr").write_bytes((src / "primesense.intr").read_bytes())
    frame = next(iter(sorted(src.glob("*/depth_*.npy"))))
    (root / "single" / "depth_0.npy").write_bytes(frame.read_bytes())
    out = tmp_path / "out"
    out.mkdir()
    os.link(root / "single" / "depth_0.npy", out / "real_single_0.png")  # the overlay's name is the frame
    before = (root / "single" / "depth_0.npy").read_bytes()
    rc = run_demo(out, real_root=root)
    err = capsys.readouterr().err
    assert rc == 2 and "would overwrite an input" in err
    assert (root / "single" / "depth_0.npy").read_bytes() == before
    assert (out / "box.png").is_file()


@pytest.mark.parametrize("fx", ["1e-300", "5e-324", "1e-30", "0.001", "1e7", "1e30", "1e300"])
def test_absurd_focal_length_in_the_intrinsics_gives_one_line_naming_the_footprint_and_exit_2(tmp_path, capsys, fx):
    """Finite focal lengths far too small or too large: 1e300 divided by zero and 1e-300 indexed an empty array
    in the pipeline (a traceback, exit 1). The box is 0.6-0.65 m away: pixels of kilometres or nanometres."""
    np.save(tmp_path / "d.npy", box_depth())
    cam = tmp_path / "cam.json"
    cam.write_text(f'{{"fx": {fx}, "fy": {fx}, "cx": 319.5, "cy": 239.5, "width": 640, "height": 480}}')
    for mode in ("detect", "realign"):
        rc, stdout, err = run([mode, str(tmp_path / "d.npy"), "--intrinsics", str(cam)], capsys)
        assert rc == 2 and stdout == "" and len(err) == 1, err
        assert err[0].startswith(f"{ERR}{tmp_path / 'd.npy'}: intrinsics fx=") and "footprint" in err[0], err[0]


def test_detect_push_plans_a_push_when_a_lid_is_too_wide_and_none_when_a_grasp_exists(tmp_path, capsys):
    """--push: a 200 x 150 mm lid (wider than the gripper every way) gets a push in the JSON (start on the
    table beside it, horizontal, along the short side) and an arrow on the overlay; the graspable box gets
    ``"push": null``."""
    lid = Box((0.20, 0.15, 0.04), (0.0, 0.0, 0.02))
    np.save(tmp_path / "lid.npy", render(Scene((lid,)), KINECT, POSE, noise=DepthNoise(), rng=0).depth)
    np.save(tmp_path / "box.npy", box_depth())
    out = tmp_path / "o"
    rc, _, err = run(
        ["detect", str(tmp_path / "lid.npy"), str(tmp_path / "box.npy"), "--push", "--out", str(out), "--overlay"],
        capsys,
    )
    assert rc == 0 and error_lines(err) == []
    lid_doc = json.loads((out / "lid.json").read_text())
    assert lid_doc["grasps"] == [] and lid_doc["push"] is not None
    p = lid_doc["push"]
    start_w = POSE[:3, :3] @ np.array(p["start"]) + POSE[:3, 3]
    d_w = POSE[:3, :3] @ np.array(p["direction"])
    assert abs(d_w[2]) < 0.01 and abs(d_w[1]) > 0.98  # horizontal, across the 150 mm side
    assert abs(start_w[1]) > 0.075 + 0.015 and 0.005 < start_w[2] < 0.04  # beside the lid, below its top
    assert json.loads((out / "box.json").read_text())["push"] is None
    # the arrow: push-coloured pixels on the lid's overlay only
    from graspalign.overlay import PUSH_COLOR

    def pushed_px(name: str) -> int:
        img = cv2.imread(str(out / f"{name}.png"))
        return int(np.count_nonzero(np.all(img == np.array(PUSH_COLOR, np.uint8), axis=2)))

    assert pushed_px("lid") > 50 and pushed_px("box") == 0
    rc, _, err = run(["realign", str(tmp_path / "lid.npy"), "--push"], capsys)
    assert rc == 2 and "--push" in err[0]


def test_demo_simulation_runs_again_into_its_own_output(tmp_path, capsys):
    """A second demo continues the first one's setup-2 evaluation instead of refusing its folder."""
    pytest.importorskip("mujoco", reason="the simulated demo needs the [sim] extra")
    from graspalign.cli import _demo_sim

    assert _demo_sim(str(tmp_path)) == 0
    first = json.loads((tmp_path / "sim-setup2" / "summary.json").read_text())
    assert _demo_sim(str(tmp_path)) == 0
    again = json.loads((tmp_path / "sim-setup2" / "summary.json").read_text())
    assert again["overall"] == first["overall"] and again["overall"]["attempts"] == 12
