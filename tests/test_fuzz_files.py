"""Hostile files: fuzzed loaders (``load_depth``, ``load_mask``, ``load_camera``, ``load_gripper``), bad files
through the ``graspalign`` command, and outputs that stay whole when writing fails.

Loaders (hypothesis, derandomised; ``GRASPALIGN_FUZZ=deep`` for 10x fresh examples): valid files of every
format mutated byte-wise (bit flips, truncation, insertion, deletion, header fields overwritten with huge
sizes), random arrays of every dtype saved as ``.npy`` (object arrays pickled), random JSON documents in the
three intrinsics layouts and as gripper files. Each load returns data satisfying the documented contract or
raises :class:`~graspalign.errors.InputError` whose one-line message starts with the file's path; nothing
else, no warning, within a time bound.

Command line: every kind of bad file next to a good one gives exactly one stderr line (captured at the file
descriptor, so C libraries printing to fd 2 count), exit code 2, and the good input's result.

Atomic outputs: when the rename (or the fsync) of an output fails, no partial or temporary file is left
and an older output keeps its bytes.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import pickle
import shutil
import socket
import struct
import subprocess
import sys
import tempfile
import time
import warnings
import zipfile
import zlib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from _fuzz import call, time_bound  # the shared harness (tests/_fuzz.py)
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import graspalign as ga
from graspalign.cli import main
from graspalign.errors import InputError
from graspalign.synthetic import Box, DepthNoise, Scene, render, top_down_pose

settings.register_profile(
    "graspalign-files-ci",
    deadline=None,
    database=None,
    derandomize=True,
    print_blob=True,
    suppress_health_check=(
        HealthCheck.too_slow,
        HealthCheck.data_too_large,
        HealthCheck.filter_too_much,
        HealthCheck.function_scoped_fixture,
    ),
)
settings.register_profile(
    "graspalign-files-deep", parent=settings.get_profile("graspalign-files-ci"), derandomize=False
)
_DEEP = os.environ.get("GRASPALIGN_FUZZ", "") == "deep"
_PROFILE = settings.get_profile("graspalign-files-deep" if _DEEP else "graspalign-files-ci")


def fuzz(max_examples: int) -> settings:
    return settings(_PROFILE, max_examples=max_examples * (10 if _DEEP else 1))


def assert_refused(exc: InputError | None, path: Path, *words: str) -> None:
    """Refused with one line that starts with the path and (if given) contains one of ``words``."""
    assert exc is not None, f"{path}: accepted"
    msg = str(exc)
    assert "\n" not in msg and msg.startswith(str(path)), msg
    if words:
        assert any(w.lower() in msg.lower() for w in words), f"{msg!r} names none of {words}"


class _Marker:
    """Unpickling this calls ``open(path, "w")``: a file appears if anyone unpickles it."""

    def __init__(self, path: str) -> None:
        self.path = path

    def __reduce__(self) -> tuple[Any, tuple[str, str]]:
        return (open, (self.path, "w"))


# ----------------------------------------------------------------------------------- fuzzed depth files
_RNG = np.random.default_rng(0)
_Z = (_RNG.integers(400, 3000, size=(12, 17)) / 1000).astype(np.float32)  # mm-exact metres
_K = np.array([[20.0, 0.0, 8.0], [0.0, 20.0, 5.5], [0.0, 0.0, 1.0]])
MAX_PIXELS = 100_000  # keeps what a mutated header may legitimately allocate small


def _npy(a: np.ndarray, **kw: Any) -> bytes:
    b = io.BytesIO()
    np.save(b, a, **kw)
    return b.getvalue()


def _npz(compressed: bool, **arrays: np.ndarray) -> bytes:
    b = io.BytesIO()
    (np.savez_compressed if compressed else np.savez)(b, **arrays)
    return b.getvalue()


def _encoded(ext: str, img: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(ext, img)
    assert ok
    return buf.tobytes()


VALID_FILES: dict[str, list[bytes]] = {
    ".npy": [
        _npy(_Z),
        _npy((_Z * 1000).astype(np.uint16)),
        _npy(_Z.astype(np.float64)),
        _npy(np.asfortranarray(_Z)),
        _npy(_Z[..., None]),
        _npy((_Z * 1000).astype(">i4")),
    ],
    ".npz": [_npz(False, depth=_Z, K=_K), _npz(True, depth=_Z, K=_K), _npz(True, depth=(_Z * 1000).astype(np.uint16))],
    ".png": [_encoded(".png", (_Z * 1000).astype(np.uint16))],
    ".tif": [_encoded(".tif", (_Z * 1000).astype(np.uint16)), _encoded(".tif", _Z)],
}


@st.composite
def mutated_files(draw: st.DrawFn, files: dict[str, list[bytes]]) -> tuple[str, bytes]:
    """``(extension, bytes)``: a valid file with up to 6 byte-level mutations."""
    ext = draw(st.sampled_from(sorted(files)))
    b = bytearray(draw(st.sampled_from(files[ext])))
    for _ in range(draw(st.integers(0, 6))):
        if not b:
            break
        kind = draw(st.sampled_from(["flip", "set", "truncate", "insert", "delete", "huge"]))
        i = draw(st.integers(0, len(b) - 1))
        if kind == "flip":
            b[i] ^= 1 << draw(st.integers(0, 7))
        elif kind == "set":
            b[i] = draw(st.sampled_from([0x00, 0xFF, 0x7F, 0x80, ord("("), ord("["), ord("'")]))
        elif kind == "truncate":
            b = b[:i]
        elif kind == "insert":
            b[i:i] = draw(st.binary(min_size=1, max_size=8))
        elif kind == "delete":
            del b[i : i + draw(st.integers(1, 16))]
        else:  # a 4-byte big- or little-endian size field claiming ~2 billion
            b[i : i + 4] = draw(st.sampled_from([b"\x7f\xff\xff\xff", b"\xff\xff\xff\x7f", b"\x00\x01\x00\x00"]))
    return ext, bytes(b)


def check_depth_image(img: ga.DepthImage, path: Path) -> None:
    """The documented result: float32 ``(H, W)`` metres, finite, >= 0, some pixel valid, within the pixel
    limit; a ``K`` only from ``.npz``, with positive focal lengths and last row 0 0 1."""
    d = img.depth
    assert d.dtype == np.float32 and d.ndim == 2 and d.size <= MAX_PIXELS
    assert np.all(np.isfinite(d)) and np.all(d >= 0) and np.any(d > 0)
    if img.K is not None:
        assert path.suffix == ".npz" and img.K.shape == (3, 3) and np.all(np.isfinite(img.K))
        assert img.K[0, 0] > 0 and img.K[1, 1] > 0
        np.testing.assert_array_equal(img.K[2], [0.0, 0.0, 1.0])


@fuzz(700)
@given(mutated_files(VALID_FILES))
def test_load_depth_of_a_mutated_file_returns_valid_depth_or_input_error(
    tmp_path_factory: pytest.TempPathFactory, f: tuple[str, bytes]
) -> None:
    ext, data = f
    path = tmp_path_factory.getbasetemp() / f"mutated{ext}"
    path.write_bytes(data)
    img, exc = call(ga.load_depth, path, max_pixels=MAX_PIXELS)
    if exc is not None:
        assert_refused(exc, path)
    else:
        check_depth_image(img, path)


_DTYPES = [
    "float16",
    "float32",
    "float64",
    ">f8",
    "uint8",
    "uint16",
    "int16",
    "int32",
    "int64",
    "uint64",
    "bool",
    "complex64",
    "object",
    "datetime64[s]",
    "U3",
    "S2",
    "V4",
    "structured",
]


@st.composite
def npy_arrays(draw: st.DrawFn) -> np.ndarray:
    """An array of any dtype and (almost) any shape with extreme values, as ``np.save`` would store it."""
    shape = draw(
        st.sampled_from(
            [(), (0,), (5,), (0, 4), (1, 1), (1, 7), (7, 1), (3, 4), (3, 4, 1), (3, 4, 3), (2, 3, 4, 1), (20, 30)]
        )
    )
    dtype = draw(st.sampled_from(_DTYPES))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    vals = rng.choice([0.0, 0.6, 1.5, -1.0, np.nan, np.inf, 1e-40, 1e39, 700.0, 65535.0], size=shape)
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if dtype == "structured":
            a = np.zeros(shape, dtype=[("z", "<f4"), ("c", "<u1")])
        elif dtype == "object":
            a = np.empty(shape, dtype=object)
            a.flat[:] = [float(v) for v in vals.flat] if vals.size else []
        elif dtype.startswith(("U", "S", "V", "datetime")):
            a = np.zeros(shape, dtype=dtype)
        elif np.dtype(dtype).kind in "iu":
            info = np.iinfo(dtype)
            a = np.clip(np.nan_to_num(vals, nan=0, posinf=info.max, neginf=info.min), info.min, info.max).astype(dtype)
        else:
            a = vals.astype(dtype)
    return a


def expected_depth(a: np.ndarray, scale: float) -> tuple[np.ndarray | None, set[str]]:
    """The documented ``load_depth`` of an array saved as ``.npy``: float = metres, integers times
    ``scale``, NaN/inf/<= 0 -> 0; refused: non-numeric or structured dtypes (objects never unpickled),
    shapes other than non-empty ``(H, W)``/``(H, W, 1)``, no valid pixel. Returns (depth, problem words)."""
    problems = set()
    if a.dtype.hasobject:
        problems.add("object")
    elif a.dtype.names is not None or a.dtype.kind not in "fiu":
        problems |= {"dtype", "numeric", "structured"}
    b = a[..., 0] if a.ndim == 3 and a.shape[2] == 1 else a
    if b.ndim != 2:
        problems.add("2-d")
    elif b.size == 0:
        problems.add("empty")
    if problems:
        return None, problems
    with np.errstate(all="ignore"):
        d = b.astype(np.float32) if b.dtype.kind == "f" else (b.astype(np.float64) * scale).astype(np.float32)
    d = np.where(np.isfinite(d) & (d > 0), d, np.float32(0))
    if not (d > 0).any():
        return None, {"no valid depth"}
    return d, set()


@fuzz(400)
@given(a=npy_arrays(), scale=st.sampled_from([0.001, 0.0001, 1.0]))
def test_load_depth_of_any_npy_array_follows_the_documented_conversion(
    tmp_path_factory: pytest.TempPathFactory, a: np.ndarray, scale: float
) -> None:
    path = tmp_path_factory.getbasetemp() / "array.npy"
    marker = tmp_path_factory.getbasetemp() / "unpickled"
    if a.dtype.hasobject and a.size:
        a = a.copy()
        a.flat[0] = _Marker(str(marker))  # anyone unpickling this creates the marker file
    path.write_bytes(_npy(a, allow_pickle=True))
    img, exc = call(ga.load_depth, path, depth_scale=scale, max_pixels=MAX_PIXELS)
    assert not marker.exists(), "the .npy was unpickled"
    want, problems = expected_depth(a, scale)
    if want is None:
        assert_refused(exc, path, *problems)
        return
    assert exc is None, f"valid array refused: {exc}"
    np.testing.assert_array_equal(img.depth, want)


# ------------------------------------------------------------------------------------ fuzzed mask files
_M = _RNG.random((9, 11)) < 0.5
MASK_FILES: dict[str, list[bytes]] = {
    ".png": [
        _encoded(".png", _M.astype(np.uint8) * 255),
        _encoded(".png", _M.astype(np.uint16) * 7),
        _encoded(".png", np.stack([_M, ~_M, _M], -1).astype(np.uint8) * 200),
    ],
    ".npy": [_npy(_M), _npy(_M.astype(np.float32)), _npy(_M[..., None].astype(np.uint8))],
}


@fuzz(400)
@given(f=mutated_files(MASK_FILES), shape=st.sampled_from([(9, 11), (9, 11), (11, 9), (1, 1)]))
def test_load_mask_of_a_mutated_file_returns_a_bool_mask_of_the_shape_or_input_error(
    tmp_path_factory: pytest.TempPathFactory, f: tuple[str, bytes], shape: tuple[int, int]
) -> None:
    ext, data = f
    path = tmp_path_factory.getbasetemp() / f"mask{ext}"
    path.write_bytes(data)
    m, exc = call(ga.load_mask, path, shape, max_pixels=MAX_PIXELS)
    if exc is not None:
        assert_refused(exc, path)
        return
    assert m.dtype == bool and m.shape == shape
    if data in MASK_FILES[ext] and shape == _M.shape:  # unmutated: the stored mask, whatever its encoding
        np.testing.assert_array_equal(m, _M if ext == ".npy" or data != MASK_FILES[".png"][2] else np.ones_like(_M))


# ---------------------------------------------------------------------------------- fuzzed intrinsics
_JSON_SCALARS = st.one_of(
    st.integers(-5, 2000),
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(-1, 1000),
    st.booleans(),
    st.none(),
    st.text(max_size=3),
    st.sampled_from([10**30, 10**400, 1e308, -0.0]),
)
_JSON = st.recursive(
    _JSON_SCALARS,
    lambda kids: st.lists(kids, max_size=4) | st.dictionaries(st.text(max_size=3), kids, max_size=3),
    max_leaves=8,
)
_PLAIN = ("fx", "fy", "cx", "cy", "width", "height")
_GQCNN = ("_fx", "_fy", "_cx", "_cy", "_width", "_height")


@st.composite
def intrinsics_docs(draw: st.DrawFn) -> Any:
    """A JSON document: one of the three layouts with plausible, extreme or wrong-typed values (fields
    sometimes missing, extra keys sometimes present), or any JSON at all."""
    layout = draw(st.sampled_from(["plain", "gqcnn", "open3d", "plain", "open3d", "any"]))
    if layout == "any":
        return draw(_JSON)
    w, h = draw(st.sampled_from([(640, 480), (64, 48), (1, 1)]))
    good = {"fx": w * 0.9, "fy": w * 0.9, "cx": (w - 1) / 2, "cy": (h - 1) / 2, "width": w, "height": h}
    keys = _GQCNN if layout == "gqcnn" else _PLAIN
    doc: dict[str, Any] = {k: good[k.lstrip("_")] for k in keys}
    for k in draw(st.lists(st.sampled_from(keys), max_size=3)):
        doc[k] = draw(st.one_of(_JSON_SCALARS, st.floats(-10, 2000), st.lists(_JSON_SCALARS, max_size=2)))
    for k in draw(st.lists(st.sampled_from(keys), max_size=1)):
        doc.pop(k, None)
    if layout == "open3d":
        m = [doc.pop("fx", 1.0), 0.0, 0.0, 0.0, doc.pop("fy", 1.0), 0.0, doc.pop("cx", 0.0), doc.pop("cy", 0.0), 1.0]
        if draw(st.booleans()):
            m[draw(st.integers(0, 8))] = draw(_JSON_SCALARS)
        doc["intrinsic_matrix"] = m if draw(st.integers(0, 9)) else m[: draw(st.integers(0, 8))]
    if draw(st.booleans()):
        doc[draw(st.text(max_size=4))] = draw(_JSON_SCALARS)
    return doc


def _real(x: Any) -> bool:
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        return False
    try:
        return math.isfinite(float(x))
    except OverflowError:
        return False


def expected_camera(doc: Any) -> tuple[float, ...] | None:
    """``(w, h, fx, fy, cx, cy)`` the documented ``load_camera`` gives for a JSON document, or ``None``
    when it must be refused: the Open3D matrix is column-major ``[fx 0 0 0 fy 0 cx cy 1]`` (no skew), sizes
    are integral numbers, all values finite numbers (not booleans), then the Camera contract."""
    if not isinstance(doc, dict):
        return None
    if "intrinsic_matrix" in doc:
        m = doc["intrinsic_matrix"]
        if not (isinstance(m, list) and len(m) == 9 and all(_real(x) for x in m)):
            return None
        if any(abs(m[i]) > 1e-9 for i in (1, 2, 3, 5)) or abs(m[8] - 1.0) > 1e-9:
            return None
        vals = [doc.get("width"), doc.get("height"), m[0], m[4], m[6], m[7]]
    elif "_fx" in doc:
        vals = [doc.get(k) for k in _GQCNN[4:] + _GQCNN[:4]]
    elif "fx" in doc:
        vals = [doc.get(k) for k in _PLAIN[4:] + _PLAIN[:4]]
    else:
        return None
    if not all(_real(v) for v in vals) or any(not float(v).is_integer() for v in vals[:2]):
        return None
    w, h, fx, fy, cx, cy = (float(v) for v in vals)
    if w > 100_000 or h > 100_000:  # documented plausibility limit per side
        return None
    if w < 1 or h < 1 or fx <= 0 or fy <= 0 or not (-0.5 <= cx <= w - 0.5 and -0.5 <= cy <= h - 0.5):
        return None
    return w, h, fx, fy, cx, cy


@fuzz(500)
@given(doc=intrinsics_docs())
def test_load_camera_of_any_json_document_follows_the_documented_layouts(
    tmp_path_factory: pytest.TempPathFactory, doc: Any
) -> None:
    path = tmp_path_factory.getbasetemp() / "camera.json"
    path.write_text(json.dumps(doc), encoding="utf-8")
    cam, exc = call(ga.load_camera, path)
    want = expected_camera(doc)
    if want is None:
        assert_refused(exc, path)
        return
    assert exc is None, f"valid intrinsics refused: {exc}"
    assert (cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy) == want


@fuzz(200)
@given(
    data=st.one_of(
        st.binary(max_size=64),
        mutated_files({".json": [json.dumps(ga.Camera.from_fov(64, 48, 57).to_dict()).encode()]}).map(lambda f: f[1]),
    )
)
def test_load_camera_of_random_or_mutated_bytes_is_a_camera_or_input_error(
    tmp_path_factory: pytest.TempPathFactory, data: bytes
) -> None:
    path = tmp_path_factory.getbasetemp() / "bytes.json"
    path.write_bytes(data)
    cam, exc = call(ga.load_camera, path)
    if exc is not None:
        assert_refused(exc, path)
    else:
        assert isinstance(cam, ga.Camera)


# ------------------------------------------------------------------------------------ fuzzed grippers
_FIELDS = ("max_opening", "finger_width", "finger_thickness", "finger_depth", "min_depth", "clearance", "max_force")
_REQUIRED = ("max_opening", "finger_width", "finger_thickness", "finger_depth")
_GOOD = {"max_opening": 0.08, "finger_width": 0.02, "finger_thickness": 0.01, "finger_depth": 0.04}


@st.composite
def gripper_docs(draw: st.DrawFn) -> Any:
    if draw(st.integers(0, 9)) == 0:
        return draw(_JSON)
    doc: dict[str, Any] = dict(_GOOD)
    for k in draw(st.lists(st.sampled_from(_FIELDS), max_size=3)):
        doc[k] = draw(st.one_of(st.floats(0, 0.3), st.floats(-0.1, 2), _JSON_SCALARS))
    for k in draw(st.lists(st.sampled_from(_REQUIRED), max_size=1)):
        doc.pop(k)
    if draw(st.integers(0, 5)) == 0:
        doc[draw(st.sampled_from(["name", "maxOpening", "", "finger"]))] = draw(
            st.one_of(st.text(max_size=5), _JSON_SCALARS)
        )
    return doc


def expected_gripper(doc: Any) -> dict[str, float] | None:
    """The fields the documented ``load_gripper`` gives a JSON document, or ``None`` when refused: an
    object with the four required fields, no unknown field, and the Gripper contract (``name``, when given,
    a string of at most 200 characters)."""
    if not isinstance(doc, dict) or set(doc) - set(_FIELDS) - {"name"} or set(_REQUIRED) - set(doc):
        return None
    if "name" in doc and not (isinstance(doc["name"], str) and len(doc["name"]) <= 200):
        return None
    d = {f: getattr(ga.Gripper, f) for f in _FIELDS} | {k: v for k, v in doc.items() if k != "name"}
    if not all(_real(d[f]) for f in _FIELDS):
        return None
    if any(d[f] < 0 or (d[f] == 0 and f not in ("min_depth", "clearance")) for f in _FIELDS):
        return None
    if d["max_opening"] > 1 or d["finger_width"] > 0.5 or d["finger_thickness"] > 0.5 or d["finger_depth"] > 1:
        return None
    if d["min_depth"] >= d["finger_depth"]:
        return None
    return {f: float(d[f]) for f in _FIELDS}


@fuzz(500)
@given(doc=gripper_docs())
def test_load_gripper_of_any_json_document_follows_the_documented_fields(
    tmp_path_factory: pytest.TempPathFactory, doc: Any
) -> None:
    path = tmp_path_factory.getbasetemp() / "gripper.json"
    path.write_text(json.dumps(doc), encoding="utf-8")
    g, exc = call(ga.load_gripper, path)
    want = expected_gripper(doc)
    if want is None:
        # The message names the file or, for a bad value, the field or the rule.
        assert exc is not None, f"accepted {doc!r}"
        msg = str(exc)
        named = msg.startswith(str(path)) or any(w in msg for w in (*_FIELDS, "metre"))
        assert "\n" not in msg and named, msg
        return
    assert exc is None, f"valid gripper refused: {exc}"
    assert {f: getattr(g, f) for f in _FIELDS} == want
    assert g.name == doc.get("name", "custom")


# ------------------------------------------------------------------------- regressions (reproducers)
def _npy_with_header(header: bytes) -> bytes:
    header += b" " * (-(10 + len(header) + 1) % 64) + b"\n"
    return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header)) + header + b"\x00" * 16


def _corrupt_deflate_npz() -> bytes:
    raw = bytearray(_npz(True, depth=np.random.default_rng(0).random((64, 64)).astype(np.float32)))
    raw[60] ^= 0xFF  # inside the compressed member data: zlib fails, not the zip directory
    return bytes(raw)


def test_npy_header_with_an_unbalanced_bracket_raises_input_error(tmp_path: Path) -> None:
    """numpy's header parser raises tokenize.TokenError, which depth_io does not catch."""
    path = tmp_path / "tokens.npy"
    path.write_bytes(_npy_with_header(b"{'descr': '<f4', 'fortran_order': False, 'shape': (2, 2), }["))
    _, exc = call(ga.load_depth, path)
    assert_refused(exc, path, "npy")


