"""Batch throughput: 20 MERL-layout inputs, sequential vs 2 local worker processes vs a 2-worker
Dask LocalCluster, same job, same machine, one process driving all three.

    python benchmarks/bench_batch.py [--inputs 20] [--workers 2] [--folder /tmp/fitter-bench-batch]

Each input is a full MERL table (1,096,216 valid bins) of the benchmark model with its own noise
seed, written as an uncompressed `.binary`.  Every run starts from an empty output folder
(``--force``); wall time includes process start-up and each worker's JIT compilation, which is
what a user waits for.  Prints wall time, materials per second and the speedup over sequential.
"""
from __future__ import annotations

import argparse
import shutil
import sys
import time
from pathlib import Path

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import table  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--inputs", type=int, default=20)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--folder", type=Path, default=Path("/tmp/fitter-bench-batch"))
    a = ap.parse_args()
    from fitter.batch import load_job, run_job
    from fitter.io import save

    inp = a.folder / "in"
    inp.mkdir(parents=True, exist_ok=True)
    for i in range(a.inputs):
        p = inp / f"mat{i:02d}.binary"
        if not p.exists():
            save(table(noise=0.03, seed=100 + i), p, "merl")
    runs = [("sequential (1 process)", {"executor": "local", "workers": 1}),
            (f"local pool, {a.workers} workers", {"executor": "local", "workers": a.workers}),
            (f"Dask LocalCluster, {a.workers} workers", {"executor": "dask", "workers": a.workers})]
    rows = []
    for label, ex in runs:
        out = a.folder / f"out-{ex['executor']}-{ex['workers']}"
        shutil.rmtree(out, ignore_errors=True)
        job_path = a.folder / f"job-{ex['executor']}-{ex['workers']}.yaml"
        job_path.write_text(yaml.safe_dump({"version": 1, **ex, "output": {"dir": str(out)},
                                            "defaults": {"model": "lambert+blinn-phong*fresnel", "loss": "ngan"},
                                            "inputs": [{"path": str(inp / "*.binary")}]}))
        t = time.perf_counter()
        s = run_job(load_job(job_path), job_path, force=True)
        wall = time.perf_counter() - t
        assert s.exit_code == 0, s.failures
        rows.append((label, wall))
        print(f"{label:<34} {wall:8.1f} s  {a.inputs / wall:6.3f} materials/s", flush=True)
    base = rows[0][1]
    print(f"\n{a.inputs} MERL-layout inputs, lambert+blinn-phong*fresnel, loss ngan")
    for label, wall in rows:
        print(f"  {label:<34} {wall:8.1f} s   speedup {base / wall:5.2f}x")


if __name__ == "__main__":
    main()
