"""Depth streams from recordings: ROS 2 bags (sqlite3 ``.db3`` or ``.mcap``), bare ``.mcap``/``.db3`` files,
ROS 1 ``.bag`` files and RealSense ``.bag`` recordings, read with the pure-Python ``rosbags`` package (the
``ros`` extra); and the results written back as a ROS 2 bag.

Depth messages: ``sensor_msgs/Image`` with encoding ``16UC1`` (millimetres, or the RealSense depth unit
recorded in the file), ``mono16`` (RealSense's name for its Z16 depth, same units) or ``32FC1`` (metres);
``sensor_msgs/CompressedImage`` holding a 16-bit PNG (``image_transport``'s ``png`` format) or the
``compressedDepth`` format (12-byte header, then a PNG of raw 16-bit depth or, for ``32FC1``, of quantised
inverse depth). Intrinsics come from the matching ``sensor_msgs/CameraInfo`` (``K``, size); a distortion
other than zero is named in a :class:`RecordingWarning` (the detector treats the image as an undistorted
pinhole image). Every problem raises :class:`~graspalign.errors.InputError` naming the file and the reason;
frames yielded before a problem stay valid.

All depth is float32 metres along the optical axis, 0 = invalid; poses are in the depth image's optical
frame (x right, y down, z forward), metres.
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Generator, Iterator, Sequence
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from .camera import Camera
from .errors import InputError

if TYPE_CHECKING:
    from .results import Detection

__all__ = [
    "GRASPS_TOPIC",
    "REALIGNMENT_TOPIC",
    "RecordedFrame",
    "RecordingWarning",
    "ResultBagWriter",
    "depth_topics",
    "is_recording",
    "iter_recording",
]

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
INFO_TYPE = "sensor_msgs/msg/CameraInfo"
GRASPS_TOPIC = "/graspalign/grasps"
REALIGNMENT_TOPIC = "/graspalign/realignment"
DEFAULT_FRAME_ID = "camera_depth_optical_frame"  # for depth messages without a frame id
MM = 0.001
_PNG_SIG = b"\x89PNG\r\n\x1a\n"
_CDEPTH_HEADER = 12  # compressed_depth_image_transport's ConfigHeader: int32 format, float32 depthParam[2]
# Models that are a plain pinhole when their coefficients are zero (ROS names, RealSense names); fisheye
# models (equidistant, Kannala-Brandt, F-theta) are not, whatever their coefficients.
_PINHOLE_MODELS = (
    "plumb_bob",
    "rational_polynomial",
    "brown conrady",
    "inverse brown conrady",
    "modified brown conrady",
    "none",
    "",
)


class RecordingWarning(UserWarning):
    """Something in a recording that the detector works around (e.g. a distortion it ignores)."""


class RecordedFrame(NamedTuple):
    """One depth frame of a recording.

    Attributes:
        stamp_ns: the message header's stamp (ns, the sensor's clock).
        depth: float32 ``(H, W)`` metres, 0 = invalid.
        camera: pinhole intrinsics (from the CameraInfo, or the override).
        topic: the depth topic.
        frame_id: the header's frame id (the depth optical frame).
        index: position of the message on its topic, counted from the first message at or after ``start``.
        log_time_ns: the time the recorder stored the message (ns).
    """

    stamp_ns: int
    depth: np.ndarray
    camera: Camera
    topic: str
    frame_id: str
    index: int  # type: ignore[assignment]  # a field named like tuple.index shadows that method on purpose
    log_time_ns: int


def is_recording(path: str | os.PathLike[str]) -> bool:
    """True for what :func:`iter_recording` reads: a ROS 2 bag folder (``metadata.yaml``, or a single
    ``.db3``/``.mcap`` file) or a ``.bag``, ``.mcap`` or ``.db3`` file."""
    p = Path(path)
    if p.is_dir():
        return (p / "metadata.yaml").is_file() or any(x.suffix in (".db3", ".mcap") for x in p.iterdir())
    return p.suffix.lower() in (".bag", ".mcap", ".db3")


def _need_rosbags() -> Any:
    try:
        import rosbags.highlevel
    except ImportError:  # pragma: no cover - the `ros` extra is part of `test`
        raise InputError("reading recordings needs the 'rosbags' package: pip install 'graspalign[ros]'") from None
    return rosbags.highlevel


def _open_reader(p: Path) -> Any:
    """An open ``rosbags`` AnyReader for ``p``; InputError naming ``p`` when it cannot be opened."""
    hl = _need_rosbags()
    from rosbags.typesys import Stores, get_typestore

    if not p.exists():
        raise InputError(f"{p}: no such file or directory")
    if p.is_dir() and not (p / "metadata.yaml").is_file():
        # `ros2 bag record` writes metadata.yaml when it stops: a killed recorder leaves only the storage file.
        files = sorted(x for x in p.iterdir() if x.suffix in (".db3", ".mcap"))
        if len(files) != 1:
            raise InputError(
                f"{p}: is a directory without metadata.yaml and with {len(files)} .db3/.mcap files, not a ROS 2 bag"
            )
        warnings.warn(
            f"no metadata.yaml (a recording that was not stopped cleanly?): reading {files[0].name}",
            RecordingWarning,
            stacklevel=3,
        )
        p = files[0]
    # Old ROS 2 bags store no message definitions: the standard sensor_msgs types are the same in every distro.
    reader = hl.AnyReader([p], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
    try:
        reader.open()
    except (hl.AnyReaderError, OSError, ValueError, KeyError, IndexError) as exc:
        reason = _reason(exc)
        # A recorder that was killed leaves no index (ROS 1, RealSense) or no summary and footer (MCAP): read
        # the records in file order up to where they end.
        scan: _Scan | None = None
        if p.is_file() and p.suffix.lower() == ".bag" and "index" in reason:
            scan = _Ros1Scan(p)
        elif p.is_file() and p.suffix.lower() == ".mcap":
            scan = _McapScan(p)
        elif p.is_dir() and len(mcaps := sorted(p.glob("*.mcap"))) == 1:
            scan = _McapScan(mcaps[0])
        if scan is not None and scan.connections:
            warnings.warn(
                f"the file's index is missing or damaged ({reason}): reading it sequentially",
                RecordingWarning,
                stacklevel=3,
            )
            return scan
        raise InputError(f"{p}: cannot read the recording (corrupt or truncated?): {reason}") from None
    return reader


# ------------------------------------------------------- sequential scans (recordings without their index)
class _Conn(NamedTuple):
    id: int
    topic: str
    msgtype: str
    msgdef: str


class _TopicInfo(NamedTuple):
    msgtype: str
    msgcount: int


def _ros1_fields(b: bytes) -> dict[str, bytes]:
    """A ROS 1 record header: ``u32 length`` + ``name=value`` fields."""
    out, i = {}, 0
    while i + 4 <= len(b):
        n = int.from_bytes(b[i : i + 4], "little")
        name, _, value = b[i + 4 : i + 4 + n].partition(b"=")
        out[name.decode("latin-1")] = value
        i += 4 + n
    return out


def _ros2_style(msgtype: str) -> str:
    pkg, _, name = msgtype.rpartition("/")
    return f"{pkg}/msg/{name}" if pkg and not pkg.endswith(("/msg", "/action")) else msgtype


class _Scan:
    """A recording read record by record from its start, for files whose index is missing or damaged:
    every complete message before the damage is readable. Offers the part of rosbags' AnyReader that
    :func:`iter_recording` uses; ``damage`` says where the records end early (None when they are complete)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.damage: str | None = None
        self._conns: dict[int, _Conn] = {}
        counts: dict[int, int] = {}
        self.start_time = 2**63 - 1
        try:
            for cid, t, _ in self._records(want=None):
                counts[cid] = counts.get(cid, 0) + 1
                self.start_time = min(self.start_time, t)
        except InputError:  # not this format at all
            self._conns = {}
        self.connections = list(self._conns.values())
        self.topics = {c.topic: _TopicInfo(c.msgtype, counts.get(c.id, 0)) for c in self.connections}
        from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore

        self.typestore = get_typestore(Stores.EMPTY)
        types: dict = {}
        for c in self.connections:
            if c.msgdef.lstrip().startswith(("module ", "//")) or "IDL: " in c.msgdef[:200]:
                types.update(get_types_from_idl(c.msgdef))
            elif c.msgdef.strip():
                types.update(get_types_from_msg(c.msgdef, c.msgtype))
        self.typestore.register(types)

    def _records(self, want: set[int] | None) -> Iterator[tuple[int, int, bytes]]:
        raise NotImplementedError

    def _deserialize(self, raw: bytes, msgtype: str) -> Any:
        raise NotImplementedError

    def messages(
        self, connections: Sequence[_Conn] = (), start: int | None = None, stop: int | None = None
    ) -> Iterator[tuple[_Conn, int, bytes]]:
        want = {c.id for c in connections} if connections else None
        for cid, t, raw in self._records(want):
            if (start is None or t >= start) and (stop is None or t < stop):
                yield self._conns[cid], t, raw

    def deserialize(self, raw: bytes, msgtype: str) -> Any:
        from rosbags.serde import SerdeError

        try:
            return self._deserialize(raw, msgtype)
        except (SerdeError, KeyError) as exc:
            raise InputError(f"corrupt message: {_reason(exc)}") from None

    def close(self) -> None:
        pass

    def _damaged(self, n_msgs: int, exc: BaseException) -> None:
        detail = f": {_reason(exc)}" if str(exc) else ""
        self.damage = f"the file ends inside a record after {n_msgs} readable messages (truncated?{detail})"


