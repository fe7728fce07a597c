"""Loading a full MERL table: wall time and peak memory against the file's size.

Run: ``python benchmarks/bench_load.py``.  Memory is NumPy's peak allocation during the load
(tracemalloc, which NumPy reports to), next to the 34,992,012-byte file."""
from __future__ import annotations

import tempfile
import tracemalloc
from pathlib import Path

import numpy as np
from _common import best_of

import fitter
from fitter.io import merl


def main():
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "table.binary"
        wi, wo = merl.table_directions()
        table = np.where(((wi[:, 2] > 0) & (wo[:, 2] > 0))[None], 0.1 + wi[:, 2][None] * [[1.0], [0.8], [0.6]], -1.0)
        merl.write_merl_table(path, table.reshape(3, *merl.SHAPE))
        del wi, wo, table
        size = path.stat().st_size
        fitter.load(path)  # warm the page cache and imports
        t, m = best_of(lambda: fitter.load(path), repeat=5)
        del m
        tracemalloc.start()
        m = fitter.load(path)
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        held = sum(a.nbytes for a in (m.wi, m.wo, m.values, m.mask, m.solid_angle, m.meta.grid.index))
        print(f"MERL load: {t * 1e3:.0f} ms (best of 5) for {size:,} bytes; {m.n_samples:,} valid bins")
        print(f"memory: peak {peak / 1e6:.0f} MB during the load = {peak / size:.2f}x the file; "
              f"the measurement holds {held / 1e6:.0f} MB = {held / size:.2f}x")


if __name__ == "__main__":
    main()
