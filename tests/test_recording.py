"""Recordings in, grasps out: real ROS 2 (sqlite3, mcap), ROS 1 and RealSense-layout bags written here with
rosbags, read back through ``graspalign detect`` and compared with ``detect`` on the same arrays."""

from __future__ import annotations

import json
import os
import shutil
import sys
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_typestore
from scipy.spatial.transform import Rotation

import graspalign as ga
from graspalign.cli import CLI_OBJECTS, main
from graspalign.heaps import HeapConfig
from graspalign.pipeline import DetectConfig, detect, realign_detection
from graspalign.recording import RecordingWarning, depth_topics, iter_recording
from graspalign.synthetic import DepthNoise, demo_scenes, render

REAL = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "real" / "gqcnn-primesense"
REAL_ROI = "40,20,600,350"
KINECT = ga.Camera.from_fov(640, 480, 57)
TS2 = get_typestore(Stores.ROS2_HUMBLE)
TS1 = get_typestore(Stores.ROS1_NOETIC)
DEPTH = "/camera/depth/image_rect_raw"
INFO = "/camera/depth/camera_info"
SEC = 1_000_000_000
T0 = 1_700_000_000 * SEC  # log time of the first message


def _real_frames() -> list[np.ndarray]:
    files = sorted(REAL.glob("*/depth_*.npy"))
    if not files:
        pytest.skip(f"real gqcnn frames not found in {REAL}")
    return [np.load(f)[:, :, 0].astype(np.float32) for f in files]


def _synthetic(
    names: tuple[str, ...] = ("box", "cylinder", "clutter", "wide_box"), repeats: int = 1
) -> list[np.ndarray]:
    """A sequence of Kinect-noise renderings (each frame its own noise seed)."""
    scenes = demo_scenes(KINECT)
    return [
        render(scenes[n][0], KINECT, scenes[n][1], noise=DepthNoise(), rng=np.random.default_rng([7, k, i])).depth
        for k in range(repeats)
        for i, n in enumerate(names)
    ]


def _to_mm(depth: np.ndarray) -> np.ndarray:
    return np.round(np.nan_to_num(depth) * 1000).astype(np.uint16)


# ---------------------------------------------------------------------------------------------- bag writers
def _msgs(ts, ros1: bool):
    T = ts.types

    def header(i: int, frame: str = "camera_depth_optical_frame"):
        kw = {"seq": i} if ros1 else {}
        return T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=100 + i, nanosec=250), frame_id=frame, **kw
        )

    def image(i: int, arr: np.ndarray, encoding: str, frame: str = "camera_depth_optical_frame"):
        h, w = arr.shape[:2]
        return T["sensor_msgs/msg/Image"](
            header=header(i, frame),
            height=h,
            width=w,
            encoding=encoding,
            is_bigendian=0,
            step=arr.strides[0],
            data=np.ascontiguousarray(arr).view(np.uint8).reshape(-1),
        )

    def info(i: int, cam: ga.Camera, model: str = "plumb_bob", d: tuple = (0.0,) * 5):
        K = np.array([cam.fx, 0, cam.cx, 0, cam.fy, cam.cy, 0, 0, 1], dtype=np.float64)
        P = np.array([cam.fx, 0, cam.cx, 0, 0, cam.fy, cam.cy, 0, 0, 0, 1, 0], dtype=np.float64)
        names = ("D", "K", "R", "P") if ros1 else ("d", "k", "r", "p")
        roi = T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
        return T["sensor_msgs/msg/CameraInfo"](
            header=header(i),
            height=cam.height,
            width=cam.width,
            distortion_model=model,
            **dict(zip(names, (np.array(d, dtype=np.float64), K, np.eye(3).reshape(-1), P), strict=True)),
            binning_x=0,
            binning_y=0,
            roi=roi,
        )

    def compressed(i: int, fmt: str, data: bytes):
        return T["sensor_msgs/msg/CompressedImage"](
            header=header(i), format=fmt, data=np.frombuffer(data, dtype=np.uint8)
        )

    return image, info, compressed