class _Ros1Scan(_Scan):
    """A ROS 1 bag (format 2.0) read record by record."""

    def _deserialize(self, raw: bytes, msgtype: str) -> Any:
        return self.typestore.deserialize_ros1(raw, msgtype)

    def _records(self, want: set[int] | None) -> Iterator[tuple[int, int, bytes]]:
        """``(connection id, time ns, raw message)`` in file order; records connections on the way; sets
        ``damage`` where the file ends inside a record."""
        import bz2

        import lz4.frame

        with self.path.open("rb") as f:
            if f.readline() != b"#ROSBAG V2.0\n":
                raise InputError("not a ROS 1 bag (format 2.0)")
            n_msgs = 0

            def read(n: int) -> bytes:
                b = f.read(n)
                if len(b) != n:
                    raise EOFError
                return b

            try:
                while True:
                    head = f.read(4)
                    if not head:
                        break
                    if len(head) != 4:
                        raise EOFError
                    fields = _ros1_fields(read(int.from_bytes(head, "little")))
                    size = int.from_bytes(read(4), "little")
                    op = fields.get("op", b"\0")[0]
                    if op != 5:  # only chunks hold messages and connections (the index records are skipped)
                        f.seek(size, os.SEEK_CUR)
                        continue
                    data = read(size)
                    comp = fields.get("compression", b"none").decode()
                    if comp == "lz4":
                        data = lz4.frame.decompress(data)
                    elif comp == "bz2":
                        data = bz2.decompress(data)
                    elif comp != "none":
                        raise InputError(f"unsupported chunk compression {comp!r}")
                    for rec in self._chunk(data, want):
                        n_msgs += 1
                        yield rec
            except (EOFError, ValueError, OSError, RuntimeError) as exc:  # lz4/bz2 raise on a cut-off chunk
                self._damaged(n_msgs, exc)

    def _chunk(self, data: bytes, want: set[int] | None) -> Iterator[tuple[int, int, bytes]]:
        i, n = 0, len(data)
        while i + 4 <= n:
            hl = int.from_bytes(data[i : i + 4], "little")
            fields = _ros1_fields(data[i + 4 : i + 4 + hl])
            j = i + 4 + hl
            size = int.from_bytes(data[j : j + 4], "little")
            body = data[j + 4 : j + 4 + size]
            if len(body) != size:
                raise EOFError
            i = j + 4 + size
            op = fields.get("op", b"\0")[0]
            cid = int.from_bytes(fields.get("conn", b"\0\0\0\0"), "little")
            if op == 7 and cid not in self._conns:
                c = _ros1_fields(body)
                topic = "/" + "/".join(x for x in fields.get("topic", b"").decode().split("/") if x)
                self._conns[cid] = _Conn(
                    cid, topic, _ros2_style(c["type"].decode()), c.get("message_definition", b"").decode()
                )
            elif op == 2 and (want is None or cid in want):
                t = fields["time"]
                yield cid, int.from_bytes(t[:4], "little") * 1_000_000_000 + int.from_bytes(t[4:8], "little"), body


