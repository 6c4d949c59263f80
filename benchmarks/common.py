"""Shared helpers of the benchmarks: distributions, the machine, the table.

Every figure is a distribution (median, p10, p90; p99 where asked) over
repeated runs or ticks, and every ratio is taken against a baseline measured
in the same process and the same run (this machine is noisy: other jobs share
its two cores, so absolute times move by 2x from one minute to the next).
"""

import logging
import os
import platform
import subprocess
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Iterator, Optional, Sequence

import numpy as np


def stats(x: Sequence[float]) -> dict:
    """median, p10, p90, p99, min, max, mean and n of the finite values of x."""
    a = np.asarray(x, dtype=float).ravel()
    a = a[np.isfinite(a)]
    if a.size == 0:
        return {"median": None, "p10": None, "p90": None, "p99": None, "min": None,
                "max": None, "mean": None, "n": 0}
    p10, p50, p90, p99 = np.percentile(a, [10, 50, 90, 99])
    return {"median": float(p50), "p10": float(p10), "p90": float(p90), "p99": float(p99),
            "min": float(a.min()), "max": float(a.max()), "mean": float(a.mean()),
            "n": int(a.size)}


def ratio(a: Optional[dict], b: Optional[dict], key: str = "median") -> Optional[float]:
    """a[key] / b[key] of two stats() (None when either is missing)."""
    if not a or not b or a.get(key) in (None, 0) or b.get(key) in (None, 0):
        return None
    return float(a[key]) / float(b[key])


@contextmanager
def quiet() -> Iterator[None]:
    """Silence the package's INFO/WARNING chatter (URDF repairs, held ticks)."""
    root = logging.getLogger()
    level = root.level
    root.setLevel(logging.ERROR)
    try:
        yield
    finally:
        root.setLevel(level)


@dataclass
class Timer:
    """Wall and CPU (process) time of a block [s]."""

    wall_s: float = 0.0
    cpu_s: float = 0.0
    _w: float = field(default=0.0, repr=False)
    _c: float = field(default=0.0, repr=False)

    def __enter__(self) -> "Timer":
        self._w, self._c = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc) -> None:
        self.wall_s = time.perf_counter() - self._w
        self.cpu_s = time.process_time() - self._c


def machine() -> dict:
    """What the numbers ran on: cores, CPU model, load, Python, Drake, numpy."""
    cpu = ""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        cpu = platform.processor()
    try:
        import pydrake

        drake = getattr(pydrake, "__version__", "") or _pip_version("drake")
    except ImportError:
        drake = None
    try:
        load = os.getloadavg()
    except OSError:
        load = None
    return {
        "nproc": os.cpu_count(), "cpu_model": cpu, "loadavg_at_start": load,
        "python": platform.python_version(), "drake": drake,
        "numpy": np.__version__, "platform": platform.platform(),
        "openblas_coretype": os.environ.get("OPENBLAS_CORETYPE"),
        "git_commit": _git("rev-parse", "--short", "HEAD"),
        "git_dirty_files": len((_git("status", "--porcelain") or "").splitlines()),
    }


def _pip_version(name: str) -> Optional[str]:
    try:
        from importlib.metadata import version

        return version(name)
    except Exception:
        return None


def _git(*args: str) -> Optional[str]:
    try:
        here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
        return subprocess.run(["git", *args], cwd=here, capture_output=True, text=True,
                              timeout=10).stdout.strip()
    except Exception:
        return None


def fmt(v, digits: int = 3) -> str:
    """A number for the table ('-' when missing)."""
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    v = float(v)
    if not np.isfinite(v):
        return str(v)
    a = abs(v)
    if a >= 1000:
        return f"{v:,.0f}"
    if a >= 100:
        return f"{v:.0f}"
    if a >= 10:
        return f"{v:.1f}"
    return f"{v:.{digits}g}" if a < 0.01 and v != 0 else f"{v:.{digits - 1}f}"


def log(msg: str) -> None:
    """A progress line on stderr."""
    print(msg, file=sys.stderr, flush=True)
