#!/usr/bin/env python3
"""Open3D peer of the plane-fit benchmark.

Builds the Rust example `plane_peer` (release), which exports the full-resolution cloud of a
depth PNG as .npy and times depthflow's fit_plane at a fixed iteration count; then runs
Open3D's `segment_plane` on the very same cloud with the same threshold and iteration count
and prints both side by side. Plane error is the angle (and offset) against a careful
reference: iterated least-squares refits (PCA) of the consensus set of the best plane.

Needs `pip install open3d-cpu numpy` (Open3D also wants libusb-1.0-0 and libgomp1 from apt).
Usage (from the workspace root):
    python3 services/segment/benches/peers/open3d_plane.py [depth.png] [--threads N]
Defaults: the TUM fr1/desk frame 1, threshold 0.01 m, 1000 iterations.
"""
import argparse
import json
import os
import subprocess
import tempfile
import time

import numpy as np


def reference_plane(pts, plane, thr, rounds=10):
    """Iterated PCA refit of the consensus of `plane` at `thr`."""
    p = np.asarray(plane, dtype=np.float64)
    for _ in range(rounds):
        d = np.abs(pts @ p[:3] + p[3])
        sel = pts[d < thr]
        c = sel.mean(axis=0)
        _, _, vt = np.linalg.svd(sel - c, full_matrices=False)
        n = vt[-1]
        q = np.array([n[0], n[1], n[2], -n @ c])
        if q[3] < 0:
            q = -q
        if np.allclose(q, p, atol=1e-10):
            break
        p = q
    return p


def angle_deg(a, b):
    a = np.asarray(a[:3]) / np.linalg.norm(a[:3])
    b = np.asarray(b[:3]) / np.linalg.norm(b[:3])
    return float(np.degrees(np.arccos(min(1.0, abs(a @ b)))))


def main():
    ap = argparse.ArgumentParser()
    here = os.path.dirname(os.path.abspath(__file__))
    root = os.path.abspath(os.path.join(here, "../../../.."))
    ap.add_argument("depth", nargs="?",
                    default=os.path.join(root, "../shared/data/tum-fr1-desk/1_depth.png"))
    ap.add_argument("--intrinsics", default="520.9,521.0,325.1,249.7")
    ap.add_argument("--unit", type=float, default=1.0 / 5000.0)
    ap.add_argument("--threshold", type=float, default=0.01)
    ap.add_argument("--iterations", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", type=int, default=0,
                    help="OMP threads for Open3D (0 = its default)")
    ap.add_argument("--profile", default="release",
                    help="cargo profile of the Rust side (dev: no release build needed)")
    ap.add_argument("--cargo-target-dir", default=os.environ.get("CARGO_TARGET_DIR"))
    a = ap.parse_args()
    if a.threads:
        os.environ["OMP_NUM_THREADS"] = str(a.threads)
    import open3d as o3d  # after OMP_NUM_THREADS

    fx, fy, cx, cy = a.intrinsics.split(",")
    with tempfile.TemporaryDirectory() as tmp:
        npy = os.path.join(tmp, "cloud.npy")
        env = dict(os.environ)
        if a.cargo_target_dir:
            env["CARGO_TARGET_DIR"] = a.cargo_target_dir
        cmd = ["cargo", "run", "--quiet", "--profile", a.profile, "-p", "depthflow-segment",
               "--example", "plane_peer", "--", a.depth, npy, fx, fy, cx, cy,
               str(a.unit), str(a.threshold), str(a.iterations), str(a.repeats)]
        out = subprocess.run(cmd, cwd=root, env=env, check=True, capture_output=True, text=True)
        rust = [json.loads(l) for l in out.stdout.splitlines() if l.startswith("{")]
        pts = np.load(npy).astype(np.float64)

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    times = []
    for r in range(a.repeats):
        o3d.utility.random.seed(r)
        t = time.perf_counter()
        plane, inl = pcd.segment_plane(distance_threshold=a.threshold, ransac_n=3,
                                       num_iterations=a.iterations, probability=1.0)
        times.append((time.perf_counter() - t) * 1e3)
    plane = np.asarray(plane)
    if plane[3] < 0:
        plane = -plane
    o3d_row = {"method": "open3d segment_plane", "ms": float(np.median(times)),
               "plane": plane.tolist(), "inliers": len(inl), "iterations": a.iterations}
    ref = reference_plane(pts, max(rust + [o3d_row], key=lambda r: r["inliers"])["plane"],
                          a.threshold)
    print(f"cloud: {a.depth}, {len(pts)} points, threshold {a.threshold} m, "
          f"{a.iterations} iterations, open3d threads: {a.threads or 'default'}, "
          f"rust profile: {a.profile} (one thread)")
    print(f"{'method':24} {'median ms':>10} {'angle err deg':>14} {'d err mm':>9} {'inliers':>9}")
    for r in rust + [o3d_row]:
        print(f"{r['method']:24} {r['ms']:10.2f} {angle_deg(r['plane'], ref):14.4f} "
              f"{abs(r['plane'][3] - ref[3]) * 1e3:9.2f} {r['inliers']:9d}")
    for r in rust:
        print(f"speed-up {r['method']} vs open3d: {o3d_row['ms'] / r['ms']:.1f}x")


if __name__ == "__main__":
    main()