def _zstd() -> Any:
    try:
        from compression import zstd  # Python >= 3.14
    except ImportError:
        from backports import zstd  # a dependency of rosbags before 3.14
    return zstd


class _McapScan(_Scan):
    """An MCAP file read record by record (its summary and footer, where the index lives, may be missing)."""

    def _deserialize(self, raw: bytes, msgtype: str) -> Any:
        return self.typestore.deserialize_cdr(raw, msgtype)

    def _records(self, want: set[int] | None) -> Iterator[tuple[int, int, bytes]]:
        import lz4.frame

        schemas: dict[int, tuple[str, str]] = {}
        n_msgs = 0

        def string(b: bytes, i: int) -> tuple[str, int]:
            n = int.from_bytes(b[i : i + 4], "little")
            if i + 4 + n > len(b):
                raise EOFError
            return b[i + 4 : i + 4 + n].decode(), i + 4 + n

        def records(b: bytes, inner: bool) -> Iterator[tuple[int, int, bytes]]:
            nonlocal n_msgs
            i = 0
            while i < len(b):
                if i + 9 > len(b):
                    raise EOFError
                op, size = b[i], int.from_bytes(b[i + 1 : i + 9], "little")
                body = b[i + 9 : i + 9 + size]
                if len(body) != size:
                    raise EOFError
                i += 9 + size
                if op == 0x03:  # schema: id, name, encoding, data
                    sid = int.from_bytes(body[:2], "little")
                    name, k = string(body, 2)
                    _, k = string(body, k)
                    data, _ = string(body, k)
                    schemas[sid] = (name, data)
                elif op == 0x04:  # channel: id, schema id, topic, ...
                    cid, sid = int.from_bytes(body[:2], "little"), int.from_bytes(body[2:4], "little")
                    if cid not in self._conns and sid in schemas:
                        topic, _ = string(body, 4)
                        self._conns[cid] = _Conn(cid, topic, schemas[sid][0], schemas[sid][1])
                elif op == 0x05:  # message: channel id, sequence, log time, publish time, data
                    cid = int.from_bytes(body[:2], "little")
                    if cid in self._conns and (want is None or cid in want):
                        n_msgs += 1
                        yield cid, int.from_bytes(body[6:14], "little"), body[22:]
                elif op == 0x06 and not inner:  # chunk: times, size, crc, compression, records
                    comp, k = string(body, 28)
                    length = int.from_bytes(body[k : k + 8], "little")
                    chunk = body[k + 8 : k + 8 + length]
                    if comp == "zstd":
                        chunk = _zstd().decompress(chunk)
                    elif comp == "lz4":
                        chunk = lz4.frame.decompress(chunk)
                    elif comp:
                        raise InputError(f"unsupported MCAP chunk compression {comp!r}")
                    yield from records(chunk, True)

        with self.path.open("rb") as f:
            if f.read(8) != b"\x89MCAP0\r\n":
                raise InputError("not an MCAP file")
            try:
                while head := f.read(9):
                    if len(head) != 9:
                        raise EOFError
                    op, size = head[0], int.from_bytes(head[1:9], "little")
                    if op == 0x0F:  # data end: the summary follows
                        break
                    if op not in (0x03, 0x04, 0x05, 0x06):  # indexes, attachments, metadata: not needed
                        f.seek(size, os.SEEK_CUR)
                        continue
                    yield from records(head + f.read(size), False)
            except (EOFError, ValueError, RuntimeError) as exc:  # zstd/lz4 raise on a cut-off chunk
                self._damaged(n_msgs, exc)