class Bag:
    """A ROS 2 (sqlite3/mcap) or ROS 1 bag being written: ``add(topic, msg, t_ns)``."""

    def __init__(self, path: Path, kind: str) -> None:
        self.ros1 = kind == "ros1"
        self.ts = TS1 if self.ros1 else TS2
        if self.ros1:
            self.w = Writer1(path)
        else:
            self.w = Writer2(path, version=8, storage_plugin=StoragePlugin[kind.upper()])
        self.w.open()
        self.conns: dict[str, object] = {}
        self.image, self.info, self.compressed = _msgs(self.ts, self.ros1)

    def add(self, topic: str, msg: object, t: int, raw: bytes | None = None) -> None:
        typ = msg.__msgtype__
        if topic not in self.conns:
            self.conns[topic] = self.w.add_connection(topic, typ, typestore=self.ts)
        if raw is None:
            raw = self.ts.serialize_ros1(msg, typ) if self.ros1 else self.ts.serialize_cdr(msg, typ)
        self.w.write(self.conns[topic], t, raw)

    def close(self) -> None:
        self.w.close()


def write_stream(
    path: Path,
    kind: str,
    frames: list[np.ndarray],
    encoding: str,
    cam: ga.Camera,
    info_cam: ga.Camera | None = None,
    extra: dict[str, np.ndarray] | None = None,
    distortion: tuple[str, tuple] = ("plumb_bob", (0.0,) * 5),
) -> Path:
    """The usual ROS driver layout: depth + CameraInfo per frame (1 s apart), optionally more image topics."""
    bag = Bag(path, kind)
    for i, d in enumerate(frames):
        t = T0 + i * SEC
        arr = _to_mm(d) if encoding == "16UC1" else d.astype(np.float32)
        bag.add(INFO, bag.info(i, info_cam or cam, *distortion), t)
        bag.add(DEPTH, bag.image(i, arr, encoding), t + 1)
        for topic, img in (extra or {}).items():
            bag.add(topic, bag.image(i, img, "rgb8"), t + 2)
    bag.close()
    return path


# ------------------------------------------------------------------------------------------------ helpers
def _run(args: list[str], capsys) -> tuple[int, str]:
    rc = main([str(a) for a in args])
    return rc, capsys.readouterr().err


def _core(doc: dict) -> dict:
    """The detection content of a document (no source, timing or recording fields)."""
    return {k: v for k, v in doc.items() if k not in ("source", "recording", "timing_ms")}


def _expected(depth: np.ndarray, cam: ga.Camera, roi=None) -> dict:
    # The command line's defaults: the API's with grasps from up to CLI_OBJECTS objects of a heap.
    cfg = DetectConfig(top_k=5, heap=HeapConfig(objects=CLI_OBJECTS))
    return _core(detect(depth, cam, ga.Gripper(), roi=roi, config=cfg).to_dict())


def _docs(out: Path, stem: str) -> list[dict]:
    return [json.loads(f.read_text()) for f in sorted(out.glob(f"{stem}-*.json"))]


def _index(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "index.jsonl").read_text().splitlines()]


def _error_lines(err: str) -> list[str]:
    return [line for line in err.splitlines() if line.startswith("graspalign: error:")]


# ---------------------------------------------------------------------------------------------------- tests
@pytest.mark.parametrize(("kind", "encoding"), [("sqlite3", "16UC1"), ("mcap", "32FC1"), ("ros1", "16UC1")])
def test_real_frames_match_detect_on_the_same_arrays(tmp_path, capsys, kind, encoding):
    frames = _real_frames()
    cam = ga.load_camera(REAL / "primesense.intr")
    bag = write_stream(tmp_path / ("real.bag" if kind == "ros1" else "real"), kind, frames, encoding, cam)
    rc, err = _run(["detect", bag, "--roi", REAL_ROI, "--no-timing", "--out", tmp_path / "out"], capsys)
    assert rc == 0, err
    docs = _docs(tmp_path / "out", "real")
    assert len(docs) == len(frames)
    # The same arrays through the image path of the same command: the shared float32 .npy files (32FC1),
    # or the millimetres as 16-bit PNG files (16UC1).
    refs = []
    for i, (d, f) in enumerate(zip(frames, sorted(REAL.glob("*/depth_*.npy")), strict=True)):
        if encoding == "32FC1":
            refs.append(tmp_path / f"f{i}.npy")
            shutil.copy(f, refs[-1])
        else:
            refs.append(tmp_path / f"f{i}.png")
            cv2.imwrite(str(refs[-1]), _to_mm(d))
    args = ["--intrinsics", REAL / "primesense.intr", "--roi", REAL_ROI, "--no-timing", "--out", tmp_path / "ref"]
    rc, err = _run(["detect", *refs, *args], capsys)
    assert rc == 0, err
    n_grasps = 0
    for i, doc in enumerate(docs):
        ref = json.loads((tmp_path / "ref" / f"f{i}.json").read_text())
        assert _core(doc) == _core(ref)
        rec = doc["recording"]
        assert rec == {
            "topic": DEPTH,
            "index": i,
            "stamp_ns": (100 + i) * SEC + 250,
            "log_time_ns": T0 + i * SEC + 1,
            "frame_id": "camera_depth_optical_frame",
        }
        n_grasps += len(doc["grasps"])
    assert n_grasps > 0
    rows = _index(tmp_path / "out")
    assert [r["index"] for r in rows] == list(range(len(frames)))
    for r, doc in zip(rows, docs, strict=True):
        assert r["file"] == f"real-{r['index']:06d}.json" and r["stamp_ns"] == doc["recording"]["stamp_ns"]
        assert r["grasps"] == len(doc["grasps"])
        assert r["best_score"] == (doc["grasps"][0]["score"] if doc["grasps"] else None)


