#!/usr/bin/env python3
"""Peer benchmark: depthflow-reduce landmark Isomap vs scikit-learn Isomap on identical data.

The Rust example `isomap_peer` generates the noisy swiss roll (n x dim), writes it as .npy to
a temp folder, and times its own fit and per-vector embedding; this script then fits
scikit-learn's (exact, all-pairs) Isomap on the same files and prints both side by side,
with the pairwise-distance correlation of each embedding to the known intrinsic coordinates.

    pip install scikit-learn
    python3 services/reduce/benches/peers/sklearn_isomap.py [--n 4000 --dim 1000]

Run from the workspace root (or pass --manifest-path). CARGO_TARGET_DIR is honoured.
"""
import argparse
import json
import os
import subprocess
import tempfile
import time

import numpy as np
from sklearn.manifold import Isomap


def dist_corr(a, b, m=600, seed=0):
    idx = np.random.default_rng(seed).choice(len(a), size=min(m, len(a)), replace=False)
    da = np.linalg.norm(a[idx, None, :] - a[None, idx, :], axis=-1)[np.triu_indices(len(idx), 1)]
    db = np.linalg.norm(b[idx, None, :] - b[None, idx, :], axis=-1)[np.triu_indices(len(idx), 1)]
    return float(np.corrcoef(da, db)[0, 1])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=4000)
    ap.add_argument("--dim", type=int, default=1000)
    ap.add_argument("--k", type=int, default=10)
    ap.add_argument("--components", type=int, default=2)
    ap.add_argument("--landmarks", type=int, default=256)
    ap.add_argument("--manifest-path", default=None)
    ap.add_argument("--transform-queries", type=int, default=100,
                    help="queries embedded one at a time by scikit-learn")
    args = ap.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        cmd = ["cargo", "run", "--release", "-q", "-p", "depthflow-reduce",
               "--example", "isomap_peer"]
        if args.manifest_path:
            cmd += ["--manifest-path", args.manifest_path]
        cmd += ["--", tmp, str(args.n), str(args.dim), str(args.k), str(args.components),
                str(args.landmarks)]
        rust = json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True,
                                         env=os.environ).stdout.strip().splitlines()[-1])
        x = np.load(os.path.join(tmp, "train.npy"))
        q = np.load(os.path.join(tmp, "queries.npy"))
        intr = np.load(os.path.join(tmp, "train_intrinsic.npy"))
        qintr = np.load(os.path.join(tmp, "queries_intrinsic.npy"))
        r_emb = np.load(os.path.join(tmp, "rust_embedding.npy"))
        r_qemb = np.load(os.path.join(tmp, "rust_query_embedding.npy"))

    iso = Isomap(n_neighbors=args.k, n_components=args.components)
    t0 = time.perf_counter()
    s_emb = iso.fit_transform(x)
    sk_fit = time.perf_counter() - t0
    nq = min(args.transform_queries, len(q))
    t1 = time.perf_counter()
    for i in range(nq):
        iso.transform(q[i:i + 1])
    sk_one = (time.perf_counter() - t1) / nq * 1e6
    t2 = time.perf_counter()
    s_qemb = iso.transform(q)
    sk_batch = (time.perf_counter() - t2) / len(q) * 1e6

    print(f"data: noisy swiss roll n={args.n} dim={args.dim} k={args.k} "
          f"components={args.components} (Rust: {args.landmarks} landmarks, MaxMin)")
    print(f"{'':34}{'depthflow-reduce':>18}{'scikit-learn':>16}{'ratio':>9}")
    print(f"{'fit (s)':34}{rust['fit_s']:>18.3f}{sk_fit:>16.3f}{sk_fit / rust['fit_s']:>8.1f}x")
    print(f"{'embed one vector (us)':34}{rust['transform_us']:>18.1f}{sk_one:>16.1f}"
          f"{sk_one / rust['transform_us']:>8.1f}x")
    print(f"{'embed in batch, per vector (us)':34}{'-':>18}{sk_batch:>16.1f}")
    print(f"{'train dist. corr. to intrinsic':34}{dist_corr(r_emb, intr):>18.4f}"
          f"{dist_corr(s_emb, intr):>16.4f}")
    print(f"{'query dist. corr. to intrinsic':34}{dist_corr(r_qemb, qintr):>18.4f}"
          f"{dist_corr(s_qemb, qintr):>16.4f}")


if __name__ == "__main__":
    main()
