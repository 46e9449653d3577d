"""Camera model and intrinsics files: layouts, refusals, projection geometry."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from graspalign.camera import FOOTPRINT_RANGE, Camera, check_footprint, load_camera
from graspalign.errors import InputError

# ../shared next to the repository (tests/ -> repository -> its parent)
SHARED = Path(__file__).resolve().parents[1] / ".." / "shared"
PRIMESENSE = SHARED / "data" / "real" / "gqcnn-primesense" / "primesense.intr"


def _write(tmp_path: Path, obj: object, name: str = "cam.json") -> Path:
    p = tmp_path / name
    p.write_text(obj if isinstance(obj, str) else json.dumps(obj))
    return p


def _refused(path: Path, *words: str, prefixed: bool = True) -> None:
    with pytest.raises(InputError) as ei:
        load_camera(path)
    msg = str(ei.value)
    if prefixed:
        assert msg.startswith(str(path)), msg
    for w in words:
        assert w.lower() in msg.lower(), msg


# ------------------------------------------------------------------------------------------ layouts
def test_open3d_layout_reads_column_major_matrix(tmp_path):
    # Column-major: fx, 0, 0, 0, fy, 0, cx, cy, 1. Distinct values catch a row-major reading.
    p = _write(tmp_path, {"width": 640, "height": 480, "intrinsic_matrix": [580.0, 0, 0, 0, 590.0, 0, 315.0, 245.0, 1]})
    cam = load_camera(p)
    assert (cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy) == (640, 480, 580.0, 590.0, 315.0, 245.0)


def test_open3d_row_major_matrix_is_refused_as_not_pinhole(tmp_path):
    p = _write(tmp_path, {"width": 640, "height": 480, "intrinsic_matrix": [580.0, 0, 315.0, 0, 590.0, 245.0, 0, 0, 1]})
    _refused(p, "pinhole")


def test_plain_layout(tmp_path):
    cam = load_camera(_write(tmp_path, {"fx": 500, "fy": 501.5, "cx": 100.25, "cy": 80, "width": 200, "height": 160}))
    assert cam == Camera(200, 160, 500.0, 501.5, 100.25, 80.0)


def test_gqcnn_intr_layout_inline(tmp_path):
    p = _write(
        tmp_path,
        {
            "_fx": 525.0,
            "_fy": 526.0,
            "_cx": 319.5,
            "_cy": 239.5,
            "_width": 640,
            "_height": 480,
            "_skew": 0.0,
            "_frame": "primesense_overhead",
        },
        "cam.intr",
    )
    assert load_camera(p) == Camera(640, 480, 525.0, 526.0, 319.5, 239.5)


@pytest.mark.skipif(not PRIMESENSE.exists(), reason=f"{PRIMESENSE} not present (shared gqcnn data)")
def test_gqcnn_primesense_intr_file():
    raw = json.loads(PRIMESENSE.read_text())
    cam = load_camera(PRIMESENSE)
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == (raw["_fx"], raw["_fy"], raw["_cx"], raw["_cy"])
    assert (cam.width, cam.height) == (raw["_width"], raw["_height"])


# ----------------------------------------------------------------------------------------- refusals
def test_bad_json_is_refused(tmp_path):
    _refused(_write(tmp_path, '{"fx": 500,'), "not valid json")
    _refused(_write(tmp_path, "[1, 2, 3]"), "json object")
    (tmp_path / "bin.json").write_bytes(b"\xff\xfe\x00garbage")
    _refused(tmp_path / "bin.json", "not valid json")


def test_missing_file_and_directory_are_refused(tmp_path):
    _refused(tmp_path / "none.json", "cannot read")
    _refused(tmp_path, "directory")


PLAIN = {"fx": 500.0, "fy": 500.0, "cx": 99.5, "cy": 79.5, "width": 200, "height": 160}


@pytest.mark.parametrize("key", sorted(PLAIN))
def test_missing_key_is_named(tmp_path, key):
    d = {k: v for k, v in PLAIN.items() if k != key}
    d["fx" if key != "fx" else "fy"] = 500.0
    if key == "fx":  # without fx the layout is unknown
        _refused(_write(tmp_path, d), "unknown intrinsics layout")
    else:
        _refused(_write(tmp_path, d), f"'{key}'")


# ``prefixed``: parse errors name the file; range errors come from Camera(), which does not know it.
@pytest.mark.parametrize(
    ("key", "value", "words", "prefixed"),
    [
        ("fx", "500", ("'fx'", "number"), True),
        ("cy", None, ("'cy'", "number"), True),
        ("fy", True, ("'fy'", "number"), True),
        ("width", 200.5, ("'width'", "integer"), True),
        ("fx", -500.0, ("focal lengths must be positive",), False),
        ("fy", 0.0, ("focal lengths must be positive",), False),
        ("cx", 250.0, ("outside",), False),
        ("cy", -3.0, ("outside",), False),
        ("height", 0, ("positive",), False),
    ],
)
def test_invalid_values_are_refused(tmp_path, key, value, words, prefixed):
    _refused(_write(tmp_path, {**PLAIN, key: value}), *words, prefixed=prefixed)


def test_nan_focal_length_is_refused():
    with pytest.raises(InputError, match="finite"):
        Camera(640, 480, float("nan"), 500.0, 319.5, 239.5)


def test_unknown_layout_and_short_matrix_are_refused(tmp_path):
    _refused(_write(tmp_path, {"focal": 500}), "unknown intrinsics layout")
    _refused(_write(tmp_path, {"width": 4, "height": 4, "intrinsic_matrix": [1.0] * 8}), "9 numbers")


def test_oversized_file_is_refused(tmp_path):
    _refused(_write(tmp_path, json.dumps({**PLAIN, "pad": "x" * 1_100_000})), "larger than 1 MB")


# ---------------------------------------------------------------------------------------- geometry
def test_from_fov_gives_kinect_focal_length():
    cam = Camera.from_fov(640, 480, 57)
    assert cam.fx == pytest.approx(589.37, abs=0.005)
    assert cam.fx == pytest.approx(320 / math.tan(math.radians(28.5)))
    assert cam.fy == cam.fx and (cam.cx, cam.cy) == (319.5, 239.5)
    assert cam.fov_x_deg == pytest.approx(57.0)
    assert Camera.from_fov(640, 480, 57, 43).fy == pytest.approx(240 / math.tan(math.radians(21.5)))


def test_backproject_and_project_round_trip():
    cam = Camera(640, 480, 580.0, 590.0, 315.0, 245.0)
    rng = np.random.default_rng(1)
    u, v = rng.uniform(0, 640, 50), rng.uniform(0, 480, 50)
    z = rng.uniform(0.3, 3.0, 50)
    p = cam.backproject_pixels(u, v, z)
    np.testing.assert_allclose(p[:, 2], z)
    np.testing.assert_allclose(cam.project(p), np.stack([u, v], axis=1), atol=1e-9)


def test_backproject_known_pixels():
    cam = Camera(640, 480, 500.0, 400.0, 320.0, 240.0)
    depth = np.zeros((480, 640))
    depth[240, 320] = 2.0  # principal point: on the optical axis
    depth[240, 820 - 320] = 1.0  # 180 px right at 1 m: x = 180 / 500 m
    depth[40, 320] = 1.5  # 200 px up at 1.5 m: y = -200 / 400 * 1.5 m
    pts = cam.backproject(depth)
    assert pts.shape == (480, 640, 3)
    np.testing.assert_allclose(pts[240, 320], [0, 0, 2.0])
    np.testing.assert_allclose(pts[240, 500], [0.36, 0, 1.0])
    np.testing.assert_allclose(pts[40, 320], [0, -0.75, 1.5])
    with pytest.raises(InputError, match="640x480"):
        cam.backproject(np.ones((10, 10)))


def test_scaled_half_maps_pixel_centres_to_block_centres():
    cam = Camera.from_fov(640, 480, 57)
    half = cam.scaled(0.5)
    assert (half.width, half.height) == (320, 240)
    # Half-res pixel (i, j) covers full-res pixels 2i..2i+1: its centre is the full-res point 2i + 0.5.
    rng = np.random.default_rng(2)
    pts = cam.backproject_pixels(rng.uniform(0, 639, 30), rng.uniform(0, 479, 30), rng.uniform(0.5, 2, 30))
    full = cam.project(pts)
    np.testing.assert_allclose(half.project(pts), (full - 0.5) / 2, atol=1e-9)
    for (uf, vf), (uh, vh) in [
        ((0.5, 0.5), (0, 0)),
        ((638.5, 478.5), (319, 239)),
        ((cam.cx, cam.cy), (half.cx, half.cy)),
    ]:
        p = cam.backproject_pixels(np.array([uf]), np.array([vf]), np.array([1.0]))
        np.testing.assert_allclose(half.project(p)[0], [uh, vh], atol=1e-9)
    assert half.fov_x_deg == pytest.approx(57.0)


def test_pixel_size_at_depth():
    cam = Camera(640, 480, 500.0, 500.0, 319.5, 239.5)
    assert cam.pixel_size(1.0) == pytest.approx(0.002)


def test_backproject_pixel_is_backproject_pixels_of_scalars() -> None:
    """The scalar fast path gives the array method's bits (pixels, float32 and float64 depths)."""
    rng = np.random.default_rng(0)
    for _ in range(500):
        cam = Camera(640, 480, *rng.uniform(100, 1000, 2), rng.uniform(0, 639), rng.uniform(0, 479))
        u, v = int(rng.integers(0, 640)), int(rng.integers(0, 480))
        for z in (np.float32(rng.uniform(0.1, 5)), float(rng.uniform(0.1, 5))):
            want = cam.backproject_pixels(u, v, z)
            got = cam.backproject_pixel(u, v, z)
            assert got.shape == want.shape == (3,)
            np.testing.assert_array_equal(got.view(np.uint64), want.view(np.uint64))