@pytest.mark.parametrize("kind", ["mcap", "ros1"])
def test_32fc1_synthetic_sequence_matches_detect_and_finds_the_box(tmp_path, capsys, kind):
    frames = _synthetic()
    name = "seq.bag" if kind == "ros1" else "seq"
    bag = write_stream(tmp_path / name, kind, frames, "32FC1", KINECT)
    got = list(iter_recording(bag))
    assert [f.index for f in got] == list(range(len(frames)))
    for f, d in zip(got, frames, strict=True):
        assert f.depth.dtype == np.float32 and np.array_equal(f.depth, np.nan_to_num(d))
        assert f.camera == KINECT and f.topic == DEPTH and f.frame_id == "camera_depth_optical_frame"
    rc, err = _run(["detect", bag, "--no-timing", "--out", tmp_path / "out"], capsys)
    assert rc == 0, err
    docs = _docs(tmp_path / "out", "seq")
    assert [_core(d) for d in docs] == [_expected(np.nan_to_num(d), KINECT) for d in frames]
    # Ground truth of the first scene: a 60 x 40 x 50 mm box -> the best grasp closes on its 40 mm side.
    assert abs(docs[0]["grasps"][0]["width"] - 0.04) < 0.003


def test_bare_mcap_file_and_16uc1_from_a_bag_folder(tmp_path, capsys):
    frames = _synthetic(("box", "tilted_box"))
    bag = write_stream(tmp_path / "b", "mcap", frames, "16UC1", KINECT)
    mcap = next(bag.glob("*.mcap"))
    expected = [(_to_mm(d).astype(np.float64) * 0.001).astype(np.float32) for d in frames]
    for src in (bag, mcap):
        got = [f.depth for f in iter_recording(src)]
        assert all(np.array_equal(a, b) for a, b in zip(got, expected, strict=True))
    rc, err = _run(["detect", mcap, "--no-timing", "--out", tmp_path / "out"], capsys)
    assert rc == 0, err
    assert [_core(d) for d in _docs(tmp_path / "out", mcap.stem)] == [_expected(d, KINECT) for d in expected]


def _write_realsense(path: Path, frames: list[np.ndarray], unit: float, cam: ga.Camera) -> None:
    """The RealSense SDK's rosbag layout: stream info once at time 0, depth as mono16 in 'Depth Units'."""
    bag = Bag(path, "ros1")
    T = bag.ts.types
    dev = "/device_0/sensor_0"
    bag.add("/file_version", T["std_msgs/msg/UInt32"](data=3), 0)
    bag.add(f"{dev}/option/Depth Units/value", T["std_msgs/msg/Float32"](data=unit), 0)
    bag.add(f"{dev}/Depth_0/info/camera_info", bag.info(0, cam, "Brown Conrady", (0.0,) * 5), 0)
    color = np.zeros((cam.height, cam.width, 3), np.uint8)
    for i, d in enumerate(frames):
        t = T0 + i * SEC // 30
        units = np.round(np.nan_to_num(d) / unit).astype(np.uint16)
        bag.add(f"{dev}/Depth_0/image/data", bag.image(i, units, "mono16", ""), t)
        bag.add("/device_0/sensor_1/Color_0/image/data", bag.image(i, color, "rgb8", ""), t + 1)
    bag.close()


