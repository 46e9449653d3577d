"""Depth/mask loading: round trips for every format and every refusal; atomic file writes."""

from __future__ import annotations

import json
import os
import pickle
import struct
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest

import graspalign as ga
from graspalign.camera import Camera
from graspalign.depth_io import DepthImage, load_depth, load_mask, save_depth_png, working_distance
from graspalign.errors import InputError
from graspalign.fileio import atomic_write_bytes, atomic_write_image, atomic_write_json, atomic_write_text
from graspalign.overlay import save_overlay
from graspalign.pipeline import realign_detection
from graspalign.synthetic import Box, Scene, render, top_down_pose


def _depth_m(h: int = 12, w: int = 16, seed: int = 0) -> np.ndarray:
    """Millimetre-exact depths in metres (so 16-bit round trips are exact)."""
    return np.random.default_rng(seed).integers(400, 3000, size=(h, w)).astype(np.float32) / 1000


def _raises(path: Path, *words: str, **kw) -> InputError:
    with pytest.raises(InputError) as ei:
        load_depth(path, **kw)
    msg = str(ei.value)
    assert msg.startswith(str(path)), msg
    for w in words:
        assert w.lower() in msg.lower(), msg
    return ei.value


def _png_bytes(w: int, h: int, bit: int, color: int, idat: bytes = b"") -> bytes:
    """A hand-made PNG: signature, IHDR, one IDAT and IEND with correct CRCs."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    ihdr = struct.pack(">IIBBBBB", w, h, bit, color, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")


class _Marker:
    """Unpickling this calls ``open(path, "w")``: a file appears if anyone unpickles it."""

    def __init__(self, path: str) -> None:
        self.path = path

    def __reduce__(self):
        return (open, (self.path, "w"))


# ---------------------------------------------------------------------------------------- round trips
def test_npy_float_metres_round_trip(tmp_path):
    d = _depth_m()
    for arr in (d, d[:, :, None], d.astype(np.float64), np.asfortranarray(d)):
        np.save(tmp_path / "d.npy", arr)
        img = load_depth(tmp_path / "d.npy")
        assert isinstance(img, DepthImage) and img.K is None and img.path == str(tmp_path / "d.npy")
        assert img.depth.dtype == np.float32 and img.depth.shape == d.shape
        np.testing.assert_array_equal(img.depth, d)


def test_npy_integer_units_are_scaled_by_depth_scale(tmp_path):
    units = np.array([[500, 1234], [0, 65535]], dtype=np.uint16)
    np.save(tmp_path / "d.npy", units)
    np.testing.assert_allclose(load_depth(tmp_path / "d.npy").depth, [[0.5, 1.234], [0.0, 65.535]], rtol=1e-7)
    np.testing.assert_allclose(
        load_depth(tmp_path / "d.npy", depth_scale=0.0001).depth, [[0.05, 0.1234], [0.0, 6.5535]], rtol=1e-7
    )
    np.save(tmp_path / "i.npy", np.array([[-5, 800]], dtype=np.int32))
    np.testing.assert_allclose(load_depth(tmp_path / "i.npy").depth, [[0.0, 0.8]])


def test_nan_inf_and_negative_depth_become_invalid_zero(tmp_path):
    np.save(tmp_path / "d.npy", np.array([[np.nan, np.inf, -np.inf], [-1.0, 0.0, 0.7]], dtype=np.float32))
    img = load_depth(tmp_path / "d.npy")
    np.testing.assert_array_equal(img.depth, np.array([[0, 0, 0], [0, 0, 0.7]], np.float32))
    np.testing.assert_array_equal(img.valid, [[False] * 3, [False, False, True]])


def test_npz_with_intrinsics_round_trip(tmp_path):
    d = _depth_m()
    K = np.array([[500.0, 0, 7.5], [0, 510.0, 5.5], [0, 0, 1]])
    np.savez_compressed(tmp_path / "d.npz", depth=d, K=K)
    img = load_depth(tmp_path / "d.npz")
    np.testing.assert_array_equal(img.depth, d)
    np.testing.assert_array_equal(img.K, K)
    np.savez(tmp_path / "n.npz", depth=(d * 1000).round().astype(np.uint16))
    img = load_depth(tmp_path / "n.npz")
    assert img.K is None
    np.testing.assert_allclose(img.depth, d, rtol=1e-6)


def test_png_16bit_round_trip_with_save_depth_png(tmp_path):
    d = _depth_m()
    d[0, 0] = np.nan
    d[1, 1] = -2.0
    save_depth_png(tmp_path / "d.png", d)
    raw = cv2.imread(str(tmp_path / "d.png"), cv2.IMREAD_UNCHANGED)
    assert raw.dtype == np.uint16 and raw.shape == d.shape
    assert raw[0, 0] == 0 and raw[1, 1] == 0 and raw[2, 2] == round(float(d[2, 2]) * 1000)
    img = load_depth(tmp_path / "d.png")
    expected = np.where(np.isfinite(d) & (d > 0), d, 0)
    np.testing.assert_allclose(img.depth, expected, atol=1e-7)
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


def test_png_written_by_opencv_is_scaled_by_depth_scale(tmp_path):
    units = np.array([[100, 20000], [65535, 1]], dtype=np.uint16)
    cv2.imwrite(str(tmp_path / "d.png"), units)
    np.testing.assert_allclose(
        load_depth(tmp_path / "d.png", depth_scale=1e-4).depth, [[0.01, 2.0], [6.5535, 1e-4]], rtol=1e-6
    )


def test_tiff_uint16_units_and_float32_metres(tmp_path):
    d = _depth_m()
    cv2.imwrite(str(tmp_path / "u.tif"), (d * 1000).round().astype(np.uint16))
    np.testing.assert_allclose(load_depth(tmp_path / "u.tif").depth, d, atol=1e-7)
    cv2.imwrite(str(tmp_path / "f.tiff"), d)
    np.testing.assert_array_equal(load_depth(tmp_path / "f.tiff").depth, d)


def test_extension_is_case_insensitive(tmp_path):
    np.save(tmp_path / "d.npy", _depth_m())
    os.replace(tmp_path / "d.npy", tmp_path / "D.NPY")
    assert load_depth(tmp_path / "D.NPY").depth.shape == (12, 16)


# --------------------------------------------------------------------------------------- refusals
def test_missing_file_directory_and_unknown_format_are_refused(tmp_path):
    _raises(tmp_path / "nope.npy", "no such file")
    (tmp_path / "dir.png").mkdir()
    _raises(tmp_path / "dir.png", "directory")
    (tmp_path / "d.jpg").write_bytes(b"\xff\xd8")
    _raises(tmp_path / "d.jpg", "unsupported", ".png")


def test_truncated_npy_is_refused(tmp_path):
    np.save(tmp_path / "d.npy", _depth_m(100, 100))
    raw = (tmp_path / "d.npy").read_bytes()
    (tmp_path / "t.npy").write_bytes(raw[: len(raw) - 1000])
    _raises(tmp_path / "t.npy", "truncated")
    (tmp_path / "h.npy").write_bytes(raw[:40])  # inside the header
    _raises(tmp_path / "h.npy", "npy")


def test_file_that_is_not_npy_is_refused(tmp_path):
    (tmp_path / "d.npy").write_bytes(b"hello world, not an array" * 10)
    _raises(tmp_path / "d.npy", "not a valid .npy")


def test_pickled_object_npy_is_refused_without_unpickling(tmp_path):
    control = tmp_path / "control_marker"
    pickle.loads(pickle.dumps(_Marker(str(control))))
    assert control.exists()  # the payload is live: unpickling it creates its marker file
    marker = tmp_path / "marker"
    np.save(tmp_path / "evil.npy", np.array([_Marker(str(marker))], dtype=object), allow_pickle=True)
    _raises(tmp_path / "evil.npy", "object")
    np.savez(tmp_path / "evil.npz", depth=np.array([_Marker(str(marker))], dtype=object))
    _raises(tmp_path / "evil.npz", "object")
    assert not marker.exists()


def test_huge_npy_header_is_refused_before_allocation(tmp_path):
    path = tmp_path / "huge.npy"
    with open(path, "wb") as f:
        np.lib.format.write_array_header_1_0(f, {"descr": "<f4", "fortran_order": False, "shape": (200_000, 300_000)})
        f.write(b"\x00" * 64)
    _raises(path, "max_pixels=50000000", "(200000, 300000)")
    np.save(tmp_path / "d.npy", _depth_m(100, 100))
    _raises(tmp_path / "d.npy", "max_pixels=9999", max_pixels=9999)
    assert load_depth(tmp_path / "d.npy", max_pixels=10_000).depth.shape == (100, 100)


def test_huge_npz_member_header_is_refused(tmp_path):
    import zipfile

    hdr = tmp_path / "hdr.npy"
    with open(hdr, "wb") as f:
        np.lib.format.write_array_header_1_0(f, {"descr": "<u2", "fortran_order": False, "shape": (100_000, 100_000)})
    with zipfile.ZipFile(tmp_path / "huge.npz", "w") as z:
        z.write(hdr, "depth.npy")
    _raises(tmp_path / "huge.npz", "max_pixels")


@pytest.mark.parametrize(
    ("arr", "words"),
    [
        (np.zeros((4, 5, 3), np.float32) + 1, ("2-d", "(4, 5, 3)")),
        (np.ones(7, np.float32), ("2-d",)),
        (np.zeros((0, 5), np.float32), ("empty",)),
        (np.zeros((4, 5), np.float32), ("no valid depth pixel",)),
        (np.full((4, 5), np.nan, np.float32), ("no valid depth pixel",)),
        (np.ones((4, 5), bool), ("not numeric",)),
        (np.ones((4, 5), np.complex64), ("not numeric",)),
        (np.zeros((4, 5), dtype=[("a", "<f4"), ("b", "<f4")]), ("structured",)),
    ],
)
def test_bad_npy_arrays_are_refused(tmp_path, arr, words):
    np.save(tmp_path / "d.npy", arr)
    _raises(tmp_path / "d.npy", *words)


def test_npz_without_depth_key_names_the_keys_found(tmp_path):
    np.savez(tmp_path / "d.npz", image=_depth_m(), other=np.ones(2))
    _raises(tmp_path / "d.npz", "'depth'", "image, other")


@pytest.mark.parametrize(
    ("K", "words"),
    [
        (np.eye(2), ("3x3",)),
        (np.array([[500.0, 0, 7], [0, -5.0, 5], [0, 0, 1]]), ("not a valid intrinsic",)),
        (np.array([[500.0, 0, 70], [0, 500.0, 5], [0, 0, 1]]), ("outside",)),
    ],
)
def test_npz_with_invalid_intrinsics_is_refused(tmp_path, K, words):
    np.savez(tmp_path / "d.npz", depth=_depth_m(), K=K)
    _raises(tmp_path / "d.npz", *words)


def test_truncated_and_corrupt_npz_are_refused(tmp_path):
    np.savez_compressed(tmp_path / "d.npz", depth=_depth_m(200, 200))
    raw = (tmp_path / "d.npz").read_bytes()
    (tmp_path / "t.npz").write_bytes(raw[: len(raw) // 2])
    _raises(tmp_path / "t.npz", "corrupt")
    (tmp_path / "g.npz").write_bytes(b"PK\x03\x04garbage" * 20)
    _raises(tmp_path / "g.npz", "corrupt")


def test_8bit_and_colour_png_are_refused_with_a_16bit_hint(tmp_path):
    cv2.imwrite(str(tmp_path / "g8.png"), np.full((8, 8), 100, np.uint8))
    _raises(tmp_path / "g8.png", "8-bit", "single-channel 16-bit")
    cv2.imwrite(str(tmp_path / "c16.png"), np.full((8, 8, 3), 1000, np.uint16))
    _raises(tmp_path / "c16.png", "16-bit RGB", "single-channel 16-bit")
    cv2.imwrite(str(tmp_path / "c8.png"), np.full((8, 8, 3), 10, np.uint8))
    _raises(tmp_path / "c8.png", "single-channel 16-bit")


def test_truncated_and_corrupt_png_are_refused(tmp_path):
    save_depth_png(tmp_path / "d.png", _depth_m(200, 200))
    raw = (tmp_path / "d.png").read_bytes()
    (tmp_path / "t.png").write_bytes(raw[: len(raw) // 2])
    _raises(tmp_path / "t.png", "truncated")
    (tmp_path / "bad.png").write_bytes(_png_bytes(20, 20, 16, 0, b"not zlib data"))
    _raises(tmp_path / "bad.png", "corrupt")
    (tmp_path / "sig.png").write_bytes(b"GIF89a" + b"\x00" * 100)
    _raises(tmp_path / "sig.png", "not a png")


def test_png_claiming_huge_size_is_refused_from_its_header(tmp_path):
    (tmp_path / "huge.png").write_bytes(_png_bytes(100_000, 100_000, 16, 0, zlib.compress(b"\x00" * 100)))
    _raises(tmp_path / "huge.png", "max_pixels", "(100000, 100000)")


def test_8bit_colour_and_truncated_tiff_are_refused(tmp_path):
    cv2.imwrite(str(tmp_path / "g8.tif"), np.full((8, 8), 100, np.uint8))
    _raises(tmp_path / "g8.tif", "8-bit", "single-channel")
    cv2.imwrite(str(tmp_path / "c.tif"), np.full((8, 8, 3), 1000, np.uint16))
    _raises(tmp_path / "c.tif", "3-channel")
    cv2.imwrite(str(tmp_path / "d.tif"), (_depth_m(200, 200) * 1000).astype(np.uint16))
    raw = (tmp_path / "d.tif").read_bytes()
    (tmp_path / "t.tif").write_bytes(raw[: len(raw) // 2])
    _raises(tmp_path / "t.tif", "tiff")
    (tmp_path / "x.tif").write_bytes(b"not a tiff at all")
    _raises(tmp_path / "x.tif", "not a tiff")


def test_invalid_depth_scale_is_refused(tmp_path):
    np.save(tmp_path / "d.npy", _depth_m())
    for s in (0.0, -1.0, float("nan")):
        with pytest.raises(InputError, match="depth_scale"):
            load_depth(tmp_path / "d.npy", depth_scale=s)


# ------------------------------------------------------------------------------------ save_depth_png
def test_save_depth_png_refuses_depth_beyond_16bit_range(tmp_path):
    with pytest.raises(InputError, match=r"65\.53"):
        save_depth_png(tmp_path / "d.png", np.full((2, 2), 70.0))
    assert not (tmp_path / "d.png").exists()
    with pytest.raises(InputError, match=r"\.png"):
        save_depth_png(tmp_path / "d.tif", np.ones((2, 2)))
    with pytest.raises(InputError, match="2-D"):
        save_depth_png(tmp_path / "d.png", np.ones(4))


def test_save_depth_png_rounds_to_nearest_unit(tmp_path):
    save_depth_png(tmp_path / "d.png", np.array([[0.1234, 0.12351, 0.0004]]))
    np.testing.assert_array_equal(cv2.imread(str(tmp_path / "d.png"), cv2.IMREAD_UNCHANGED), [[123, 124, 0]])


# ------------------------------------------------------------------------------------------ masks
def test_mask_from_8bit_16bit_colour_png_and_npy(tmp_path):
    m = np.zeros((6, 9), bool)
    m[1:4, 2:7] = True
    cv2.imwrite(str(tmp_path / "m8.png"), m.astype(np.uint8) * 255)
    cv2.imwrite(str(tmp_path / "m16.png"), m.astype(np.uint16) * 3)
    colour = np.zeros((6, 9, 3), np.uint8)
    colour[..., 1] = m * 7  # only the green channel is set
    cv2.imwrite(str(tmp_path / "mc.png"), colour)
    np.save(tmp_path / "m.npy", m)
    np.save(tmp_path / "mf.npy", m.astype(np.float32) * 0.5)
    for name in ("m8.png", "m16.png", "mc.png", "m.npy", "mf.npy"):
        got = load_mask(tmp_path / name, (6, 9))
        assert got.dtype == bool
        np.testing.assert_array_equal(got, m, err_msg=name)


def test_mask_of_wrong_shape_or_format_is_refused(tmp_path):
    cv2.imwrite(str(tmp_path / "m.png"), np.ones((6, 9), np.uint8))
    with pytest.raises(InputError, match=r"9x6 but the depth image is 10x6"):
        load_mask(tmp_path / "m.png", (6, 10))
    (tmp_path / "m.bmp").write_bytes(b"BM")
    with pytest.raises(InputError, match="unsupported mask format"):
        load_mask(tmp_path / "m.bmp", (6, 9))
    np.save(tmp_path / "n.npy", np.array([[np.nan, 1.0]]))
    with pytest.raises(InputError, match="NaN"):
        load_mask(tmp_path / "n.npy", (1, 2))


# ------------------------------------------------------------------------------------------ fileio
def test_atomic_write_json_keeps_order_indent_and_trailing_newline(tmp_path):
    p = atomic_write_json(tmp_path / "sub" / "dir" / "out.json", {"z": 1, "a": [1.5, "x"], "m": {"k": None}})
    text = p.read_text()
    assert text == '{\n  "z": 1,\n  "a": [\n    1.5,\n    "x"\n  ],\n  "m": {\n    "k": null\n  }\n}\n'
    assert list(json.loads(text)) == ["z", "a", "m"]


def test_atomic_write_json_refuses_nan_and_leaves_old_file(tmp_path):
    p = tmp_path / "out.json"
    p.write_text("old")
    with pytest.raises(ValueError):
        atomic_write_json(p, {"x": float("nan")})
    assert p.read_text() == "old"
    assert sorted(x.name for x in tmp_path.iterdir()) == ["out.json"]


def test_failed_replace_removes_temp_file_and_keeps_destination(tmp_path, monkeypatch):
    p = tmp_path / "out.txt"
    p.write_text("old")

    def boom(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError, match="disk full"):
        atomic_write_text(p, "new")
    assert p.read_text() == "old"
    assert sorted(x.name for x in tmp_path.iterdir()) == ["out.txt"]


def test_atomic_write_replaces_content_and_uses_default_file_mode(tmp_path):
    p = atomic_write_bytes(tmp_path / "b.bin", b"\x00\x01")
    atomic_write_bytes(p, b"\x02")
    assert p.read_bytes() == b"\x02"
    umask = os.umask(0)
    os.umask(umask)
    assert p.stat().st_mode & 0o777 == 0o666 & ~umask
    with pytest.raises(InputError, match="directory"):
        atomic_write_text(tmp_path, "x")


def test_atomic_write_image_writes_decodable_png(tmp_path):
    img = np.arange(60, dtype=np.uint8).reshape(5, 4, 3)
    atomic_write_image(tmp_path / "i.png", img)
    np.testing.assert_array_equal(cv2.imread(str(tmp_path / "i.png"), cv2.IMREAD_UNCHANGED), img)
    with pytest.raises(InputError, match="extension"):
        atomic_write_image(tmp_path / "noext", img)


# ------------------------------------------------------------------- the API takes what the loaders return
def _box_scene() -> tuple[np.ndarray, Camera]:
    """A 60 x 40 x 50 mm box (narrow side 40 mm) on a table 0.65 m below a 320x240 Kinect-like camera."""
    cam = Camera.from_fov(320, 240, 57.0)
    box = Box.on_table((0.06, 0.04, 0.05), x=0.01, y=-0.01, yaw_deg=20.0)
    return render(Scene((box,)), cam, top_down_pose(0.65)).depth, cam


def _doc(det: ga.Detection) -> dict:
    d = det.to_dict()
    d.pop("timing_ms")
    return d


def _same_realignment(a: ga.Realignment | None, b: ga.Realignment | None) -> bool:
    return (a is None) == (b is None) and (a is None or np.array_equal(a.camera_pose, b.camera_pose))


def test_detect_realign_and_grasp_loop_accept_the_depth_image_load_depth_returns(tmp_path):
    """`ga.detect(ga.load_depth(path), camera)` used to fail with 'got shape ()'. Loaded from .npy it gives the
    box grasp (40 mm across) and the same result as the array; so do realign and the loop's views."""
    z, cam = _box_scene()
    np.save(tmp_path / "d.npy", z)
    img = ga.load_depth(tmp_path / "d.npy")
    det = ga.detect(img, cam)
    assert det.best is not None and abs(det.best.width - 0.040) <= 0.006
    assert _doc(det) == _doc(ga.detect(img.depth, cam))
    assert _same_realignment(ga.realign(img, cam), ga.realign(img.depth, cam))
    assert realign_detection(img, cam).target.pixel == realign_detection(img.depth, cam).target.pixel
    loop = ga.grasp_loop(lambda pose: img, cam, centre=False)  # a view callback returning the loader's object
    assert loop.grasp is not None and abs(loop.grasp.width - 0.040) <= 0.006