def test_npz_with_corrupt_deflate_data_raises_input_error(tmp_path: Path) -> None:
    """zipfile raises zlib.error for a corrupt compressed member, which depth_io does not catch."""
    path = tmp_path / "deflate.npz"
    path.write_bytes(_corrupt_deflate_npz())
    _, exc = call(ga.load_depth, path)
    assert_refused(exc, path, "corrupt")


@pytest.mark.parametrize(
    ("offset", "bits"),
    [(8, 0x01), (8, 0x20), (6, 0xFF)],
    ids=["encrypted_flag", "patched_data_flag", "unsupported_version"],
)
def test_npz_with_unsupported_zip_features_raises_input_error(tmp_path: Path, offset: int, bits: int) -> None:
    """zipfile raises RuntimeError (encrypted) or NotImplementedError for these central-directory fields."""
    raw = bytearray(_npz(False, depth=np.ones((4, 4), np.float32)))
    raw[raw.find(b"PK\x01\x02") + offset] |= bits
    path = tmp_path / "feature.npz"
    path.write_bytes(bytes(raw))
    _, exc = call(ga.load_depth, path)
    assert_refused(exc, path)


def _signalling_nan() -> np.float64:
    return np.array([0x7FF0000000000001], np.uint64).view(np.float64)[0]