def test_realsense_bag_uses_its_depth_unit_and_picks_the_depth_stream(tmp_path, capsys):
    frames = _synthetic(("box", "cylinder"))
    unit = 1e-4  # 0.1 mm, as a D405 records
    _write_realsense(tmp_path / "rs.bag", frames, unit, KINECT)
    got = list(iter_recording(tmp_path / "rs.bag"))
    assert [f.topic for f in got] == ["/device_0/sensor_0/Depth_0/image/data"] * 2
    for f, d in zip(got, frames, strict=True):
        units = np.round(np.nan_to_num(d) / unit).astype(np.uint16)
        assert np.array_equal(f.depth, (units.astype(np.float64) * unit).astype(np.float32))
        assert abs(float(np.median(f.depth[f.depth > 0])) - float(np.median(d[d > 0]))) < 1e-3  # metres, not 0.1x
    rc, err = _run(["detect", tmp_path / "rs.bag", "--no-timing", "--out", tmp_path / "out"], capsys)
    assert rc == 0, err
    assert "warning" not in err  # Brown Conrady with zero coefficients is no distortion
    docs = _docs(tmp_path / "out", "rs")
    assert [_core(d) for d in docs] == [_expected(f.depth, KINECT) for f in got]
    assert abs(docs[0]["grasps"][0]["width"] - 0.04) < 0.003


def test_compressed_depth_png_and_compressed_depth_header(tmp_path):
    d = _synthetic(("box",))[0]
    mm = _to_mm(d)
    png = cv2.imencode(".png", mm)[1].tobytes()
    z = np.nan_to_num(d).astype(np.float32)
    # compressed_depth_image_transport's 32FC1 coding: inverse depth quantised to uint16 with params A, B.
    # The plugin's defaults: depth_quantization 100, depth_max 10 m.
    qa = np.float32(100.0 * 101.0)
    qb = np.float32(1.0 - qa / np.float32(10.0))
    with np.errstate(divide="ignore"):
        inv = np.where(z > 0, qa / z + qb, 0).astype(np.uint16)
    inv_png = cv2.imencode(".png", inv)[1].tobytes()
    header = lambda a, b: np.array([1], "<i4").tobytes() + np.array([a, b], "<f4").tobytes()  # noqa: E731
    bag = Bag(tmp_path / "c", "sqlite3")
    bag.add(INFO, bag.info(0, KINECT), T0)
    bag.add("/a/compressedDepth", bag.compressed(0, "16UC1; compressedDepth png", header(0, 0) + png), T0 + 1)
    bag.add("/a/compressed", bag.compressed(0, "16UC1; png compressed ", png), T0 + 1)
    bag.add("/b/compressedDepth", bag.compressed(0, "32FC1; compressedDepth", header(qa, qb) + inv_png), T0 + 1)
    bag.add("/c/jpeg", bag.compressed(0, "bgr8; jpeg compressed bgr8", b"\xff\xd8\xff\xe0jpeg"), T0 + 1)
    bag.close()
    expected_mm = (mm.astype(np.float64) * 0.001).astype(np.float32)
    for topic in ("/a/compressedDepth", "/a/compressed"):
        (f,) = iter_recording(tmp_path / "c", topic=topic, info_topic=INFO)
        assert np.array_equal(f.depth, expected_mm)
    (f,) = iter_recording(tmp_path / "c", topic="/b/compressedDepth", info_topic=INFO)
    want = np.where(inv > 0, qa / (inv.astype(np.float32) - qb), 0).astype(np.float32)
    assert np.array_equal(f.depth, want)
    valid = z > 0
    assert np.array_equal(f.depth > 0, valid) and np.max(np.abs(f.depth[valid] - z[valid])) < 0.002
    with pytest.raises(ga.InputError, match=r"c: .*/c/jpeg message 0: unsupported compressed format"):
        list(iter_recording(tmp_path / "c", topic="/c/jpeg", info_topic=INFO))


