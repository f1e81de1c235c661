"""Cost of the 2-D projections in the context figures: UMAP on a fresh environment, UMAP warm, PCA.

UMAP (umap-learn, with pynndescent) compiles its numba functions on first use and caches them
on disk; a fresh environment (a new virtual environment, or a new machine) has no cache, so its
first projection pays the whole compilation. Each measurement runs in a new process:

* cold: numba's cache pointed at an empty folder (``NUMBA_CACHE_DIR``), as on a fresh install;
* warm: the same folder again, now holding the compiled code;
* PCA: the fallback the quick and default demos use.

Each process projects ``--panels`` sets of ``--points`` latents of 16 dimensions (the context
figure draws one panel per axis and object type) and reports the CPU and wall seconds of the
first and of the remaining projections. Imports are not timed.

Usage: ``python benchmarks/bench_projection.py [--points 2000] [--panels 6]``
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

LATENT_DIM = 16


def child(method: str, points: int, panels: int) -> dict[str, float]:
    import numpy as np

    from longcomp_bench.viz.contexts import project_latents

    rng = np.random.default_rng(0)
    latents = [rng.normal(size=(points, LATENT_DIM)) for _ in range(panels)]
    times = []
    for z in latents:
        wall, cpu = time.perf_counter(), time.process_time()
        project_latents(z, method, seed=0)
        times.append((time.process_time() - cpu, time.perf_counter() - wall))
    return {
        "first_cpu": times[0][0],
        "first_wall": times[0][1],
        "rest_cpu": sum(t[0] for t in times[1:]),
        "rest_wall": sum(t[1] for t in times[1:]),
    }


def run(method: str, points: int, panels: int, cache: str) -> dict[str, float]:
    env = dict(os.environ, NUMBA_CACHE_DIR=cache)
    out = subprocess.run(
        [sys.executable, __file__, "--child", method, "--points", str(points), "--panels", str(panels)],
        capture_output=True,
        text=True,
        env=env,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=2000, help="latents per panel")
    parser.add_argument("--panels", type=int, default=6, help="projections per figure")
    parser.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(child(args.child, args.points, args.panels)))
        return
    load = " ".join(f"{x:.2f}" for x in os.getloadavg())
    print(
        f"{args.panels} projections of {args.points} x {LATENT_DIM} latents, each process new; load average {load}"
    )
    with tempfile.TemporaryDirectory(prefix="numba_cache_") as cache:
        for label, method in (
            ("UMAP, cold numba cache (fresh environment)", "umap"),
            ("UMAP, warm numba cache", "umap"),
            ("PCA", "pca"),
        ):
            r = run(method, args.points, args.panels, cache)
            print(
                f"{label:44s} first {r['first_cpu']:7.2f} s CPU {r['first_wall']:7.2f} s wall; "
                f"other {args.panels - 1}: {r['rest_cpu']:6.2f} s CPU {r['rest_wall']:6.2f} s wall"
            )
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
