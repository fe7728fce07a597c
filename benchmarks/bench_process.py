"""What a user waits for: whole ``brdf-fit`` processes, start to exit (wall clock).

Each row runs three ways in this one run, on the same files:

* **no cache**: ``--cache-dir off``, every executable compiled afresh (what every process paid
  before the persistent cache);
* **cold**: an empty cache folder (the first run on a fresh machine; it fills the cache);
* **warm**: the same folder again (every later run).

Plus the in-process rows: a second fit of a different table size (bucketed shapes: it should
compile nothing), and the process start-up floor (``python -c pass``, ``import jax``).

    python bench_process.py            # all rows (about 6 minutes on the 2-core machine)
    python bench_process.py --quick    # --help, info, one fit
"""
from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "data"
GOLD = DATA / "gold-ggx.binary.gz"


def wall(args, env, cwd) -> float:
    t = time.perf_counter()
    r = subprocess.run(args, env=env, cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    dt = time.perf_counter() - t
    if r.returncode != 0:
        raise SystemExit(f"{' '.join(map(str, args))} failed: {r.stderr.strip().splitlines()[-1:]}")
    return dt


def brdf(*args):
    return [sys.executable, "-m", "fitter.cli", *map(str, args)]


def rows(quick: bool, work: Path):
    out = work / "out"
    yield "brdf-fit --help", brdf("--help"), False
    yield "brdf-fit info (full MERL table)", brdf("info", GOLD), False
    yield "brdf-fit fit (full MERL table, default model lambert+ggx*fresnel)", brdf("fit", GOLD, "-o", out), True
    if quick:
        return
    yield "brdf-fit fit --report --export mitsuba,mtlx,osl,vex,rsl,json (gold)", brdf(
        "fit", GOLD, "--report", "--export", "mitsuba,mtlx,osl,vex,rsl,json", "-o", out), True
    demo = work / "demo.yaml"
    text = (ROOT / "configs" / "demo.yaml").read_text().replace("../data/", str(DATA) + "/").replace(
        "../out/demo", str(work / "demo-out"))
    demo.write_text(text)
    yield "brdf-fit batch configs/demo.yaml (--force)", brdf("batch", demo, "--force"), True


def in_process(cache_dir: Path) -> list[tuple[str, float]]:
    """Second fit of a different table size in one process (after a first fit of another size)."""
    code = f"""
import os, time
os.environ["FITTER_CACHE_DIR"] = {str(cache_dir)!r}
import numpy as np
from fitter import load
from fitter.fit import fit
m = load({str(GOLD)!r})
v = m.valid()
a = v.subsample(600_000, 1)  # 37 and 38 chunks: one bucket (fitter.runtime.shapes)
b = v.subsample(615_000, 2)
t = time.perf_counter(); fit(a, "lambert+ggx*fresnel"); t1 = time.perf_counter()
fit(b, "lambert+ggx*fresnel"); t2 = time.perf_counter()
print(f"{{t1 - t:.3f}} {{t2 - t1:.3f}}")
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env={**os.environ})
    if r.returncode:
        raise SystemExit(r.stderr)
    first, second = (float(x) for x in r.stdout.split())
    return [("in-process fit, 600,000 samples (first of the process)", first),
            ("in-process fit, 615,000 samples (second size, same process)", second)]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="fitter-bench-"))
    try:
        floor = {"python -c pass": wall([sys.executable, "-c", "pass"], os.environ, work),
                 "python -c 'import jax'": wall([sys.executable, "-c", "import jax"], os.environ, work)}
        for k, v in floor.items():
            print(f"{k:<72} {v:7.2f} s")
        print(f"{'what':<72} {'no cache':>9} {'cold':>7} {'warm':>7} {'ratio':>6}")
        for label, args, fits in rows(a.quick, work):
            cache = work / "xla"
            shutil.rmtree(cache, ignore_errors=True)
            off = wall(args, {**os.environ, "FITTER_CACHE_DIR": "off"}, work)
            cold = wall(args, {**os.environ, "FITTER_CACHE_DIR": str(cache)}, work)
            warm = wall(args, {**os.environ, "FITTER_CACHE_DIR": str(cache)}, work)
            ratio = f"{off / warm:5.1f}x" if fits else ""
            print(f"{label:<72} {off:8.2f}s {cold:6.2f}s {warm:6.2f}s {ratio:>6}", flush=True)
        if not a.quick:
            for label, secs in in_process(work / "xla-inproc"):
                print(f"{label:<72} {secs:8.2f}s")
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