def test_every_start_duration_select_frames_by_recording_time(tmp_path, capsys):
    frames = _synthetic(("box",)) * 10
    bag = write_stream(tmp_path / "s", "sqlite3", frames, "16UC1", KINECT)
    # Messages at T0 + k s (+1 ns); skip 2 s, take 5 s, every second frame -> messages at 2, 4, 6 s.
    got = list(iter_recording(bag, every=2, start=2.0, duration=5.0))
    assert [f.index for f in got] == [0, 2, 4]
    assert [f.stamp_ns for f in got] == [(100 + k) * SEC + 250 for k in (2, 4, 6)]
    rc, err = _run(["detect", bag, "--every", 2, "--start", 2, "--duration", 5, "--out", tmp_path / "o"], capsys)
    assert rc == 0, err
    assert [r["index"] for r in _index(tmp_path / "o")] == [0, 2, 4]
    assert sorted(p.name for p in (tmp_path / "o").glob("*.json")) == [
        "s-000000.json",
        "s-000002.json",
        "s-000004.json",
    ]


def test_write_bag_poses_match_the_json(tmp_path, capsys):
    frames = _synthetic(("box", "wide_box", "lying_prism"))
    bag = write_stream(tmp_path / "in", "sqlite3", frames, "16UC1", KINECT)
    for mode in ("detect", "realign"):
        out, res = tmp_path / f"o-{mode}", tmp_path / f"res-{mode}"
        rc, err = _run([mode, bag, "--out", out, "--write-bag", res, "--overlay"], capsys)
        assert rc == 0, err
        docs = _docs(out, "in")
        assert len(list(out.glob("in-*.png"))) == len(frames)
        poses, realigned = [], []
        with AnyReader([res]) as r:
            assert {c.topic: c.msgtype for c in r.connections} == {
                "/graspalign/grasps": "geometry_msgs/msg/PoseArray",
                "/graspalign/realignment": "geometry_msgs/msg/PoseStamped",
            }
            for c, t, raw in r.messages():
                m = r.deserialize(raw, c.msgtype)
                (poses if c.topic == "/graspalign/grasps" else realigned).append((t, m))
        assert len(poses) == len(frames)
        for (t, m), doc in zip(poses, docs, strict=True):
            assert t == doc["recording"]["log_time_ns"]
            assert m.header.frame_id == "camera_depth_optical_frame"
            assert m.header.stamp.sec * SEC + m.header.stamp.nanosec == doc["recording"]["stamp_ns"]
            assert len(m.poses) == len(doc["grasps"])
            for p, g in zip(m.poses, doc["grasps"], strict=True):
                q = p.orientation
                R = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
                np.testing.assert_allclose(R, g["rotation"], atol=1e-5)
                np.testing.assert_allclose([p.position.x, p.position.y, p.position.z], g["position"], atol=1e-6)
        with_realign = [d for d in docs if d["realignment"] is not None]
        assert len(realigned) == len(with_realign)
        for (_, m), doc in zip(realigned, with_realign, strict=True):
            T = np.asarray(doc["realignment"]["camera_pose"])
            np.testing.assert_allclose([m.pose.position.x, m.pose.position.y, m.pose.position.z], T[:3, 3], atol=1e-6)
            q = m.pose.orientation
            np.testing.assert_allclose(Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix(), T[:3, :3], atol=1e-5)
        if mode == "realign":
            assert with_realign  # the lying prism's sloped faces give a realignment
            exp = realign_detection((_to_mm(frames[2]).astype(np.float64) * 0.001).astype(np.float32), KINECT)
            assert docs[2]["realignment"] == exp.to_dict()["realignment"]