@pytest.mark.parametrize("bad", [1e39, _signalling_nan()], ids=["beyond_float32", "signalling_nan"])
def test_float64_npy_with_values_float32_cannot_hold_loads_quietly(tmp_path: Path, bad: float) -> None:
    """Such pixels are documented to become invalid (0); the cast to float32 warns (overflow, invalid)."""
    path = tmp_path / "big.npy"
    a = np.array([[0.0, 0.5], [0.5, 0.5]])
    a[0, 0] = bad
    np.save(path, a)
    img, exc = call(ga.load_depth, path)
    assert exc is None
    np.testing.assert_array_equal(img.depth, [[0.0, 0.5], [0.5, 0.5]])


@pytest.mark.parametrize(
    ("name", "text"),
    [
        ("deep.json", "[" * 100_000),
        ("bigint.json", '{"fx": 1' + "0" * 5000 + ', "fy": 5, "cx": 1, "cy": 1, "width": 4, "height": 4}'),
        ("hugeint.json", '{"fx": 1' + "0" * 400 + ', "fy": 5, "cx": 1, "cy": 1, "width": 4, "height": 4}'),
        ("infwidth.json", '{"fx": 5, "fy": 5, "cx": 1, "cy": 1, "width": Infinity, "height": 4}'),
    ],
    ids=["deep_nesting", "int_over_4300_digits", "int_beyond_float", "infinite_width"],
)
def test_intrinsics_json_that_python_cannot_represent_raises_input_error(tmp_path: Path, name: str, text: str) -> None:
    path = tmp_path / name
    path.write_text(text)
    _, exc = call(ga.load_camera, path)
    assert_refused(exc, path)


