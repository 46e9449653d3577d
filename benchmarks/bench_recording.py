"""Throughput of ``graspalign detect RECORDING --out DIR`` on one core (no overlays).

Writes a 640x480 recording of ``--frames`` frames (default 300: the six synthetic demo scenes with Kinect v1
noise, five noise seeds each, cycled; depth ``16UC1`` in millimetres with a CameraInfo per frame, 1/30 s
apart) once per format (ROS 2 sqlite3, ROS 2 mcap, ROS 1 .bag), then runs the whole command in this process
(reading, decoding, detection, one JSON per frame, ``index.jsonl``) ``--repeats`` times per format, the
formats taking turns, and prints the median frames/s, by wall time and per second of this process's CPU time
(the honest number on a machine shared with other work: one core's worth of computation), with the reading
alone (``iter_recording``) and ``detect`` alone (on arrays in memory) beside it. Bag writing is excluded.

Usage::

    .venv/bin/python benchmarks/bench_recording.py [--frames 300] [--repeats 5] [--out DIR]
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import _common as C  # first: sets the single-thread environment before numpy loads
import numpy as np

from graspalign.cli import main
from graspalign.pipeline import detect
from graspalign.recording import iter_recording

FORMATS = ("sqlite3", "mcap", "ros1")


def _frames(n: int) -> list[np.ndarray]:
    scenes = list(C.demo_scenes(C.KINECT).values())
    unique = [
        C.render(scene, C.KINECT, pose, noise=C.DepthNoise(), rng=np.random.default_rng([11, s, i])).depth
        for s in range(5)
        for i, (scene, pose) in enumerate(scenes)
    ][:n]
    return [unique[k % len(unique)] for k in range(n)]


def write_recording(path: Path, kind: str, frames: list[np.ndarray]) -> Path:
    """A driver-like recording: CameraInfo + 16UC1 depth per frame at 30 Hz."""
    from rosbags.rosbag1 import Writer as Writer1
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as Writer2
    from rosbags.typesys import Stores, get_typestore

    ros1 = kind == "ros1"
    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    T = ts.types
    ser = ts.serialize_ros1 if ros1 else ts.serialize_cdr
    w = Writer1(path) if ros1 else Writer2(path, version=8, storage_plugin=StoragePlugin[kind.upper()])
    cam = C.KINECT
    K = np.array([cam.fx, 0, cam.cx, 0, cam.fy, cam.cy, 0, 0, 1], dtype=np.float64)
    with w:
        img_c = w.add_connection("/camera/depth/image_rect_raw", "sensor_msgs/msg/Image", typestore=ts)
        info_c = w.add_connection("/camera/depth/camera_info", "sensor_msgs/msg/CameraInfo", typestore=ts)
        for i, d in enumerate(frames):
            t = 1_700_000_000_000_000_000 + i * 33_333_333
            stamp = T["builtin_interfaces/msg/Time"](sec=t // 10**9, nanosec=t % 10**9)
            seq = {"seq": i} if ros1 else {}
            hdr = T["std_msgs/msg/Header"](stamp=stamp, frame_id="camera_depth_optical_frame", **seq)
            names = ("D", "K", "R", "P") if ros1 else ("d", "k", "r", "p")
            vals = (np.zeros(5), K, np.eye(3).reshape(-1), np.zeros(12))
            roi = T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
            info = T["sensor_msgs/msg/CameraInfo"](
                header=hdr,
                height=cam.height,
                width=cam.width,
                distortion_model="plumb_bob",
                binning_x=0,
                binning_y=0,
                roi=roi,
                **dict(zip(names, vals, strict=True)),
            )
            mm = np.round(np.nan_to_num(d) * 1000).astype(np.uint16)
            img = T["sensor_msgs/msg/Image"](
                header=hdr,
                height=cam.height,
                width=cam.width,
                encoding="16UC1",
                is_bigendian=0,
                step=cam.width * 2,
                data=mm.view(np.uint8).reshape(-1),
            )
            w.write(info_c, t, ser(info, info.__msgtype__))
            w.write(img_c, t + 1, ser(img, img.__msgtype__))
    return path


def main_(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", type=Path, default=Path("out/bench-recording"))
    a = ap.parse_args(argv)
    C.single_thread()
    frames = _frames(a.frames)
    tmp = Path(tempfile.mkdtemp(prefix="bench-recording-"))
    try:
        bags = {k: write_recording(tmp / ("rec.bag" if k == "ros1" else f"rec-{k}"), k, frames) for k in FORMATS}
        size_mb = {
            k: sum(f.stat().st_size for f in ([p] if p.is_file() else p.iterdir())) / 1e6 for k, p in bags.items()
        }
        cli_fps: dict[str, list[float]] = {k: [] for k in FORMATS}
        cpu_fps: dict[str, list[float]] = {k: [] for k in FORMATS}
        read_fps: dict[str, list[float]] = {k: [] for k in FORMATS}
        detect_fps: list[float] = []
        detect_cpu_fps: list[float] = []
        depths = [f.depth for f in iter_recording(bags["sqlite3"])]
        cam = C.KINECT
        for r in range(a.repeats + 1):  # the first round warms caches and is not counted
            for k in FORMATS:
                out = tmp / f"out-{k}"
                shutil.rmtree(out, ignore_errors=True)
                t0, c0 = time.perf_counter(), time.process_time()
                rc = main(["detect", str(bags[k]), "--out", str(out), "-q"])
                dt, dc = time.perf_counter() - t0, time.process_time() - c0
                assert rc == 0 and len(list(out.glob("*.json"))) == a.frames
                t1 = time.perf_counter()
                n = sum(1 for _ in iter_recording(bags[k]))
                dr = time.perf_counter() - t1
                if r:
                    cli_fps[k].append(a.frames / dt)
                    cpu_fps[k].append(a.frames / dc)
                    read_fps[k].append(n / dr)
            t2, c2 = time.perf_counter(), time.process_time()
            for d in depths:
                detect(d, cam)
            if r:
                detect_fps.append(len(depths) / (time.perf_counter() - t2))
                detect_cpu_fps.append(len(depths) / (time.process_time() - c2))
        med = statistics.median
        rows = [
            [
                k,
                f"{size_mb[k]:.0f}",
                med(cli_fps[k]),
                min(cli_fps[k]),
                max(cli_fps[k]),
                med(cpu_fps[k]),
                med(read_fps[k]),
            ]
            for k in FORMATS
        ]
        title = (
            f"graspalign detect RECORDING --out DIR, {a.frames} frames 640x480 16UC1, one core, "
            f"median of {a.repeats} runs (frames/s)"
        )
        head = ["format", "MB", "CLI wall", "min", "max", "CLI per CPU s", "read only (wall)"]
        print(C.format_table(head, rows, title=title))
        print(
            f"detect() alone on the same arrays: {med(detect_fps):.0f} frames/s wall, {med(detect_cpu_fps):.0f} "
            f"per CPU second (median of {a.repeats})"
        )
        info = C.machine_info()
        print(
            f"machine: {info['cpu_model']}, {info['cores_available']} cores available, load "
            f"{info['load_average_1_5_15']}, Python {sys.version.split()[0]}, git {info['git_head']}"
        )
        C.write_json(
            a.out / "bench_recording.json",
            {
                "machine": info,
                "frames": a.frames,
                "repeats": a.repeats,
                "cli_fps": cli_fps,
                "cli_cpu_fps": cpu_fps,
                "read_fps": read_fps,
                "detect_fps": detect_fps,
                "detect_cpu_fps": detect_cpu_fps,
                "size_mb": size_mb,
            },
        )
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main_())