# -------------------------------------------------------------------------------------------- bad input
def test_truncated_sqlite3_bag_gives_one_line_and_exit_2(tmp_path, capsys):
    bag = write_stream(tmp_path / "t3", "sqlite3", _synthetic(("box", "cylinder")), "16UC1", KINECT)
    f = next(bag.glob("*.db3"))
    os.truncate(f, f.stat().st_size * 2 // 3)  # SQLite cannot open it: nothing is readable
    rc, err = _run(["detect", bag, "--out", tmp_path / "o"], capsys)
    assert rc == 2
    (line,) = _error_lines(err)
    assert str(bag) in line and "truncated" in line, line
    assert len(err.splitlines()) == 1


@pytest.mark.parametrize("layout", ["ros1", "realsense", "mcap-folder", "mcap-file"])
def test_truncated_bag_keeps_the_frames_before_the_cut(tmp_path, capsys, layout):
    frames = _synthetic(("box", "cylinder", "clutter", "wide_box", "lying_prism", "tilted_box"))
    if layout == "ros1":
        bag = cut = write_stream(tmp_path / "cut.bag", "ros1", frames, "16UC1", KINECT)
    elif layout == "realsense":
        bag = cut = tmp_path / "cut.bag"
        _write_realsense(bag, frames, 0.001, KINECT)
    else:
        bag = write_stream(tmp_path / "cut", "mcap", frames, "16UC1", KINECT)
        cut = next(bag.glob("*.mcap"))
        bag = bag if layout == "mcap-folder" else cut
    whole = [f.depth for f in iter_recording(bag)]
    os.truncate(cut, cut.stat().st_size * 2 // 3)  # the index or summary at the end and the last frames are gone
    rc, err = _run(["detect", bag, "--no-timing", "--out", tmp_path / "o"], capsys)
    assert rc == 2
    (line,) = _error_lines(err)
    assert str(bag) in line and "truncated" in line, line
    warns = [x for x in err.splitlines() if x.startswith("graspalign: warning:")]
    assert any("index is missing or damaged" in x for x in warns)
    rows = _index(tmp_path / "o")
    assert 1 <= len(rows) < len(frames) and [r["index"] for r in rows] == list(range(len(rows)))
    docs = _docs(tmp_path / "o", bag.stem)
    assert [_core(d) for d in docs] == [_expected(d, KINECT) for d in whole[: len(rows)]]


def test_corrupt_message_keeps_the_frames_before_it(tmp_path, capsys):
    frames = _synthetic(("box", "cylinder", "clutter", "wide_box"))
    bag = Bag(tmp_path / "c", "sqlite3")
    for i, d in enumerate(frames):
        bag.add(INFO, bag.info(i, KINECT), T0 + i * SEC)
        msg = bag.image(i, _to_mm(d), "16UC1")
        bag.add(DEPTH, msg, T0 + i * SEC + 1, raw=b"\x00\x01\x00\x00\xff\xff\xff\xff" if i == 2 else None)
    bag.close()
    rc, err = _run(["detect", tmp_path / "c", "--no-timing", "--out", tmp_path / "o"], capsys)
    assert rc == 2
    (line,) = _error_lines(err)
    assert str(tmp_path / "c") in line and "corrupt" in line
    assert [r["index"] for r in _index(tmp_path / "o")] == [0, 1]
    want = [_expected((_to_mm(d).astype(np.float64) * 0.001).astype(np.float32), KINECT) for d in frames[:2]]
    assert [_core(d) for d in _docs(tmp_path / "o", "c")] == want


def test_wrong_topic_type_unsupported_encoding_mismatched_info_and_ambiguity(tmp_path, capsys):
    d = _synthetic(("box",))
    color = np.zeros((480, 640, 3), np.uint8)
    bag = write_stream(tmp_path / "b", "sqlite3", d * 2, "16UC1", KINECT, extra={"/camera/color/image_raw": color})
    cases = [
        (["--topic", INFO], f"topic {INFO} is sensor_msgs/msg/CameraInfo, not sensor_msgs/Image"),
        (["--topic", "/camera/color/image_raw", "--info-topic", INFO], "unsupported depth encoding 'rgb8'"),
        (["--topic", "/nope"], "no topic '/nope'; image topics: /camera/color/image_raw"),
        (["--info-topic", DEPTH], "(--info-topic)"),
    ]
    for extra, reason in cases:
        rc, err = _run(["detect", bag, *extra, "--out", tmp_path / "o"], capsys)
        assert rc == 2
        (line,) = _error_lines(err)
        assert line.startswith(f"graspalign: error: {tmp_path / 'b'}: ") and reason in line, line
    # The colour topic is not named 'depth': the depth topic is chosen without --topic.
    assert _run(["detect", bag, "--out", tmp_path / "o"], capsys)[0] == 0
    # CameraInfo of another size: refused, unless --intrinsics overrides it.
    small = write_stream(tmp_path / "m", "mcap", d, "16UC1", KINECT, info_cam=KINECT.scaled(0.5))
    rc, err = _run(["detect", small, "--out", tmp_path / "o2"], capsys)
    assert rc == 2
    (line,) = _error_lines(err)
    assert str(small) in line and f"is 640x480 but the CameraInfo on {INFO} is 320x240" in line
    intr = tmp_path / "k.json"
    intr.write_text(json.dumps(KINECT.to_dict()))
    assert _run(["detect", small, "--intrinsics", intr, "--out", tmp_path / "o3"], capsys)[0] == 0
    # Two depth topics: a clear error listing both.
    two = Bag(tmp_path / "two", "sqlite3")
    for topic in ("/cam1/depth/image_raw", "/cam2/depth/image_raw"):
        two.add(topic, two.image(0, _to_mm(d[0]), "16UC1"), T0)
    two.close()
    assert [t for t, _, _ in depth_topics(tmp_path / "two")] == ["/cam1/depth/image_raw", "/cam2/depth/image_raw"]
    rc, err = _run(["detect", tmp_path / "two", "--out", tmp_path / "o4"], capsys)
    assert rc == 2
    (line,) = _error_lines(err)
    assert "2 candidate depth topics, choose one with --topic: /cam1/depth/image_raw" in line
    assert "/cam2/depth/image_raw" in line


def test_distortion_is_named_in_one_warning(tmp_path, capsys):
    d = _synthetic(("box",)) * 3
    bag = write_stream(
        tmp_path / "w", "sqlite3", d, "16UC1", KINECT, distortion=("plumb_bob", (0.1, -0.05, 0.0, 0.0, 0.0))
    )
    with pytest.warns(RecordingWarning, match="distortion model 'plumb_bob'"):
        assert len(list(iter_recording(bag))) == 3
    rc, err = _run(["detect", bag, "--out", tmp_path / "o"], capsys)
    assert rc == 0
    warns = [line for line in err.splitlines() if line.startswith("graspalign: warning:")]
    assert len(warns) == 1 and "plumb_bob" in warns[0] and str(bag) in warns[0]
    # A fisheye model is no pinhole even with zero coefficients; plumb_bob with zeros is.
    fish = write_stream(tmp_path / "f", "mcap", d[:1], "16UC1", KINECT, distortion=("equidistant", (0.0,) * 4))
    with pytest.warns(RecordingWarning, match="'equidistant'"):
        list(iter_recording(fish))
    plain = write_stream(tmp_path / "p", "mcap", d[:1], "16UC1", KINECT)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RecordingWarning)
        assert len(list(iter_recording(plain))) == 1


def test_no_camera_info_needs_intrinsics(tmp_path, capsys):
    bag = Bag(tmp_path / "n", "mcap")
    bag.add(DEPTH, bag.image(0, _to_mm(_synthetic(("box",))[0]), "16UC1"), T0)
    bag.close()
    rc, err = _run(["detect", tmp_path / "n", "--out", tmp_path / "o"], capsys)
    assert rc == 2 and "give --intrinsics FILE" in _error_lines(err)[0]
    intr = tmp_path / "k.json"
    intr.write_text(json.dumps(KINECT.to_dict()))
    assert _run(["detect", tmp_path / "n", "--intrinsics", intr, "--out", tmp_path / "o"], capsys)[0] == 0
    shutil.rmtree(tmp_path / "o")


def test_fov_is_refused_for_recordings_and_images_still_work_beside_them(tmp_path, capsys):
    d = _synthetic(("box",))[0]
    bag = write_stream(tmp_path / "r", "sqlite3", [d], "16UC1", KINECT)
    rc, err = _run(["detect", bag, "--fov", 57, "--out", tmp_path / "o"], capsys)
    assert rc == 2 and "--fov is not used with recordings" in _error_lines(err)[0]
    png = tmp_path / "one.png"
    cv2.imwrite(str(png), _to_mm(d))
    rc, err = _run(
        ["detect", bag, png, "--intrinsics", _intr(tmp_path), "--no-timing", "--out", tmp_path / "o"], capsys
    )
    assert rc == 0, err
    a, b = (
        json.loads((tmp_path / "o" / "r-000000.json").read_text()),
        json.loads((tmp_path / "o" / "one.json").read_text()),
    )
    assert a["source"] == str(bag) and _core(a) == _core(b)


def _intr(tmp_path: Path) -> Path:
    intr = tmp_path / "kinect.json"
    intr.write_text(json.dumps(KINECT.to_dict()))
    return intr


def test_bench_recording_runs(tmp_path, capsys):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import bench_recording

    assert bench_recording.main_(["--frames", "3", "--repeats", "1", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "| sqlite3 |" in out and "| ros1    |" in out
    doc = json.loads((tmp_path / "bench_recording.json").read_text())
    assert len(doc["cli_fps"]["mcap"]) == 1 and doc["frames"] == 3


def test_bag_folder_without_metadata_reads_its_storage_file(tmp_path, capsys):
    frames = _synthetic(("box", "cylinder"))
    bag = write_stream(tmp_path / "k", "sqlite3", frames, "16UC1", KINECT)
    (bag / "metadata.yaml").unlink()  # as a recorder that was killed leaves it
    with pytest.warns(RecordingWarning, match="no metadata.yaml"):
        got = [f.depth for f in iter_recording(bag)]
    assert all(
        np.array_equal(a, (_to_mm(d).astype(np.float64) * 0.001).astype(np.float32))
        for a, d in zip(got, frames, strict=True)
    )
    rc, err = _run(["detect", bag, "--out", tmp_path / "o"], capsys)
    assert rc == 0 and len(_index(tmp_path / "o")) == 2
    assert "graspalign: warning:" in err


def test_blank_frame_is_listed_and_the_run_goes_on(tmp_path, capsys):
    box = _synthetic(("box",))[0]
    frames = [box, np.zeros_like(box), box]  # the sensor lost every pixel once
    bag = write_stream(tmp_path / "z", "sqlite3", frames, "16UC1", KINECT)
    rc, err = _run(["detect", bag, "--out", tmp_path / "o"], capsys)
    assert rc == 0, err
    rows = _index(tmp_path / "o")
    assert [r["file"] for r in rows] == ["z-000000.json", None, "z-000002.json"]
    assert "no valid pixel" in rows[1]["error"] and rows[1]["grasps"] is None
    assert rows[0]["grasps"] == rows[2]["grasps"] > 0
    assert "1 without valid depth skipped" in err


def test_outputs_never_overwrite_the_recording(tmp_path, capsys):
    """--write-bag naming the input bag folder, or an output name that is a hard link to the input file: one
    error line, exit 2, the recording byte-identical."""
    bag = write_stream(tmp_path / "b", "mcap", _synthetic(("box",)), "16UC1", KINECT)
    mcap = next(bag.glob("*.mcap"))
    before = mcap.read_bytes()
    rc, err = _run(["detect", bag, "--no-timing", "--out", tmp_path / "out", "--write-bag", bag], capsys)
    assert rc == 2 and len(_error_lines(err)) == 1 and "input recording" in err
    assert mcap.read_bytes() == before
    out = tmp_path / "linked"
    out.mkdir()
    os.link(mcap, out / "index.jsonl")  # the index's name is the recording itself
    rc, err = _run(["detect", mcap, "--no-timing", "--out", out], capsys)
    assert rc == 2 and len(_error_lines(err)) == 1 and "would overwrite an input file" in err
    assert mcap.read_bytes() == before


def test_push_per_frame_of_a_recording(tmp_path, capsys):
    """--push on a recording: the frame of the demo's wide box (no grasp) gets a push, the box frame none;
    the same push as the API plans on the same array."""
    from graspalign.push import plan_push

    frames = _synthetic(("box", "wide_box"))
    bag = write_stream(tmp_path / "seq", "mcap", frames, "32FC1", KINECT)
    rc, err = _run(["detect", bag, "--no-timing", "--push", "--out", tmp_path / "out"], capsys)
    assert rc == 0, err
    box, wide = _docs(tmp_path / "out", "seq")
    assert box["grasps"] and box["push"] is None
    assert wide["grasps"] == [] and wide["push"] is not None
    det = detect(np.nan_to_num(frames[1]), KINECT, config=DetectConfig(heap=HeapConfig(objects=CLI_OBJECTS)))
    want = plan_push(
        np.nan_to_num(frames[1]), KINECT, ga.Gripper(), allowed=det.workspace_mask, target_mask=det.surface_mask
    )
    assert want is not None and wide["push"] == want.to_json()