@pytest.mark.parametrize(
    ("name", "text"),
    [
        ("deep.json", "[" * 100_000),
        (
            "hugeint.json",
            '{"max_opening": 1' + "0" * 400 + ', "finger_width": 0.02, "finger_thickness": 0.01, "finger_depth": 0.04}',
        ),
    ],
    ids=["deep_nesting", "int_beyond_float"],
)
def test_gripper_json_that_python_cannot_represent_raises_input_error(tmp_path: Path, name: str, text: str) -> None:
    path = tmp_path / name
    path.write_text(text)
    _, exc = call(ga.load_gripper, path)
    assert exc is not None and "\n" not in str(exc)


def test_path_with_a_nul_byte_raises_input_error() -> None:
    for fn in (ga.load_camera, ga.load_depth, ga.load_gripper):
        _, exc = call(fn, "cam\x00era.json")
        assert exc is not None


# -------------------------------------------------------------------------------------- command line
KINECT_QVGA = ga.Camera.from_fov(320, 240, 57.0)
BOX = Box.on_table((0.06, 0.04, 0.05), x=0.01, y=-0.01, yaw_deg=20.0)  # its narrow side is 40 mm
ERR = "graspalign: error: "


@pytest.fixture(scope="module")
def good_depth() -> np.ndarray:
    """A 40 mm wide box 0.65 m below a 320x240 Kinect-like camera, Kinect noise, seed 0."""
    return render(Scene((BOX,)), KINECT_QVGA, top_down_pose(0.65), noise=DepthNoise(), rng=0).depth


