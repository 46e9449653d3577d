"""Loading and validating depth images and masks from files, and writing 16-bit depth PNGs.

Accepted depth formats (the extension decides, case-insensitive):

* ``.npy``: float arrays are metres; integer arrays are raw sensor units scaled by ``depth_scale``
  (e.g. millimetres with the default 0.001). Shape ``(H, W)`` or ``(H, W, 1)``.
* ``.npz``: the array ``depth`` (same rules as ``.npy``) and optionally ``K``, a 3x3 intrinsic matrix.
* ``.png``: single-channel 16-bit, raw units scaled by ``depth_scale``.
* ``.tif`` / ``.tiff``: single-channel 16-bit (scaled by ``depth_scale``) or 32/64-bit float (metres).

Safety: nothing is ever unpickled; ``.npy`` headers and PNG/TIFF headers are checked *before* any pixel
memory is allocated, so a hostile file cannot claim a billion pixels; truncated files are refused.
Every problem raises :class:`~graspalign.errors.InputError` whose message starts with the file path.
In the result, depth is float32 metres and ``0`` marks invalid pixels (NaN, inf and negative values
are mapped to 0).
"""

from __future__ import annotations

import os
import struct
import sys
import tokenize
import zipfile
import zlib
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np

from .camera import Camera, check_footprint
from .depthprep import MAX_DEPTH as _MAX_VALID_DEPTH  # m: farther pixels are invalid
from .errors import InputError
from .fileio import check_regular, open_regular, read_bounded

__all__ = [
    "DepthImage",
    "depth_and_camera",
    "load_depth",
    "load_mask",
    "loop_inputs",
    "save_depth_png",
    "working_distance",
]

DEPTH_FORMATS = (".npy", ".npz", ".png", ".tif", ".tiff")
MASK_FORMATS = (".png", ".npy")
_PNG_SIG = b"\x89PNG\r\n\x1a\n"
_PNG_IEND = b"\x00\x00\x00\x00IEND\xaeB`\x82"
_PNG_COLOR = {0: "grayscale", 2: "RGB", 3: "palette", 4: "grayscale+alpha", 6: "RGBA"}


@dataclass(frozen=True)
class DepthImage:
    """A loaded depth image.

    Attributes:
        depth: float32 ``(H, W)`` metres along the optical axis, 0 = invalid.
        K: ``(3, 3)`` intrinsic matrix stored with the depth (``.npz`` only), else ``None``.
        path: the file it came from.
    """

    depth: np.ndarray
    K: np.ndarray | None = field(default=None)
    path: str = ""

    @property
    def valid(self) -> np.ndarray:
        """Bool ``(H, W)``: pixels with a depth measurement."""
        return self.depth > 0

    @property
    def camera(self) -> Camera | None:
        """The :class:`~graspalign.camera.Camera` of the stored ``K`` (``.npz`` files), else ``None``.

        Raises:
            InputError: ``K`` has skew (only pinhole matrices without skew are supported).
        """
        if self.K is None:
            return None
        K = self.K
        if abs(K[0, 1]) > 1e-9:
            raise InputError(f"{self.path}: 'K' has skew {K[0, 1]}; only pinhole matrices without skew are supported")
        h, w = self.depth.shape
        return Camera(w, h, K[0, 0], K[1, 1], K[0, 2], K[1, 2])


# ------------------------------------------------------------------------------------- the API's inputs
_GRID = 32  # the working distance: the median of at most _GRID x _GRID sampled pixels (~1 % of a detect call)
# The float32 bounds of the valid depths in a sorted array (NaN sorts last): the first value >= the smallest
# positive float32 is the first > 0, the first >= MAX_DEPTH the first invalid one above.
_VALID_BOUNDS = np.array([np.nextafter(np.float32(0.0), np.float32(1.0)), np.float32(_MAX_VALID_DEPTH)], np.float32)
_DEPTH_TYPES = "a numpy array (H, W) of metres or the DepthImage that graspalign.load_depth returns"


def _type_name(x: object) -> str:
    t = type(x)
    return t.__qualname__ if t.__module__ == "builtins" else f"{t.__module__}.{t.__qualname__}"


