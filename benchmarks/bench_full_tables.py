"""Full MERL tables nobody tuned fitter to: Mitsuba 3's `roughconductor` (Au GGX 0.15, Cu
Beckmann 0.3, Al GGX 0.05, its built-in spectra) rendered at every one of MERL's 1,096,216 valid
bins, each fitted with its own family, with and without a diffuse term (the truth's kd is 0: a
constrained optimum), by the default fit.

Per table and model it prints the verdict, the relative error of the fitted alpha (eta and k
are Mitsuba's spectra reduced to RGB by Mitsuba, with no exact RGB value to compare with), the
fitted kd where the model has one, an in-process fit (the second in one process: compiled
programs loaded) and a whole warm ``brdf-fit fit`` process (the second of two: caches warm),
each the median of ``--reps`` runs.

    python benchmarks/bench_full_tables.py              # renders into a temporary folder (~40 s)
    python benchmarks/bench_full_tables.py --keep DIR   # keeps (and reuses) the rendered tables
    PYTHONPATH=/path/to/older/checkout python benchmarks/bench_full_tables.py --reps 1   # older code
"""
from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import fitter

sys.path.insert(0, str(Path(__file__).resolve().parent))
import corpus  # noqa: E402

from fitter.fit import fit  # noqa: E402
from fitter.io import load, save  # noqa: E402
from fitter.synthetic import merl_layout  # noqa: E402

CLI = Path(fitter.__file__).resolve().parents[1] / "cli.py"  # the checkout being measured (PYTHONPATH)
TABLES = [("au", corpus.conductor("Au, GGX 0.15", "Au", alpha=0.15)),
          ("cu", corpus.conductor("Cu, Beckmann 0.3", "Cu", alpha=0.3, dist="beckmann")),
          ("al", corpus.conductor("Al, GGX 0.05", "Al", alpha=0.05))]


def rendered(folder: Path, name: str, truth) -> Path:
    path = folder / f"{name}.binary"
    if not path.exists():
        m = merl_layout(lambda wi, wo: corpus.evaluate(truth, wi, wo), ("R", "G", "B"), f"mitsuba:{name}")
        save(m, path, "merl")
    return path


def alpha_error(r, truth) -> float:
    return abs(float(r.parameters["alpha"].value) / truth.values["alpha"] - 1.0)


def kd_text(r) -> str:
    if "kd" not in r.parameters:
        return "-"
    kd = np.asarray(r.parameters["kd"].value, float)
    return "0 (favoured bound)" if np.all(kd == 0) and r.constrained() else ", ".join(f"{x:.2g}" for x in kd)


def process_seconds(path: Path, spec: str, out: Path) -> float:
    args = [sys.executable, str(CLI), "fit", str(path), "--model", spec, "-o", str(out)]
    t = time.perf_counter()
    subprocess.run(args, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--keep", type=Path, help="folder for the rendered tables (reused when present)")
    ap.add_argument("--reps", type=int, default=3)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.keep or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        print("| table | model | verdict | alpha error | kd | in-process fit | warm process |")
        print("| --- | --- | --- | ---: | --- | ---: | ---: |")
        for name, truth in TABLES:
            path = rendered(folder, name, truth)
            m = load(path)
            for spec in (truth.family, "lambert+" + truth.family):
                r = fit(m, spec)  # compiles (or loads) this model's programs
                inproc = []
                for _ in range(args.reps):
                    t = time.perf_counter()
                    r = fit(m, spec)
                    inproc.append(time.perf_counter() - t)
                process_seconds(path, spec, Path(tmp) / "out")  # fills the caches
                whole = [process_seconds(path, spec, Path(tmp) / "out") for _ in range(args.reps)]
                print(f"| {truth.name} | {spec} | {r.verdict['grade']} | {alpha_error(r, truth):.1e} | {kd_text(r)} | "
                      f"{statistics.median(inproc):.2f} s | {statistics.median(whole):.2f} s |", flush=True)


if __name__ == "__main__":
    main()