def assert_box_grasp(doc: dict[str, Any]) -> None:
    """The good input's result: a grasp closing across the box's 40 mm side."""
    assert doc["grasps"], "no grasp on a free-standing 40 mm box"
    assert abs(doc["grasps"][0]["width"] - 0.040) <= 0.006


def _png(w: int, h: int, bit: int, color: int, idat: bytes) -> bytes:
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    ihdr = struct.pack(">IIBBBBB", w, h, bit, color, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")


def _huge_npy_header() -> bytes:
    b = io.BytesIO()
    np.lib.format.write_array_header_1_0(b, {"descr": "<f4", "fortran_order": False, "shape": (200_000, 300_000)})
    return b.getvalue() + b"\x00" * 64


def _corrupt_png_idat() -> bytes:
    raw = bytearray(_encoded(".png", (_RNG.random((64, 64)) * 1000).astype(np.uint16)))
    i = raw.find(b"IDAT") + 8
    raw[i] ^= 0xFF  # the zlib header of the pixel data: libpng reports it (on fd 2)
    return bytes(raw)


# name -> (file name, bytes or None for a directory, words the error line must contain)
BAD_FILES: dict[str, tuple[str, bytes | None, tuple[str, ...]]] = {
    "truncated_npy": ("t.npy", _npy(_Z)[:-50], ("truncated",)),
    "empty_npy": ("e.npy", b"", ("npy",)),
    "pickled_object_npy": ("p.npy", _npy(np.array([{"a": 1}], dtype=object), allow_pickle=True), ("object",)),
    "npy_bad_header": (
        "h.npy",
        _npy_with_header(b"{'descr': '<f4', 'fortran_order': False, 'shape': (2, 2), }["),
        ("npy",),
    ),
    "huge_npy_header": ("huge.npy", _huge_npy_header(), ("max_pixels=50000000",)),
    "truncated_npz": ("t.npz", _npz(True, depth=_Z)[:-40], ("corrupt", "truncated")),
    "npz_corrupt_deflate": ("d.npz", _corrupt_deflate_npz(), ("corrupt",)),
    "npz_pickled": ("p.npz", _npz(False, depth=np.array([None, 1], dtype=object)), ("object",)),
    "truncated_png": ("t.png", _encoded(".png", (_Z * 1000).astype(np.uint16))[:-30], ("truncated",)),
    "corrupt_png_idat": ("c.png", _corrupt_png_idat(), ("corrupt",)),
    "png_8bit": ("g8.png", _encoded(".png", (_Z * 100).astype(np.uint8)), ("8-bit",)),
    "png_colour": ("rgb.png", _encoded(".png", np.stack([(_Z * 1000).astype(np.uint16)] * 3, -1)), ("RGB",)),
    "huge_png_header": ("huge.png", _png(100_000, 100_000, 16, 0, zlib.compress(b"\x00" * 100)), ("max_pixels",)),
    "truncated_tiff": ("t.tif", _encoded(".tif", (_Z * 1000).astype(np.uint16))[:40], ("tiff", "corrupt", "truncated")),
    "json_as_depth": ("depth.json", b'{"depth": [[0.5]]}', ("unsupported",)),
    "directory": ("dir.npy", None, ("directory",)),
}


def _make_bad(tmp: Path, kind: str) -> tuple[Path, tuple[str, ...]]:
    name, data, words = BAD_FILES[kind]
    p = tmp / name
    if data is None:
        p.mkdir()
    else:
        p.write_bytes(data)
    return p, words


def run_cli(argv: list[str], capfd: pytest.CaptureFixture[str]) -> tuple[int, str, list[str]]:
    """``main(argv)`` in-process, output captured at the file descriptors (C libraries included)."""
    rc = main(argv)
    out, err = capfd.readouterr()
    return rc, out, err.splitlines()


@pytest.mark.parametrize("kind", sorted(BAD_FILES))
def test_bad_depth_file_gives_one_error_line_exit_2_and_the_good_input_is_processed(
    tmp_path: Path, capfd: pytest.CaptureFixture[str], good_depth: np.ndarray, kind: str
) -> None:
    bad, words = _make_bad(tmp_path, kind)
    np.save(tmp_path / "good.npy", good_depth)
    out = tmp_path / "out"
    rc, stdout, err = run_cli(
        ["detect", "-q", "--fov", "57", str(bad), str(tmp_path / "good.npy"), "--out", str(out)], capfd
    )
    assert rc == 2 and stdout == ""
    assert len(err) == 1, err
    assert err[0].startswith((f"{ERR}{bad}: ", f"{ERR}{bad}[")) and any(w.lower() in err[0].lower() for w in words), (
        err[0]
    )
    assert sorted(p.name for p in out.iterdir()) == ["good.json"]
    assert_box_grasp(json.loads((out / "good.json").read_text()))


def test_missing_file_in_realign_mode_with_json_lines_on_stdout(
    tmp_path: Path, capfd: pytest.CaptureFixture[str], good_depth: np.ndarray
) -> None:
    np.save(tmp_path / "good.npy", good_depth)
    missing = tmp_path / "missing.png"
    rc, stdout, err = run_cli(["realign", "-q", str(missing), str(tmp_path / "good.npy")], capfd)
    assert rc == 2 and err == [f"{ERR}{missing}: no such file"]
    docs = [json.loads(line) for line in stdout.splitlines()]
    assert [d["source"] for d in docs] == [str(tmp_path / "good.npy")]
    assert docs[0]["target"] is not None and docs[0]["grasps"] == []


def test_several_bad_files_give_one_line_each_and_the_good_ones_are_processed(
    tmp_path: Path, capfd: pytest.CaptureFixture[str], good_depth: np.ndarray
) -> None:
    kinds = ["truncated_npy", "pickled_object_npy", "png_8bit", "directory"]
    bads = [_make_bad(tmp_path, k)[0] for k in kinds]
    np.save(tmp_path / "a.npy", good_depth)
    np.save(tmp_path / "b.npy", good_depth[::-1].copy())  # the same box seen mirrored
    argv = ["detect", "-q", str(bads[0]), str(tmp_path / "a.npy"), *map(str, bads[1:]), str(tmp_path / "b.npy")]
    rc, stdout, err = run_cli(argv, capfd)
    assert rc == 2
    assert [line.split(": ")[2] for line in err] == [str(b) for b in bads]
    docs = [json.loads(line) for line in stdout.splitlines()]
    assert [d["source"] for d in docs] == [str(tmp_path / "a.npy"), str(tmp_path / "b.npy")]
    for d in docs:
        assert_box_grasp(d)


def test_mask_of_the_wrong_size_fails_only_the_input_it_does_not_fit(
    tmp_path: Path, capfd: pytest.CaptureFixture[str], good_depth: np.ndarray
) -> None:
    np.save(tmp_path / "good.npy", good_depth)
    np.save(tmp_path / "small.npy", good_depth[:120, :160].copy())
    cv2.imwrite(str(tmp_path / "mask.png"), np.full((240, 320), 255, np.uint8))
    rc, stdout, err = run_cli(
        ["detect", "-q", str(tmp_path / "small.npy"), str(tmp_path / "good.npy"), "--mask", str(tmp_path / "mask.png")],
        capfd,
    )
    assert rc == 2 and len(err) == 1 and "mask" in err[0] and "160x120" in err[0]
    docs = [json.loads(line) for line in stdout.splitlines()]
    assert [d["source"] for d in docs] == [str(tmp_path / "good.npy")]
    assert_box_grasp(docs[0])


@pytest.mark.parametrize(
    ("option", "text", "words"),
    [
        ("--intrinsics", '{"fx": 500, "fy": 500, "cx": 319.5', ("json",)),
        ("--intrinsics", '{"fx": 0, "fy": 500, "cx": 159.5, "cy": 119.5, "width": 320, "height": 240}', ("focal",)),
        ("--intrinsics", "[" * 100_000, ("json",)),
        (
            "--gripper",
            '{"max_opening": "wide", "finger_width": 0.02, "finger_thickness": 0.01, "finger_depth": 0.04}',
            ("max_opening",),
        ),
        ("--gripper", "\xff\xfe garbage", ("json",)),
        ("--gripper", "[" * 100_000, ("json",)),
    ],
    ids=[
        "intrinsics_truncated",
        "intrinsics_zero_focal",
        "intrinsics_deep_nesting",
        "gripper_string_value",
        "gripper_not_utf8",
        "gripper_deep_nesting",
    ],
)
def test_bad_shared_option_file_gives_one_error_line_and_exit_2(
    tmp_path: Path,
    capfd: pytest.CaptureFixture[str],
    good_depth: np.ndarray,
    option: str,
    text: str,
    words: tuple[str, ...],
) -> None:
    np.save(tmp_path / "good.npy", good_depth)
    opt = tmp_path / "option.json"
    opt.write_text(text, encoding="latin-1")
    rc, stdout, err = run_cli(["detect", "-q", str(tmp_path / "good.npy"), option, str(opt)], capfd)
    assert rc == 2 and stdout == ""
    assert len(err) == 1 and err[0].startswith(ERR), err
    assert any(w.lower() in err[0].lower() for w in words), err[0]


# ------------------------------------------------------------------------ files that are not regular files
# What a user may hand over by mistake: a named pipe (opening it for reading waits for a writer: forever),
# a link to an endless device (/dev/zero, /dev/urandom never reach EOF), /dev/null, a directory, a socket,
# links that lead nowhere or in a circle. Each must be refused before it is opened or read, in every role.
SPECIAL_KINDS = [
    "fifo",
    "dev_zero",
    "dev_urandom",
    "dev_null",
    "directory",
    "socket",
    "link_to_dir",
    "dangling",
    "loop",
]
# role -> file extensions the role accepts (the refusal must not depend on the name looking right)
ROLES = {
    "depth": [".npy", ".npz", ".png", ".tif"],
    "mask": [".png", ".npy"],
    "intrinsics": [".json", ".intr"],
    "gripper": [".json"],
}
DEVICE = ("character device",)
SPECIAL_WORDS = {
    "fifo": ("pipe",),
    "dev_zero": DEVICE,
    "dev_urandom": DEVICE,
    "dev_null": DEVICE,
    "directory": ("directory",),
    "socket": ("socket",),
    "link_to_dir": ("directory",),
    "dangling": ("no such file", "nor an existing file"),
    "loop": ("symbolic links", "nor an existing file"),
}


@contextlib.contextmanager
def special_file(kind: str, ext: str) -> Iterator[Path]:
    """A special file ``kind`` named ``f<ext>`` in a fresh short directory under /tmp (a socket's path must stay
    below ~100 characters), removed afterwards."""
    d = Path(tempfile.mkdtemp(prefix="ga", dir="/tmp"))
    p = d / f"f{ext}"
    sock = None
    try:
        if kind == "fifo":
            os.mkfifo(p)
        elif kind.startswith("dev_"):
            p.symlink_to(f"/dev/{kind[4:]}")
        elif kind == "directory":
            p.mkdir()
        elif kind == "socket":
            sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            sock.bind(str(p))
        elif kind == "link_to_dir":
            p.symlink_to(d)
        elif kind == "dangling":
            p.symlink_to(d / "nowhere")
        else:  # a symlink loop
            p.symlink_to(d / "other")
            (d / "other").symlink_to(p)
        yield p
    finally:
        if sock is not None:
            sock.close()
        shutil.rmtree(d)


def _load_role(role: str, path: Path) -> tuple[Any, InputError | None]:
    if role == "depth":
        return call(ga.load_depth, path, bound=5.0)
    if role == "mask":
        return call(ga.load_mask, path, (240, 320), bound=5.0)
    return call(ga.load_camera if role == "intrinsics" else ga.load_gripper, path, bound=5.0)


@st.composite
def special_cases(draw: st.DrawFn) -> tuple[str, str, str]:
    role = draw(st.sampled_from(sorted(ROLES)))
    return draw(st.sampled_from(SPECIAL_KINDS)), role, draw(st.sampled_from(ROLES[role]))


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="POSIX special files")
@fuzz(120)
@given(special_cases())
def test_loader_given_a_pipe_device_socket_or_directory_refuses_it_at_once(case: tuple[str, str, str]) -> None:
    """Every loader, for every special kind and file name: an InputError that starts with the path and names
    the kind, within 5 s (a FIFO used to block the open forever, /dev/zero the read)."""
    kind, role, ext = case
    with special_file(kind, ext) as p:
        _, exc = _load_role(role, p)
        assert_refused(exc, p, *SPECIAL_WORDS[kind])


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="POSIX special files")
@fuzz(100)
@given(special_cases())
def test_command_given_a_pipe_device_socket_or_directory_fails_that_input_only(
    capfd: pytest.CaptureFixture[str], good_depth: np.ndarray, case: tuple[str, str, str]
) -> None:
    """The same files through ``graspalign detect`` (in-process, 20 s bound): one error line naming the file,
    exit 2; as a depth input the good input next to it is still processed; as a shared option file
    (--intrinsics, --gripper, --mask) the call stops before reading any depth."""
    kind, role, ext = case
    with special_file(kind, ext) as p:
        good = p.parent.parent / f"{p.parent.name}-good.npy"
        np.save(good, good_depth)
        try:
            argv = ["detect", "-q", "--fov", "57"]
            argv += [str(p), str(good)] if role == "depth" else [str(good), f"--{role}", str(p)]
            if role == "intrinsics":
                argv.remove("--fov"), argv.remove("57")
            capfd.readouterr()
            with time_bound(20.0):
                rc = main(argv)
            out, err = capfd.readouterr()
        finally:
            good.unlink()
    lines = err.splitlines()
    assert rc == 2 and len(lines) == 1 and lines[0].startswith(f"{ERR}{p}"), lines
    assert any(w in lines[0].lower() for w in SPECIAL_WORDS[kind]), lines[0]
    if role == "depth":
        assert_box_grasp(json.loads(out))
    else:
        assert out == ""


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="POSIX special files")
@pytest.mark.parametrize(
    ("kind", "option", "ext"),
    [
        ("fifo", None, ".npy"),
        ("dev_zero", None, ".png"),
        ("dev_urandom", "--intrinsics", ".json"),
        ("fifo", "--gripper", ".json"),
        ("fifo", "--mask", ".png"),
        ("dev_zero", "--mask", ".npy"),
    ],
)
def test_command_in_a_subprocess_never_hangs_on_a_pipe_or_an_endless_device(
    tmp_path: Path, good_depth: np.ndarray, kind: str, option: str | None, ext: str
) -> None:
    """The installed command as a user runs it, killed after 60 s: a hang fails the test instead of blocking
    the suite. Exit 2, one error line naming the file, no traceback."""
    np.save(tmp_path / "good.npy", good_depth)
    with special_file(kind, ext) as p:
        args = [str(p), str(tmp_path / "good.npy")] if option is None else [str(tmp_path / "good.npy"), option, str(p)]
        try:
            r = subprocess.run(
                [sys.executable, "-m", "graspalign.cli", "detect", "-q", *args],
                capture_output=True,
                text=True,
                timeout=60,
                check=False,
            )
        except subprocess.TimeoutExpired:
            pytest.fail(f"graspalign detect hung on {kind} given as {option or 'depth'}")
    lines = r.stderr.splitlines()
    assert r.returncode == 2 and len(lines) == 1 and lines[0].startswith(f"{ERR}{p}"), r.stderr
    assert "Traceback" not in r.stderr