def _reason(exc: BaseException) -> str:
    msg = " ".join(str(exc).split()) or type(exc).__name__
    return msg if len(msg) <= 200 else msg[:197] + "..."


def depth_topics(path: str | os.PathLike[str]) -> list[tuple[str, str, int]]:
    """``(topic, message type, message count)`` of every image topic of a recording, sorted by topic."""
    reader = _open_reader(Path(path))
    try:
        return _image_topics(reader)
    finally:
        reader.close()


def _image_topics(reader: Any) -> list[tuple[str, str, int]]:
    return sorted(
        (name, info.msgtype, info.msgcount) for name, info in reader.topics.items() if info.msgtype in IMAGE_TYPES
    )


def _describe_topics(topics: Sequence[tuple[str, str, int]]) -> str:
    return ", ".join(f"{t} ({m.rsplit('/', 1)[-1]}, {n} messages)" for t, m, n in topics) or "none"


def _choose_topic(p: Path, reader: Any, topic: str | None) -> tuple[str, str]:
    """The depth topic and its message type: ``topic`` checked, or the only depth image topic."""
    images = _image_topics(reader)
    if topic is not None:
        info = reader.topics.get(topic)
        if info is None:
            raise InputError(f"{p}: no topic {topic!r}; image topics: {_describe_topics(images)}")
        if info.msgtype not in IMAGE_TYPES:
            raise InputError(
                f"{p}: topic {topic} is {info.msgtype}, not sensor_msgs/Image or CompressedImage; "
                f"image topics: {_describe_topics(images)}"
            )
        return topic, info.msgtype
    if not images:
        raise InputError(f"{p}: no sensor_msgs/Image or CompressedImage topic in the recording")
    if len(images) > 1:  # colour and infrared streams are recorded beside the depth: prefer topics named so
        named = [t for t in images if "depth" in t[0].lower()]
        if len(named) != 1:
            raise InputError(
                f"{p}: {len(named) or len(images)} candidate depth topics, choose one with --topic: "
                f"{_describe_topics(named or images)}"
            )
        images = named
    return images[0][0], images[0][1]


