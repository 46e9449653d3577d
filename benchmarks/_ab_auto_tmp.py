import sys, time
sys.path.insert(0, "benchmarks")
import _common as C
import numpy as np
import bench_ab
from graspalign.pipeline import detect, DetectConfig
old_pipe, old_camm = bench_ab._load_old(sys.argv[1])
real, _ = C.real_frames()
names = sys.argv[2].split(",") if len(sys.argv) > 2 else ["real_clutter_1", "real_clutter_0", "real_single_object_0"]
for name in names:
    f = [x for x in real if x.name == name][0]
    cam_o = old_camm.Camera(**{k: getattr(f.camera, k) for k in ("fx","fy","cx","cy","width","height")})
    cn, co = DetectConfig(), old_pipe.DetectConfig()
    A = lambda: detect(f.depth, f.camera, roi=None, config=cn)
    B = lambda: old_pipe.detect(f.depth, cam_o, roi=None, config=co)
    for _ in range(5): A(); B()
    ta, tb = [], []
    for i in range(60):
        for fn, acc in ((A, ta), (B, tb)) if i % 2 else ((B, tb), (A, ta)):
            t = time.perf_counter(); fn(); acc.append(time.perf_counter() - t)
    ta, tb = np.array(ta)*1e3, np.array(tb)*1e3
    print(f"{name}: new {np.median(ta):.2f} old {np.median(tb):.2f} ratio {np.median(ta/tb):.3f}  min {ta.min():.2f}/{tb.min():.2f}")