# ----------------------------------------------------------------------------- pixel footprint (usable)
def test_footprint_bounds_are_one_micrometre_and_fifty_millimetres_per_pixel():
    """A 640x480 camera with fx = fy = 500: one pixel spans z / 500 at depth z. Exactly at either bound it is
    accepted; a relative 1e-12 beyond, refused with the footprint, the distance and the usable range in the message."""
    cam = Camera(640, 480, 500.0, 500.0, 319.5, 239.5)
    assert FOOTPRINT_RANGE == (1e-6, 0.05)
    check_footprint(cam, 0.5)  # 1 mm: a Kinect at half a metre
    check_footprint(cam, 500 * 1e-6)  # 1 um
    check_footprint(cam, 500 * 0.05)  # 50 mm
    for z in (500 * 1e-6 * (1 - 1e-12), 500 * 0.05 * (1 + 1e-12)):
        with pytest.raises(InputError, match=r"pixel footprint .* working distance .* usable: 1e-06 to 0.05 m"):
            check_footprint(cam, z)


@pytest.mark.parametrize("fx", [5e-324, 1e-300, 1e-30, 1e-3, 1.0, 1e7, 1e30, 1e300])
def test_absurd_focal_length_is_refused_at_a_half_metre(fx):
    cam = Camera(640, 480, fx, fx, 319.5, 239.5)
    with pytest.raises(InputError, match="footprint"):
        check_footprint(cam, 0.5)


def test_one_axis_outside_the_range_is_enough_to_refuse():
    """fx fine (1 mm pixels at 0.5 m), fy a million times longer: 1 nm along y."""
    with pytest.raises(InputError, match=r"fy=5e\+08"):
        check_footprint(Camera(640, 480, 500.0, 5e8, 319.5, 239.5), 0.5)


@pytest.mark.skipif(not PRIMESENSE.exists(), reason=f"{PRIMESENSE} not present (shared gqcnn data)")
def test_primesense_intrinsics_are_usable_at_table_distance_but_not_for_depth_in_micrometres():
    cam = load_camera(PRIMESENSE)
    check_footprint(cam, 0.7)  # the gqcnn frames' table is ~0.7 m away: ~1.3 mm pixels
    with pytest.raises(InputError, match="footprint"):
        check_footprint(cam, 0.7e-3 * 1e-3)  # a millimetre reading taken as metres twice over: 0.7 um away