def _choose_info(p: Path, reader: Any, topic: str, info_topic: str | None) -> str | None:
    """The CameraInfo topic of ``topic``: ``info_topic`` checked, else the one sharing the longest topic prefix."""
    infos = sorted(n for n, i in reader.topics.items() if i.msgtype == INFO_TYPE)
    if info_topic is not None:
        info = reader.topics.get(info_topic)
        if info is None or info.msgtype != INFO_TYPE:
            what = "no topic" if info is None else f"{info.msgtype} on"
            raise InputError(
                f"{p}: {what} {info_topic!r} (--info-topic); CameraInfo topics: {', '.join(infos) or 'none'}"
            )
        return info_topic
    if not infos:
        return None
    parts = topic.strip("/").split("/")

    def shared(name: str) -> int:
        k = 0
        for a, b in zip(parts, name.strip("/").split("/"), strict=False):
            if a != b:
                break
            k += 1
        return k

    best = max(shared(n) for n in infos)
    tied = [n for n in infos if shared(n) == best]
    if len(tied) > 1 or (best == 0 and len(infos) > 1):
        raise InputError(
            f"{p}: cannot tell which CameraInfo belongs to {topic}, choose one with --info-topic: {', '.join(tied)}"
        )
    return tied[0]


def _realsense_depth_unit(reader: Any, topic: str) -> float | None:
    """The RealSense 'Depth Units' option (metres per unit) of the sensor that recorded ``topic``, if stored."""
    parts = topic.strip("/").split("/")
    if len(parts) < 3 or not (parts[0].startswith("device_") and parts[1].startswith("sensor_")):
        return None
    name = f"/{parts[0]}/{parts[1]}/option/Depth Units/value"
    conns = [c for c in reader.connections if c.topic == name]
    if not conns:
        return None
    for conn, _, raw in reader.messages(connections=conns):
        # Stored as float32: its shortest decimal is the unit the device reports (1e-4, not 1.0000000475e-4).
        value = float(str(np.float32(reader.deserialize(raw, conn.msgtype).data)))
        if math.isfinite(value) and value > 0:
            return value
    return None


def _u16_to_metres(raw: np.ndarray, scale: float) -> np.ndarray:
    """uint16 units -> float32 metres: the float64 product rounded once, as ``depth_io`` does; 0 stays 0."""
    return np.multiply(raw, scale, dtype=np.float64).astype(np.float32)


def _f32_to_metres(raw: np.ndarray) -> np.ndarray:
    d = raw.astype(np.float32, copy=True)
    with np.errstate(invalid="ignore"):
        d[~(np.isfinite(d) & (d > 0))] = 0.0
    return d


def _decode_image(msg: Any, scale: float) -> np.ndarray:
    """Depth (float32 metres) of a ``sensor_msgs/Image``; raises InputError (without the file name)."""
    enc = msg.encoding
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    dtype: np.dtype
    if enc in ("16UC1", "mono16"):
        dtype, size = np.dtype(">u2" if msg.is_bigendian else "<u2"), 2
    elif enc == "32FC1":
        dtype, size = np.dtype(">f4" if msg.is_bigendian else "<f4"), 4
    else:
        raise InputError(f"unsupported depth encoding {enc!r} (expected 16UC1, mono16 or 32FC1)")
    data = np.asarray(msg.data, dtype=np.uint8)
    if h < 1 or w < 1 or step < w * size or data.size != step * h:
        raise InputError(f"image data of {data.size} bytes does not fit {w}x{h} {enc} with step {step}")
    rows = data.reshape(h, step)[:, : w * size]
    raw = np.ascontiguousarray(rows).view(dtype).reshape(h, w)
    if size == 2:
        return _u16_to_metres(raw.astype(np.uint16, copy=False), scale)
    return _f32_to_metres(raw)


def _decode_png(data: bytes | np.ndarray) -> np.ndarray:
    import cv2

    buf = np.frombuffer(data, dtype=np.uint8) if isinstance(data, bytes) else np.asarray(data, dtype=np.uint8)
    img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED) if buf.size else None
    if img is None:
        raise InputError("compressed image data is not a readable PNG")
    if img.ndim != 2 or img.dtype != np.uint16:
        raise InputError(
            f"compressed depth must be a single-channel 16-bit PNG, got {img.dtype} with shape {img.shape}"
        )
    return img