def working_distance(depth: np.ndarray) -> float | None:
    """The median depth (m) of the valid pixels (finite, > 0, < 100 m as float32) of the grid of every
    ``ceil(H / 32)``-th row and ``ceil(W / 32)``-th column (from row and column 0), or of the whole image
    when none of those is valid; ``None`` without a valid pixel. ``depth``: 2-D real array."""
    h, w = depth.shape
    grid = depth[:: -(-h // _GRID), :: -(-w // _GRID)]
    # The grid's float32 values sorted (NaN last): the valid ones are one run, found by two bisections, and
    # np.median's value is the middle of that run (one sort of <= 1024 values instead of masks, a boolean
    # gather and a partition: ~2x cheaper, and every API call pays it).
    z = _as_float32(grid).flatten()
    z.sort()
    lo, hi = z.searchsorted(_VALID_BOUNDS).tolist()
    if hi > lo:
        return _middle(z, lo, hi - lo)
    z = _as_float32(depth).ravel()
    z = z[(z > 0) & (z < _MAX_VALID_DEPTH)]  # NaN fails both comparisons
    if not z.size:
        return None
    k = z.size // 2
    z.partition((k - 1, k) if z.size % 2 == 0 else k)  # partitioned order statistics: sorted at k - 1 and k
    return _middle(z, 0, z.size)


def _as_float32(a: np.ndarray) -> np.ndarray:
    if a.dtype == np.float32:
        return a
    with np.errstate(all="ignore"):  # values beyond float32 become inf: invalid, as in the pipeline
        return a.astype(np.float32)


def _middle(z: np.ndarray, lo: int, n: int) -> float:
    """np.median of the ``n >= 1`` float32 values from ``lo`` on, in order at the middle one(s) of ``z``: the
    middle value, or the float64 mean of the middle two (float32 widens exactly)."""
    k = lo + n // 2
    if n % 2:
        return float(z.item(k))
    return (z.item(k - 1) + z.item(k)) / 2.0


def depth_and_camera(depth: object, camera: object, caller: str = "detect") -> tuple[Any, Camera]:
    """The depth array and camera of an API call (``detect``, ``realign``, ``realign_detection``).

    ``depth`` may be an array (or an array-like, checked later for shape and dtype) or a :class:`DepthImage`;
    ``camera`` a :class:`~graspalign.camera.Camera`, or ``None`` when ``depth`` is a DepthImage that carries
    intrinsics (an ``.npz`` with ``K``): an explicit camera wins over the stored ``K``. The camera's pixel
    footprint at the image's working distance (:func:`working_distance`) must be usable
    (:func:`~graspalign.camera.check_footprint`). The array is returned as given (no copy).

    Raises:
        InputError: a type other than those accepted (the message names the type received and the accepted
            ones), no camera, or a pixel footprint outside :data:`~graspalign.camera.FOOTPRINT_RANGE`.
    """
    if isinstance(depth, np.ndarray):
        pass  # the usual input, none of the types below (os.PathLike's ABC check alone costs ~1 us a call)
    elif isinstance(depth, DepthImage):
        if camera is None:
            camera = depth.camera
            if camera is None:
                raise InputError(
                    f"{caller}: camera is None and the depth image {depth.path or '(unnamed)'} "
                    "carries no intrinsics (only an .npz with 'K' does); pass a graspalign.Camera"
                )
        depth = depth.depth
    elif isinstance(depth, (str, bytes, os.PathLike)):
        raise InputError(
            f"{caller}: depth is a file path ({_type_name(depth)}), not an image: load it with "
            f"graspalign.load_depth(path) and pass the result; accepted: {_DEPTH_TYPES}"
        )
    elif not (
        isinstance(depth, (np.ndarray, np.generic, list, tuple, int, float))
        or hasattr(depth, "__array__")
        or hasattr(depth, "__array_interface__")
    ):
        raise InputError(f"{caller}: depth must be {_DEPTH_TYPES}, got {_type_name(depth)}")
    if not isinstance(camera, Camera):
        if camera is None:
            raise InputError(
                f"{caller}: camera is None; pass a graspalign.Camera (load_camera, Camera.from_fov) "
                "or a DepthImage that carries intrinsics"
            )
        raise InputError(
            f"{caller}: camera must be a graspalign.Camera (from load_camera, Camera.from_fov or "
            f"DepthImage.camera), got {_type_name(camera)}"
        )
    if not isinstance(depth, np.ndarray):
        try:
            depth = np.asarray(depth)
        except (ValueError, TypeError):  # e.g. a ragged list: the pipeline's shape check names it
            return depth, camera
    if depth.dtype.kind in "fiu":
        d = depth[..., 0] if depth.ndim == 3 and depth.shape[2] == 1 else depth
        if d.ndim == 2 and d.size:
            z = working_distance(d)
            if z is not None:
                check_footprint(camera, z)
    return depth, camera


def loop_inputs(view: object, camera: object) -> tuple[Callable[[np.ndarray], Any], Camera]:
    """The view callback and camera of ``grasp_loop``; each view's depth is checked by ``detect``.

    Raises:
        InputError: ``view`` is not callable or ``camera`` is not a Camera (naming the type received).
    """
    if not callable(view):
        raise InputError(
            f"grasp_loop: view must be a callable view(pose) -> depth (an array or a DepthImage), "
            f"got {_type_name(view)}"
        )
    if not isinstance(camera, Camera):
        raise InputError(
            f"grasp_loop: camera must be a graspalign.Camera (from load_camera, Camera.from_fov or "
            f"DepthImage.camera), got {_type_name(camera)}"
        )
    return view, camera


# ---------------------------------------------------------------------------------------------- helpers
def _check_file(path: str | os.PathLike[str], formats: tuple[str, ...], what: str) -> tuple[Path, str]:
    p = Path(path)
    check_regular(p, what)  # a FIFO or /dev/zero would block or never end: refused before any open
    ext = p.suffix.lower()
    if ext not in formats:
        raise InputError(f"{p}: unsupported {what} format '{ext or '(none)'}'; expected one of {', '.join(formats)}")
    return p, ext


def _limit_why(max_pixels: int) -> str:
    return f"(no image within the limit max_pixels={max_pixels} is that large)"


def _read_bytes(p: Path, limit: int, max_pixels: int, what: str = "image") -> bytes:
    return read_bounded(p, what, limit, _limit_why(max_pixels))


def _check_pixels(p: Path, shape: tuple[int, ...], max_pixels: int) -> None:
    n = int(np.prod(shape, dtype=np.int64)) if shape else 1
    if n > max_pixels:
        raise InputError(f"{p}: array of shape {shape} has {n} elements, more than the limit max_pixels={max_pixels}")


def _read_npy_header(fp: IO[bytes], p: Path) -> tuple[tuple[int, ...], bool, np.dtype]:
    """Shape, fortran order and dtype of the ``.npy`` stream at ``fp`` without reading its data."""
    fmt = np.lib.format
    try:
        version = fmt.read_magic(fp)
        if version == (1, 0):
            shape, fortran, dtype = fmt.read_array_header_1_0(fp)
        elif version == (2, 0):
            shape, fortran, dtype = fmt.read_array_header_2_0(fp)
        else:
            reader = getattr(fmt, "_read_array_header", None)
            if reader is None:
                raise InputError(f"{p}: unsupported .npy format version {version}")
            shape, fortran, dtype = reader(fp, version)
    except InputError:
        raise
    except (
        ValueError,
        SyntaxError,
        EOFError,
        OSError,
        struct.error,
        tokenize.TokenError,
        MemoryError,
        RecursionError,
    ) as exc:
        raise InputError(f"{p}: not a valid .npy file or corrupt header ({type(exc).__name__}: {exc})") from None
    if dtype.hasobject:
        raise InputError(f"{p}: array holds Python objects (dtype {dtype}); refusing to unpickle")
    if dtype.names is not None or dtype.subdtype is not None:
        raise InputError(f"{p}: structured dtype {dtype} is not a depth array")
    return tuple(int(s) for s in shape), bool(fortran), dtype


def _read_npy_array(fp: IO[bytes], p: Path, max_pixels: int, total_size: int | None) -> np.ndarray:
    """Read one ``.npy`` array from ``fp`` after checking its header (size, dtype, truncation)."""
    shape, fortran, dtype = _read_npy_header(fp, p)
    _check_pixels(p, shape, max_pixels)
    nbytes = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    if total_size is not None and total_size - fp.tell() < nbytes:
        raise InputError(
            f"{p}: truncated file: header promises {nbytes} data bytes for shape {shape} "
            f"{dtype}, only {total_size - fp.tell()} present"
        )
    data = fp.read(nbytes)
    if len(data) < nbytes:
        raise InputError(f"{p}: truncated file: expected {nbytes} data bytes, got {len(data)}")
    arr = np.frombuffer(data, dtype=dtype)
    return arr.reshape(shape[::-1]).T if fortran else arr.reshape(shape)


def _to_2d(arr: np.ndarray, p: Path) -> np.ndarray:
    if arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[:, :, 0]
    if arr.ndim != 2:
        raise InputError(f"{p}: depth must be a 2-D (H, W) or (H, W, 1) array, got shape {arr.shape}")
    if arr.size == 0:
        raise InputError(f"{p}: depth array is empty (shape {arr.shape})")
    return arr


def _to_metres(arr: np.ndarray, p: Path, depth_scale: float) -> np.ndarray:
    """float32 metres with invalid values mapped to 0; refuses non-numeric and all-invalid depth."""
    arr = _to_2d(arr, p)
    kind = arr.dtype.kind
    if kind not in "fiu":
        raise InputError(f"{p}: depth dtype {arr.dtype} is not numeric (expected float metres or integer sensor units)")
    with np.errstate(over="ignore", invalid="ignore"):  # huge values and NaN payloads become invalid below
        d = arr.astype(np.float32) if kind == "f" else (arr.astype(np.float64) * depth_scale).astype(np.float32)
        d[~(np.isfinite(d) & (d > 0))] = 0.0
    if not np.any(d > 0):
        raise InputError(f"{p}: no valid depth pixel (all zero, negative, NaN or inf)")
    return d


def _check_scale(depth_scale: float) -> None:
    if not (np.isfinite(depth_scale) and depth_scale > 0):
        raise InputError(f"depth_scale must be a positive number of metres per unit, got {depth_scale}")


# ------------------------------------------------------------------------------------------ image headers
def _png_header(b: bytes, p: Path) -> tuple[int, int, int, int]:
    """Width, height, bit depth and colour type from the PNG IHDR chunk."""
    if len(b) < 33 or b[:8] != _PNG_SIG or b[12:16] != b"IHDR":
        raise InputError(f"{p}: not a PNG file (bad signature or header)")
    w, h, bit, color = struct.unpack(">IIBB", b[16:26])
    if w == 0 or h == 0:
        raise InputError(f"{p}: PNG has zero size {w}x{h}")
    if _PNG_IEND not in b[-64:]:  # tolerate a little trailing junk after IEND
        raise InputError(f"{p}: truncated PNG (no IEND chunk at the end)")
    return w, h, bit, color


def _tiff_header(b: bytes, p: Path) -> tuple[int, int, int, int, int] | None:
    """Width, height, bits per sample, samples per pixel and sample format (1 uint, 2 int, 3 float) of the
    first TIFF image, or ``None`` for BigTIFF (left to the decoder)."""
    if len(b) < 8 or b[:4] not in (b"II*\x00", b"MM\x00*", b"II+\x00", b"MM\x00+"):
        raise InputError(f"{p}: not a TIFF file (bad signature)")
    if b[2:4] in (b"+\x00", b"\x00+"):
        return None
    e = "<" if b[:2] == b"II" else ">"
    try:
        (ifd,) = struct.unpack(e + "I", b[4:8])
        (n,) = struct.unpack(e + "H", b[ifd : ifd + 2])
        tags: dict[int, int] = {}
        for i in range(n):
            tag, typ, count = struct.unpack(e + "HHI", b[ifd + 2 + 12 * i : ifd + 10 + 12 * i])
            raw = b[ifd + 10 + 12 * i : ifd + 14 + 12 * i]
            if typ == 3:  # SHORT: first value inline (enough for the tags used here)
                (val,) = struct.unpack(e + "H", raw[:2])
            elif typ == 4:  # LONG
                (val,) = struct.unpack(e + "I", raw)
            else:
                continue
            if count > 1 and typ == 3 and count * 2 > 4:
                (off,) = struct.unpack(e + "I", raw)  # values stored elsewhere: read the first
                (val,) = struct.unpack(e + "H", b[off : off + 2])
            tags[tag] = val
    except struct.error:
        raise InputError(f"{p}: truncated or corrupt TIFF header") from None
    if 256 not in tags or 257 not in tags:
        raise InputError(f"{p}: TIFF header lacks the image size")
    return tags[256], tags[257], tags.get(258, 1), tags.get(277, 1), tags.get(339, 1)


@contextmanager
def _quiet_cv2() -> Iterator[None]:
    """Silence OpenCV's own stderr logging while decoding a possibly corrupt file."""
    import cv2

    logging = getattr(getattr(cv2, "utils", None), "logging", None)
    if logging is None:
        yield
        return
    old = logging.getLogLevel()
    logging.setLogLevel(logging.LOG_LEVEL_SILENT)
    try:
        yield
    finally:
        logging.setLogLevel(old)


@contextmanager
def _quiet_stderr_fd() -> Iterator[None]:
    """Point file descriptor 2 at /dev/null: libpng and libtiff print decoding errors from C."""
    try:
        saved = os.dup(2)
    except OSError:
        yield
        return
    try:
        sys.stderr.flush()
        null = os.open(os.devnull, os.O_WRONLY)
        try:
            os.dup2(null, 2)
        finally:
            os.close(null)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def _decode(b: bytes, p: Path) -> np.ndarray:
    import cv2

    with _quiet_cv2(), _quiet_stderr_fd():
        try:
            img = cv2.imdecode(np.frombuffer(b, np.uint8), cv2.IMREAD_UNCHANGED)
        except cv2.error as exc:
            raise InputError(f"{p}: corrupt image ({exc})") from None
    if img is None:
        raise InputError(f"{p}: corrupt or truncated image, OpenCV cannot decode it")
    return img


def _load_png_depth(p: Path, max_pixels: int) -> np.ndarray:
    b = _read_bytes(p, max_pixels * 4 + (1 << 20), max_pixels)
    w, h, bit, color = _png_header(b, p)
    if bit != 16 or color != 0:
        raise InputError(
            f"{p}: {bit}-bit {_PNG_COLOR.get(color, 'unknown')} PNG; a depth PNG must be "
            "single-channel 16-bit (grayscale, raw units times depth_scale)"
        )
    _check_pixels(p, (h, w), max_pixels)
    img = _decode(b, p)
    if img.dtype != np.uint16 or img.ndim != 2:
        raise InputError(f"{p}: decoded as {img.dtype} {img.shape}; a depth PNG must be single-channel 16-bit")
    return img


def _load_tiff_depth(p: Path, max_pixels: int) -> np.ndarray:
    b = _read_bytes(p, max_pixels * 8 + (1 << 20), max_pixels)
    hdr = _tiff_header(b, p)
    if hdr is not None:
        w, h, bits, spp, fmt = hdr
        if spp != 1 or not ((bits == 16 and fmt in (1, 2)) or (bits in (32, 64) and fmt == 3)):
            kind = {1: "unsigned", 2: "signed", 3: "float"}.get(fmt, "unknown")
            raise InputError(
                f"{p}: {spp}-channel {bits}-bit {kind} TIFF; a depth TIFF must be single-channel "
                "16-bit (raw units) or 32/64-bit float (metres)"
            )
        _check_pixels(p, (h, w), max_pixels)
    img = _decode(b, p)
    if img.ndim != 2 or img.dtype not in (np.uint16, np.int16, np.float32, np.float64):
        raise InputError(
            f"{p}: decoded as {img.dtype} {img.shape}; a depth TIFF must be single-channel 16-bit or float"
        )
    _check_pixels(p, img.shape, max_pixels)
    return img


def _file_limit(max_pixels: int) -> int:
    """Bytes of the largest file holding a depth array within ``max_pixels`` (8-byte elements, headers)."""
    return max_pixels * 8 + (1 << 20)


def _checked_size(f: IO[bytes], p: Path, max_pixels: int) -> int:
    size = os.fstat(f.fileno()).st_size
    if size > _file_limit(max_pixels):
        raise InputError(
            f"{p}: file is larger than the limit of {_file_limit(max_pixels)} bytes {_limit_why(max_pixels)}"
        )
    return size


def _load_npy(p: Path, max_pixels: int, what: str) -> np.ndarray:
    try:
        with open_regular(p, what) as f:
            return _read_npy_array(f, p, max_pixels, _checked_size(f, p, max_pixels))
    except OSError as exc:
        raise InputError(f"{p}: cannot read ({exc.strerror or exc})") from None


def _load_npz(p: Path, max_pixels: int) -> tuple[np.ndarray, np.ndarray | None]:
    try:
        with open_regular(p, "depth image") as fz, zipfile.ZipFile(fz) as z:
            _checked_size(fz, p, max_pixels)
            names = {n[:-4] if n.endswith(".npy") else n: n for n in z.namelist()}
            if "depth" not in names:
                raise InputError(f"{p}: .npz has no array named 'depth' (found: {', '.join(sorted(names)) or 'none'})")

            def member(key: str, limit: int) -> np.ndarray:
                info = z.getinfo(names[key])
                with z.open(info) as f:
                    # The archive's declared uncompressed size reveals truncated members early.
                    return _read_npy_array(f, Path(f"{p}[{key}]"), limit, info.file_size)

            depth = member("depth", max_pixels)
            K = member("K", 9) if "K" in names else None
    except InputError:
        raise
    except (
        zipfile.BadZipFile,
        zipfile.LargeZipFile,
        EOFError,
        OSError,
        ValueError,
        zlib.error,
        RuntimeError,
        NotImplementedError,
    ) as exc:
        # RuntimeError: encrypted member; NotImplementedError: unsupported compression or zip version.
        raise InputError(f"{p}: corrupt or unsupported .npz archive ({type(exc).__name__}: {exc})") from None
    if K is not None:
        K = _check_K(K, p, depth.shape)
    return depth, K


def _check_K(K: np.ndarray, p: Path, shape: tuple[int, ...]) -> np.ndarray:
    if K.shape != (3, 3) or K.dtype.kind not in "fiu":
        raise InputError(f"{p}: 'K' must be a numeric 3x3 matrix, got {K.dtype} {K.shape}")
    K = K.astype(np.float64)
    if not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], [0, 0, 1]):
        raise InputError(f"{p}: 'K' is not a valid intrinsic matrix (positive focal lengths, last row 0 0 1)")
    h, w = shape[0], shape[1]
    if not (-0.5 <= K[0, 2] <= w - 0.5 and -0.5 <= K[1, 2] <= h - 0.5):
        raise InputError(f"{p}: principal point ({K[0, 2]}, {K[1, 2]}) of 'K' lies outside the {w}x{h} image")
    return K