def test_file_beyond_the_read_limit_is_refused_naming_the_limit(tmp_path: Path) -> None:
    """A regular file larger than any image within ``max_pixels`` is refused before it is read whole."""
    p = tmp_path / "big.npy"
    p.write_bytes(_npy(_Z) + b"\x00" * 2_000_000)
    _, exc = call(ga.load_depth, p, max_pixels=1000)
    assert_refused(exc, p, "max_pixels=1000")
    img, exc = call(ga.load_depth, p)  # within the default limit: the trailing bytes are never read
    assert exc is None and img.depth.shape == _Z.shape


# ------------------------------------------------------------------------------------- atomic outputs
def _failing(real: Callable[..., Any], when: Callable[[str], bool]) -> Callable[..., Any]:
    def fake(src: Any, dst: Any, *a: Any, **kw: Any) -> Any:
        if when(str(dst)):
            raise OSError(5, "Input/output error (injected)", str(dst))
        return real(src, dst, *a, **kw)

    return fake


def test_failed_rename_leaves_no_partial_output_and_keeps_the_old_one(
    tmp_path: Path, capfd: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch, good_depth: np.ndarray
) -> None:
    np.save(tmp_path / "good.npy", good_depth)
    out = tmp_path / "out"
    out.mkdir()
    (out / "good.json").write_text("old result\n")
    monkeypatch.setattr(os, "replace", _failing(os.replace, lambda dst: True))
    rc, _, err = run_cli(["detect", "-q", str(tmp_path / "good.npy"), "--out", str(out), "--overlay"], capfd)
    assert rc == 2 and len(err) == 1 and "cannot write" in err[0] and "good.json" in err[0]
    assert sorted(p.name for p in out.iterdir()) == ["good.json"]  # no temporary file, no overlay
    assert (out / "good.json").read_text() == "old result\n"