def _decode_compressed(msg: Any, scale: float) -> np.ndarray:
    """Depth (float32 metres) of a ``sensor_msgs/CompressedImage`` (16-bit PNG or compressedDepth)."""
    fmt = str(msg.format)
    data = np.asarray(msg.data, dtype=np.uint8)
    encoding = fmt.split(";", 1)[0].strip()
    if "compresseddepth" in fmt.lower():
        if "rvl" in fmt.lower():
            raise InputError(f"unsupported compressed depth format {fmt!r} (RVL); PNG is supported")
        if data.size <= _CDEPTH_HEADER:
            raise InputError(f"compressedDepth message of {data.size} bytes has no image after its header")
        header = data[:_CDEPTH_HEADER].tobytes()
        inv = _decode_png(data[_CDEPTH_HEADER:])
        if encoding == "32FC1":  # quantised inverse depth: z = A / (v - B), v = 0 invalid
            qa, qb = np.frombuffer(header, dtype="<f4", offset=4, count=2).astype(np.float64)
            with np.errstate(divide="ignore", invalid="ignore"):
                z = np.where(inv > 0, np.float32(qa) / (inv.astype(np.float32) - np.float32(qb)), np.float32(0))
            return _f32_to_metres(z.astype(np.float32))
        if encoding not in ("16UC1", "mono16"):
            raise InputError(f"unsupported compressedDepth encoding {encoding!r} (expected 16UC1 or 32FC1)")
        return _u16_to_metres(inv, scale)
    if data[:8].tobytes() != _PNG_SIG:
        raise InputError(f"unsupported compressed format {fmt!r}: depth must be a 16-bit PNG")
    return _u16_to_metres(_decode_png(data), scale)


def _stamp_ns(header: Any) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def _field(msg: Any, lower: str) -> Any:
    """A CameraInfo field by its ROS 2 (``k``) or ROS 1 (``K``) name."""
    return getattr(msg, lower) if hasattr(msg, lower) else getattr(msg, lower.upper())


def _camera_from_info(msg: Any, topic: str) -> tuple[Camera, str | None]:
    """The pinhole camera of a CameraInfo and a warning text when its distortion is not zero."""
    K = np.asarray(_field(msg, "k"), dtype=np.float64).reshape(-1)
    if K.size != 9 or not np.all(np.isfinite(K)) or K[0] <= 0 or K[4] <= 0:
        raise InputError(f"CameraInfo on {topic} has no calibration (K = {K.tolist()})")
    if abs(K[1]) > 1e-9:
        raise InputError(f"CameraInfo on {topic}: K has skew {K[1]}; only pinhole matrices without skew are supported")
    w, h = int(msg.width), int(msg.height)
    cam = Camera(w, h, K[0], K[4], K[2], K[5])  # raises InputError on a principal point outside the image
    D = np.asarray(_field(msg, "d"), dtype=np.float64).reshape(-1)
    model = str(msg.distortion_model)
    note = None
    if np.any(D != 0) or model.lower() not in _PINHOLE_MODELS:
        note = (
            f"CameraInfo on {topic}: distortion model {model!r} with coefficients {np.round(D, 6).tolist()} "
            "is ignored (the depth image is taken as an undistorted pinhole image; rectify it for exact "
            "geometry)"
        )
    return cam, note


@dataclass
class _Intrinsics:
    """The CameraInfo state while streaming: converted once per distinct message content."""

    topic: str | None
    override: Camera | None
    camera: Camera | None = None
    key: tuple | None = None
    warned: bool = False

    def update(self, msg: Any) -> None:
        key = (
            int(msg.width),
            int(msg.height),
            tuple(np.asarray(_field(msg, "k")).tolist()),
            tuple(np.asarray(_field(msg, "d")).tolist()),
            str(msg.distortion_model),
        )
        if key == self.key:
            return
        cam, note = _camera_from_info(msg, str(self.topic))
        self.camera, self.key = cam, key
        if note and not self.warned:
            warnings.warn(note, RecordingWarning, stacklevel=4)
            self.warned = True

    def for_image(self, w: int, h: int) -> Camera:
        cam = self.override or self.camera
        if cam is None:
            where = "none in the recording" if self.topic is None else f"no message on {self.topic}"
            raise InputError(f"no CameraInfo for the depth images ({where}); give --intrinsics FILE")
        if (cam.width, cam.height) != (w, h):
            what = "the intrinsics" if self.override is not None else f"the CameraInfo on {self.topic}"
            raise InputError(f"the depth image is {w}x{h} but {what} is {cam.width}x{cam.height}")
        return cam