# ----------------------------------------------------------------------------------------------- public
def load_depth(path: str | os.PathLike[str], depth_scale: float = 0.001, max_pixels: int = 50_000_000) -> DepthImage:
    """Load a depth image as float32 metres (0 = invalid).

    Args:
        path: ``.npy``, ``.npz``, ``.png`` or ``.tif``/``.tiff`` file (see the module docstring).
        depth_scale: metres per raw unit for integer data (0.001 = millimetres); float data is metres.
        max_pixels: refuse arrays with more elements than this, checked from the header before reading.

    Raises:
        InputError: missing file, directory, unsupported or corrupt/truncated file, object or
            non-numeric dtype, wrong shape, too many pixels, or no valid depth pixel.
    """
    _check_scale(depth_scale)
    p, ext = _check_file(path, DEPTH_FORMATS, "depth image")
    K = None
    if ext == ".npy":
        raw = _load_npy(p, max_pixels, "depth image")
    elif ext == ".npz":
        raw, K = _load_npz(p, max_pixels)
    elif ext == ".png":
        raw = _load_png_depth(p, max_pixels)
    else:
        raw = _load_tiff_depth(p, max_pixels)
    return DepthImage(_to_metres(raw, p, depth_scale), K, str(p))


def save_depth_png(
    path: str | os.PathLike[str],
    depth: np.ndarray | DepthImage,
    depth_scale: float = 0.001,
    *,
    protect: Iterable[str | os.PathLike[str]] = (),
) -> Path:
    """Write depth ``(H, W)`` metres as a 16-bit PNG of ``round(depth / depth_scale)`` units, atomically.

    Invalid pixels (0, negative, NaN, inf) are written as 0. ``depth`` may be a :class:`DepthImage`: its file
    is then never overwritten, like every file in ``protect`` (also through a symlink or a hard link).

    Raises:
        InputError: not a ``.png`` path, not a 2-D array, a depth beyond ``65535 * depth_scale``, or ``path``
            is an input file (refused before anything is written).
    """
    from .fileio import atomic_write_image, check_not_input

    _check_scale(depth_scale)
    p = Path(path)
    protect = tuple(protect)
    if isinstance(depth, DepthImage):
        protect, depth = (*protect, depth.path), depth.depth
    check_not_input(p, protect)
    if p.suffix.lower() != ".png":
        raise InputError(f"{p}: save_depth_png writes PNG files; use a .png extension")
    d = np.asarray(depth, dtype=np.float64)
    if d.ndim != 2 or d.size == 0:
        raise InputError(f"{p}: depth must be a non-empty 2-D (H, W) array, got shape {d.shape}")
    ok = np.isfinite(d) & (d > 0)
    units = np.where(ok, np.round(np.where(ok, d, 0.0) / depth_scale), 0.0)
    if units.max() > 65535:
        raise InputError(
            f"{p}: depth {d[ok].max():.4g} m exceeds the 16-bit range "
            f"{65535 * depth_scale:.4g} m at depth_scale={depth_scale}"
        )
    return atomic_write_image(p, units.astype(np.uint16), protect=protect)