def test_the_camera_stored_in_an_npz_is_used_when_none_is_given(tmp_path):
    """An .npz with K carries its camera: detect(img, None) uses it; an explicit camera wins over it."""
    z, cam = _box_scene()
    np.savez(tmp_path / "d.npz", depth=z, K=cam.K)
    img = ga.load_depth(tmp_path / "d.npz")
    assert img.camera == cam
    det = ga.detect(img, None)
    assert det.best is not None and abs(det.best.width - 0.040) <= 0.006
    assert _doc(det) == _doc(ga.detect(z, cam)) == _doc(ga.detect(img))  # the camera argument may be left out
    assert _same_realignment(ga.realign(img, None), ga.realign(z, cam))
    assert _same_realignment(ga.realign(img), ga.realign(z, cam))
    with pytest.raises(InputError, match="camera is None"):  # an array carries no intrinsics
        ga.detect(z)
    other = Camera.from_fov(320, 240, 70.0)  # a wider lens: each pixel spans more, the box measures 52 mm
    assert abs(ga.detect(img, other).best.width - 0.040 * cam.fx / other.fx) <= 0.006


def test_a_skewed_stored_K_is_refused_as_a_camera(tmp_path):
    K = np.array([[300.0, 2.0, 159.5], [0.0, 300.0, 119.5], [0.0, 0.0, 1.0]])
    np.savez(tmp_path / "s.npz", depth=np.full((240, 320), 0.6, np.float32), K=K)
    img = ga.load_depth(tmp_path / "s.npz")
    with pytest.raises(InputError, match="skew"):
        ga.detect(img, None)


