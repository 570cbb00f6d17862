#!/usr/bin/env python3
"""Times Open3D's estimate_normals and farthest_point_down_sample against multigrasp-geometry
on the same cloud files, and prints speed ratios and angular errors against ground truth.

Usage (from the repository root):
    python3 crates/geometry/scripts/compare_open3d.py [--venv /var/tmp/o3d-venv] [--noise 0.0005 0.002]

Creates the virtual environment and installs open3d-cpu from PyPI on first use (Open3D also
needs the system library libusb-1.0-0: `apt-get install libusb-1.0-0`). The Rust side
(examples/open3d_compare.rs) writes each synthetic scene as PLY with analytic normals and
reports its own timings; this script loads the same PLY into Open3D.
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

RADIUS_M = 0.015
MAX_NN = 30
FPS_SAMPLES = 1024


def ensure_venv(venv):
    python = os.path.join(venv, "bin", "python")
    if not os.path.exists(python):
        subprocess.check_call([sys.executable, "-m", "venv", venv])
    probe = subprocess.run([python, "-c", "import open3d, numpy"], capture_output=True)
    if probe.returncode != 0:
        subprocess.check_call([python, "-m", "pip", "install", "-q", "open3d-cpu", "numpy"])
    return python


def open3d_side(ply, repeats):
    """Runs inside the venv: Open3D timings and errors on one PLY file."""
    import numpy as np
    import open3d as o3d

    base = o3d.io.read_point_cloud(ply)
    truth = np.asarray(base.normals).copy()
    xyz = np.asarray(base.points).copy()

    def median_ms(fn):
        times = []
        for _ in range(repeats):
            t = time.perf_counter()
            fn()
            times.append((time.perf_counter() - t) * 1e3)
        return float(np.median(times))

    def normals(param):
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz))
        pc.estimate_normals(search_param=param)
        return np.asarray(pc.normals)

    def error_deg(est):
        dot = np.abs(np.sum(est * truth, axis=1)).clip(0.0, 1.0)
        return float(np.degrees(np.arccos(dot)).mean())

    hybrid = o3d.geometry.KDTreeSearchParamHybrid(radius=RADIUS_M, max_nn=MAX_NN)
    radius = o3d.geometry.KDTreeSearchParamRadius(radius=RADIUS_M)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz))
    return {
        "o3d_version": o3d.__version__,
        "o3d_hybrid_ms": median_ms(lambda: normals(hybrid)),
        "o3d_hybrid_err_deg": error_deg(normals(hybrid)),
        "o3d_radius_ms": median_ms(lambda: normals(radius)),
        "o3d_radius_err_deg": error_deg(normals(radius)),
        "o3d_fps_ms": median_ms(lambda: pc.farthest_point_down_sample(FPS_SAMPLES)),
    }


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--venv", default="/var/tmp/o3d-venv")
    ap.add_argument("--noise", type=float, nargs="+", default=[0.0005, 0.002])
    ap.add_argument("--points", type=int, default=20000)
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--inner-ply", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.inner_ply:
        print(json.dumps(open3d_side(args.inner_ply, args.repeats)))
        return

    python = ensure_venv(args.venv)
    out = tempfile.mkdtemp(prefix="mg-o3d-")
    subprocess.check_call(["cargo", "build", "--release", "-q", "-p", "multigrasp-geometry", "--example", "open3d_compare"])
    target = os.environ.get("CARGO_TARGET_DIR", "target")
    exe = os.path.join(target, "release", "examples", "open3d_compare")
    print(f"{'noise':>7} | {'normals ms (ours radius / o3d hybrid / o3d radius)':>52} | {'ratio':>5} | "
          f"{'mean err deg (ours radius / ours hybrid / o3d hybrid / o3d radius)':>66} | {'FPS ms (ours / o3d)':>20} | ratio")
    for noise in args.noise:
        ours = json.loads(subprocess.check_output([exe, out, str(noise), str(args.points), str(args.repeats)]))
        theirs = json.loads(subprocess.check_output(
            [python, os.path.abspath(__file__), "--inner-ply", ours["ply"], "--repeats", str(args.repeats)]))
        r = {**ours, **theirs}
        print(f"{noise:>7} | {r['normals_radius_ms']:>15.1f} / {r['o3d_hybrid_ms']:>15.1f} / {r['o3d_radius_ms']:>15.1f} | "
              f"{r['o3d_hybrid_ms'] / r['normals_radius_ms']:>5.1f} | "
              f"{r['normals_radius_err_deg']:>15.2f} / {r['normals_hybrid_err_deg']:>15.2f} / "
              f"{r['o3d_hybrid_err_deg']:>15.2f} / {r['o3d_radius_err_deg']:>15.2f} | "
              f"{r['fps_ms']:>8.2f} / {r['o3d_fps_ms']:>8.2f} | {r['o3d_fps_ms'] / r['fps_ms']:.1f}")
        print("  " + json.dumps(r), file=sys.stderr)


if __name__ == "__main__":
    main()