def test_failed_overlay_write_keeps_the_json_and_leaves_no_partial_png(
    tmp_path: Path, capfd: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch, good_depth: np.ndarray
) -> None:
    np.save(tmp_path / "good.npy", good_depth)
    out = tmp_path / "out"
    monkeypatch.setattr(os, "replace", _failing(os.replace, lambda dst: dst.endswith(".png")))
    rc, _, err = run_cli(["detect", "-q", str(tmp_path / "good.npy"), "--out", str(out), "--overlay"], capfd)
    assert rc == 2 and len(err) == 1 and "good.png" in err[0]
    assert sorted(p.name for p in out.iterdir()) == ["good.json"]
    assert_box_grasp(json.loads((out / "good.json").read_text()))


def test_failed_fsync_mid_write_leaves_no_partial_output(
    tmp_path: Path, capfd: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch, good_depth: np.ndarray
) -> None:
    """A write cut short after some bytes reached the temporary file (the disk fills up, say)."""
    np.save(tmp_path / "good.npy", good_depth)
    out = tmp_path / "out"
    out.mkdir()

    def fsync(fd: int) -> None:
        raise OSError(28, "No space left on device (injected)")

    monkeypatch.setattr(os, "fsync", fsync)
    rc, _, err = run_cli(["detect", "-q", str(tmp_path / "good.npy"), "--out", str(out)], capfd)
    assert rc == 2 and len(err) == 1 and "cannot write" in err[0]
    assert list(out.iterdir()) == []


