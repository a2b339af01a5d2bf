"""Compile agrilog's numba kernels into numba's on-disk cache, once, right after installing.

    python -m agrilog.compile_kernels

numba compiles a kernel on its first call for each argument type and caches the machine code
beside the source (`cache=True`). Without this step the first simulate, ingest and label after
an install pay about 25 s of compilation (and every process that starts before the cache is
written pays it again). `make install` runs it: a short run of every point layout and log format
is simulated and ingested in a temporary directory and the Hough transform votes once, which
calls each kernel with the types the commands use. Nothing is kept but the cache.

It first removes agrilog's cached kernels. numba checks a cached kernel only against its own
source file, while the kernels read module constants of other files as compile-time constants
(`cloud_pass._pass` freezes `runs.health.NEAR_M`, say): after a `git pull` that changes only
the constant's file, the old machine code would otherwise still load. (Where numba keeps its
cache elsewhere, under NUMBA_CACHE_DIR or a per-user directory for a read-only install, that
cache is not removed here.)
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from agrilog.hough.transform import HoughParams, hough_votes
from agrilog.logs.layouts import LAYOUT_NAMES
from agrilog.logs.writer import LOG_FORMATS
from agrilog.runs.ingest import ingest
from agrilog.simulation.simulate import SimulationConfig, simulate


def compile_kernels(work_dir: Path) -> None:
    """Simulate and ingest a short run per point layout and log format in `work_dir`; vote.

    The decoding kernels see other array types per layout (the fields' dtypes) and per format
    (an MCAP message is read in place, so its arrays are read-only).
    """
    runs = [(layout, "mcap") for layout in LAYOUT_NAMES]
    runs += [(LAYOUT_NAMES[0], log_format) for log_format in LOG_FORMATS if log_format != "mcap"]
    for layout, log_format in runs:
        config = SimulationConfig(
            rows=2,
            row_length=(12.0, 12.0),
            columns=512,
            layout=layout,
            format=log_format,
            bend_m=0.1,
            max_duration_s=10.0,
        )
        sim = simulate(config, work_dir / f"sim-{layout}-{log_format}")
        ingest([sim.log], work_dir / f"run-{layout}-{log_format}")
    # A region of fewer points than uint16 counts (a denser one compiles int32 counters).
    points = np.random.default_rng(0).uniform(-4.0, 4.0, (2, 1000))
    hough_votes(points[0], points[1], HoughParams())


PACKAGE = Path(__file__).resolve().parent


def clear_cache(package: Path = PACKAGE) -> int:
    """Remove the numba cache files (index and machine code) under `package`; how many."""
    stale = [p for pattern in ("*.nbi", "*.nbc") for p in package.rglob(f"__pycache__/{pattern}")]
    for path in stale:
        path.unlink(missing_ok=True)
    return len(stale)


def main() -> None:
    """Compile in a temporary directory and say how long it took."""
    started = time.perf_counter()
    clear_cache()
    with tempfile.TemporaryDirectory(prefix="agrilog-kernels-") as work:
        compile_kernels(Path(work))
    print(f"agrilog: numba kernels compiled and cached in {time.perf_counter() - started:.0f} s")


if __name__ == "__main__":
    main()