@pytest.mark.parametrize(
    ("depth", "camera", "words"),
    [
        ("depth.npy", "cam", ("file path (str)", "load_depth")),
        (Path("depth.npy"), "cam", ("file path (pathlib.PosixPath", "load_depth")),
        (b"depth.npy", "cam", ("file path (bytes)",)),
        (None, "cam", ("got NoneType", "numpy array", "DepthImage")),
        ({"depth": 1}, "cam", ("got dict", "numpy array", "DepthImage")),
        (object(), "cam", ("got object",)),
        ("array", None, ("camera is None", "graspalign.Camera")),
        ("array", "cam.json", ("camera must be a graspalign.Camera", "got str")),
        ("array", {"fx": 300}, ("got dict",)),
        ("image", None, ("carries no intrinsics",)),
    ],
)
def test_a_wrong_type_names_the_type_received_and_what_is_accepted(tmp_path, depth, camera, words):
    z, cam = _box_scene()
    np.save(tmp_path / "d.npy", z)
    depth = (
        {"array": z, "image": load_depth(tmp_path / "d.npy")}.get(depth, depth)
        if isinstance(depth, str) and depth in ("array", "image")
        else depth
    )
    camera = cam if camera == "cam" else camera
    for fn in (ga.detect, ga.realign, realign_detection):
        with pytest.raises(InputError) as ei:
            fn(depth, camera)
        msg = str(ei.value)
        assert msg.startswith(f"{fn.__name__}: ") and "\n" not in msg, msg
        for w in words:
            assert w in msg, msg