def test_evaluation_summary_write_that_fails_keeps_the_old_summary(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from graspalign.evaluation.summary import write_json

    path = tmp_path / "summary.json"
    write_json(path, {"old": True})
    old = path.read_bytes()
    monkeypatch.setattr(os, "replace", _failing(os.replace, lambda dst: True))
    with pytest.raises(OSError):
        write_json(path, {"new": True})
    assert path.read_bytes() == old and sorted(p.name for p in tmp_path.iterdir()) == ["summary.json"]


def test_pickled_npy_is_never_unpickled_through_the_command(tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    marker = tmp_path / "unpickled"
    path = tmp_path / "evil.npy"
    path.write_bytes(_npy(np.array([_Marker(str(marker))], dtype=object), allow_pickle=True))
    pickle.loads(pickle.dumps(_Marker(str(tmp_path / "control"))))
    assert (tmp_path / "control").exists()  # the payload is live
    rc, _, err = run_cli(["detect", "-q", str(path)], capfd)
    assert rc == 2 and len(err) == 1 and "object" in err[0]
    assert not marker.exists()


def test_zip_member_claiming_more_pixels_than_the_limit_is_refused_before_reading(tmp_path: Path) -> None:
    """A deflate bomb: 50 000 x 50 000 uint16 zeros compress to a few MB but would need 5 GB."""
    b = io.BytesIO()
    np.lib.format.write_array_header_1_0(b, {"descr": "<u2", "fortran_order": False, "shape": (50_000, 50_000)})
    path = tmp_path / "bomb.npz"
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as z:
        with z.open("depth.npy", "w", force_zip64=True) as f:
            f.write(b.getvalue())
            chunk = bytes(1 << 20)
            for _ in range(64):  # 64 MB of zeros written; the header promises 5 GB
                f.write(chunk)
    t0 = time.perf_counter()
    _, exc = call(ga.load_depth, path)
    assert_refused(exc, path, "max_pixels")
    assert time.perf_counter() - t0 < 2.0