def iter_recording(
    path: str | os.PathLike[str],
    topic: str | None = None,
    info_topic: str | None = None,
    every: int = 1,
    start: float | None = None,
    duration: float | None = None,
    *,
    camera: Camera | None = None,
    depth_scale: float | None = None,
) -> Generator[RecordedFrame, None, None]:
    """Yield the depth frames of a recording in time order.

    Args:
        path: a ROS 2 bag folder, a ``.mcap`` or ``.db3`` file, a ROS 1 ``.bag`` or a RealSense ``.bag``.
        topic: the depth topic; default: the only image topic, or the only one with 'depth' in its name.
        info_topic: the CameraInfo topic; default: the one sharing the longest prefix with ``topic``.
        every: yield every ``every``-th depth message (1 = all).
        start: skip the first ``start`` seconds of the recording.
        duration: stop ``duration`` seconds after ``start``.
        camera: intrinsics that override the CameraInfo (then none needs to be recorded).
        depth_scale: metres per unit of 16-bit depth; default: the RealSense 'Depth Units' stored in the
            recording, else 0.001 (millimetres, the ROS convention for ``16UC1``).

    Yields:
        :class:`RecordedFrame` per selected depth message, a NamedTuple that starts
        ``(stamp_ns, depth, camera, topic, frame_id, ...)``.

    Raises:
        InputError: the file cannot be read, is corrupt or truncated, the topic is missing, ambiguous or of
            another type, the encoding is not supported, or the CameraInfo does not match the image size.
            The message names the file; frames already yielded are not affected.
    Warns:
        RecordingWarning: the CameraInfo's distortion is not zero (once per recording).
    """
    p = Path(path)
    if not (isinstance(every, int) and every >= 1):
        raise InputError(f"every must be a positive integer, got {every!r}")
    for name, v in (("start", start), ("duration", duration)):
        if v is not None and not (math.isfinite(v) and v >= 0):
            raise InputError(f"{name} must be a non-negative number of seconds, got {v!r}")
    if depth_scale is not None and not (math.isfinite(depth_scale) and depth_scale > 0):
        raise InputError(f"depth_scale must be a positive number of metres per unit, got {depth_scale}")
    hl = _need_rosbags()
    with ExitStack() as stack:
        reader = _open_reader(p)
        stack.callback(reader.close)
        try:
            yield from _frames(p, reader, topic, info_topic, every, start, duration, camera, depth_scale)
        except InputError as exc:
            msg = str(exc)
            raise InputError(msg if msg.startswith(str(p)) else f"{p}: {msg}") from None
        except (hl.AnyReaderError, OSError, ValueError, KeyError, IndexError, EOFError) as exc:
            raise InputError(f"{p}: corrupt or truncated recording: {_reason(exc)}") from None


def _frames(
    p: Path,
    reader: Any,
    topic: str | None,
    info_topic: str | None,
    every: int,
    start: float | None,
    duration: float | None,
    override: Camera | None,
    depth_scale: float | None,
) -> Iterator[RecordedFrame]:
    topic, msgtype = _choose_topic(p, reader, topic)
    info_name = _choose_info(p, reader, topic, info_topic) if override is None or info_topic else None
    scale = depth_scale or _realsense_depth_unit(reader, topic) or MM
    t0 = reader.start_time
    lo = None if start is None else t0 + round(start * 1e9)
    hi = None if duration is None else (lo if lo is not None else t0) + round(duration * 1e9)
    conns = [c for c in reader.connections if c.topic == topic]
    info_conns = [c for c in reader.connections if c.topic == info_name]
    intr = _Intrinsics(info_name, override)
    # CameraInfo recorded once before the stream (RealSense) or beside every frame (ROS drivers): the latest
    # one at the image's log time is used; images before the first CameraInfo wait for it.
    if info_conns and lo is not None:
        for c, _, raw in reader.messages(connections=info_conns, stop=lo):
            intr.update(reader.deserialize(raw, c.msgtype))
    compressed = msgtype.endswith("CompressedImage")
    n = 0
    pending: list[tuple[int, int, Any]] = []
    for c, log_ns, raw in reader.messages(connections=conns + info_conns, start=lo, stop=hi):
        if c.topic == info_name and c in info_conns:
            intr.update(reader.deserialize(raw, c.msgtype))
            if pending and override is None:
                yield from (_frame(p, m, k, t, topic, intr, scale, compressed) for k, t, m in pending)
                pending.clear()
            continue
        k, n = n, n + 1
        if k % every:
            continue
        msg = reader.deserialize(raw, c.msgtype)
        if intr.camera is None and override is None and info_name is not None:
            if len(pending) > 64:
                raise InputError(f"no CameraInfo on {info_name} within the first {len(pending)} depth images")
            pending.append((k, log_ns, msg))
            continue
        yield _frame(p, msg, k, log_ns, topic, intr, scale, compressed)
    damage = getattr(reader, "damage", None)  # a bag read without its index ended early
    if damage:
        raise InputError(damage)
    if pending:
        raise InputError(f"no message on {info_name} for the {len(pending)} depth images; give --intrinsics FILE")