def test_grasp_loop_names_a_view_that_is_not_callable_and_a_camera_of_the_wrong_type():
    z, cam = _box_scene()
    with pytest.raises(InputError, match=r"view must be a callable view\(pose\) -> depth.*got numpy\.ndarray"):
        ga.grasp_loop(z, cam)
    with pytest.raises(InputError, match=r"camera must be a graspalign\.Camera.*got NoneType"):
        ga.grasp_loop(lambda pose: z, None)


def test_working_distance_is_pipeline_max_depth_aware():
    """The footprint check's notion of a valid pixel is the pipeline's (farther than MAX_DEPTH is invalid)."""
    from graspalign import depth_io, pipeline

    assert depth_io._MAX_VALID_DEPTH == pipeline.MAX_DEPTH
    z = np.full((64, 64), 0.5)
    z[:40] = pipeline.MAX_DEPTH * 2  # most pixels beyond the limit: invalid, not the working distance
    assert working_distance(z) == 0.5
    z = np.zeros((100, 100))
    z[1, 1] = 0.7  # off the sampled grid (every 4th row and column): the whole image is used
    assert working_distance(z) == pytest.approx(0.7)
    assert working_distance(np.zeros((5, 5))) is None


# ------------------------------------------------------------------------- API writers never replace inputs
def test_save_overlay_and_save_depth_png_refuse_the_file_the_depth_came_from(tmp_path):
    z, cam = _box_scene()
    save_depth_png(tmp_path / "d.png", z)
    before = (tmp_path / "d.png").read_bytes()
    img = load_depth(tmp_path / "d.png")
    det = ga.detect(img, cam)
    (tmp_path / "link.png").symlink_to(tmp_path / "d.png")
    os.link(tmp_path / "d.png", tmp_path / "hard.png")
    for target in ("d.png", "link.png", "hard.png"):
        with pytest.raises(InputError, match="would overwrite an input file"):
            save_overlay(tmp_path / target, img, det, cam)
        with pytest.raises(InputError, match="would overwrite an input file"):
            save_depth_png(tmp_path / target, img)
    assert (tmp_path / "d.png").read_bytes() == before
    assert (tmp_path / "hard.png").read_bytes() == before and (tmp_path / "link.png").is_symlink()
    assert cv2.imread(str(save_overlay(tmp_path / "o.png", img, det, cam, scale=1))).shape == (240, 320, 3)
    assert np.array_equal(load_depth(save_depth_png(tmp_path / "copy.png", img)).depth, img.depth)


def test_atomic_writers_refuse_a_protected_path_before_writing(tmp_path):
    src = tmp_path / "in.json"
    src.write_text('{"keep": true}\n')
    os.link(src, tmp_path / "alias.json")
    (tmp_path / "sub").mkdir()
    writers = (
        lambda p: atomic_write_json(p, {"a": 1}, protect=[src]),
        lambda p: atomic_write_text(p, "x", protect=[src]),
        lambda p: atomic_write_bytes(p, b"x", protect=[src]),
        lambda p: atomic_write_image(p, np.zeros((2, 2), np.uint8), params=None, protect=[src]),
    )
    for dst in (src, tmp_path / "alias.json", tmp_path / "sub" / ".." / "in.json"):
        for write in writers:
            with pytest.raises(InputError, match="would overwrite an input"):
                write(dst)
    assert src.read_text() == '{"keep": true}\n'
    assert sorted(p.name for p in tmp_path.iterdir()) == ["alias.json", "in.json", "sub"]  # no temp file
    atomic_write_json(tmp_path / "out.json", {"a": 1}, protect=[src])
    assert json.loads((tmp_path / "out.json").read_text()) == {"a": 1}