def load_mask(path: str | os.PathLike[str], shape: tuple[int, int], max_pixels: int = 50_000_000) -> np.ndarray:
    """Load a region-of-interest mask: bool ``(H, W)``, True (non-zero in any channel) = allowed.

    Args:
        path: an 8- or 16-bit PNG (grayscale or colour) or a ``.npy`` array (bool or numeric, ``(H, W)``
            or ``(H, W, 1)``).
        shape: the expected ``(H, W)`` (the depth image's).

    Raises:
        InputError: missing/corrupt file, unsupported format, NaN values, or a shape other than ``shape``.
    """
    p, ext = _check_file(path, MASK_FORMATS, "mask")
    if ext == ".npy":
        m = _load_npy(p, max_pixels, "mask")
        if m.dtype.kind not in "biuf":
            raise InputError(f"{p}: mask dtype {m.dtype} is not bool or numeric")
        if m.dtype.kind == "f" and np.isnan(m).any():
            raise InputError(f"{p}: mask contains NaN")
        m = _to_2d(m, p)
        mask = m != 0
    else:
        b = _read_bytes(p, max_pixels * 8 + (1 << 20), max_pixels, "mask")
        w, h, bit, _ = _png_header(b, p)
        _check_pixels(p, (h, w), max_pixels)
        if bit not in (1, 2, 4, 8, 16):
            raise InputError(f"{p}: unsupported PNG bit depth {bit}")
        img = _decode(b, p)
        mask = img != 0 if img.ndim == 2 else np.any(img != 0, axis=2)
    if mask.shape != tuple(shape):
        raise InputError(f"{p}: mask is {mask.shape[1]}x{mask.shape[0]} but the depth image is {shape[1]}x{shape[0]}")
    return mask