def _frame(
    p: Path, msg: Any, index: int, log_ns: int, topic: str, intr: _Intrinsics, scale: float, compressed: bool
) -> RecordedFrame:
    try:
        unit = float(getattr(msg, "depth_units", 0.0) or 0.0)  # RealSense's extended Image carries it
        s = unit if math.isfinite(unit) and unit > 0 else scale
        depth = _decode_compressed(msg, s) if compressed else _decode_image(msg, s)
    except InputError as exc:
        raise InputError(f"{topic} message {index}: {exc}") from None
    h, w = depth.shape
    cam = intr.for_image(w, h)
    return RecordedFrame(_stamp_ns(msg.header), depth, cam, topic, str(msg.header.frame_id), index, log_ns)


# ------------------------------------------------------------------------------------------- results out
def _quaternion(R: np.ndarray) -> tuple[float, float, float, float]:
    """``(x, y, z, w)`` of a rotation matrix (ROS order)."""
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(np.asarray(R, dtype=np.float64)).as_quat()
    return float(x), float(y), float(z), float(w)


class ResultBagWriter:
    """Writes detections as a ROS 2 bag (sqlite3 storage, format version 8, readable by ROS 2 Humble and later).

    Topics: ``/graspalign/grasps`` (``geometry_msgs/PoseArray``, one per processed frame, best grasp first,
    empty when there is none; each pose is the grasp frame: x closing axis, y jaw axis, z approach) and
    ``/graspalign/realignment`` (``geometry_msgs/PoseStamped``, the new camera pose, only for frames with a
    realignment). Headers carry the depth image's stamp and frame id, so RViz shows them beside the
    recording; messages are stored at the depth message's log time.
    """

    def __init__(self, path: str | os.PathLike[str], storage: str = "sqlite3") -> None:
        _need_rosbags()
        from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
        from rosbags.typesys import Stores, get_typestore

        self.path = Path(path)
        self._ts = get_typestore(Stores.ROS2_HUMBLE)
        try:
            self._writer = Writer(self.path, version=8, storage_plugin=StoragePlugin[storage.upper()])
            self._writer.open()
        except (WriterError, OSError) as exc:
            raise InputError(f"{self.path}: cannot write the result bag ({_reason(exc)})") from None
        self._grasps = self._writer.add_connection(GRASPS_TOPIC, "geometry_msgs/msg/PoseArray", typestore=self._ts)
        self._realign = self._writer.add_connection(
            REALIGNMENT_TOPIC, "geometry_msgs/msg/PoseStamped", typestore=self._ts
        )
        self.frames = 0

    def _pose(self, R: np.ndarray, t: np.ndarray) -> Any:
        T = self._ts.types
        x, y, z, w = _quaternion(R)
        return T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=float(t[0]), y=float(t[1]), z=float(t[2])),
            orientation=T["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w),
        )

    def write(self, frame: RecordedFrame, det: Detection) -> None:
        """Store the results of one frame."""
        T = self._ts.types
        stamp = T["builtin_interfaces/msg/Time"](
            sec=frame.stamp_ns // 1_000_000_000, nanosec=frame.stamp_ns % 1_000_000_000
        )
        header = T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame.frame_id or DEFAULT_FRAME_ID)
        poses = [self._pose(g.rotation, g.position) for g in det.grasps]
        arr = T["geometry_msgs/msg/PoseArray"](header=header, poses=poses)
        self._writer.write(self._grasps, frame.log_time_ns, self._ts.serialize_cdr(arr, arr.__msgtype__))
        if det.realignment is not None:
            pose = det.realignment.camera_pose
            msg = T["geometry_msgs/msg/PoseStamped"](header=header, pose=self._pose(pose[:3, :3], pose[:3, 3]))
            self._writer.write(self._realign, frame.log_time_ns, self._ts.serialize_cdr(msg, msg.__msgtype__))
        self.frames += 1

    def close(self) -> None:
        """Finish the bag (writes its metadata.yaml)."""
        self._writer.close()

    def __enter__(self) -> ResultBagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
