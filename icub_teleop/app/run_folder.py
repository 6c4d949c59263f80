"""A run folder's files: written atomically (temp file + rename), so that a
reader never sees half a file, whatever ends the run.

The folder of one run (``logs/<scenario>-<UTC>`` by default) holds
scenario.yaml, log.mcap (streamed, run_log.py), summary.json, signals.npz,
replay.html and the plots.
"""

import io
import json
import os
import tempfile
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from ..paths import logs_dir

__all__ = ["atomic_write_bytes", "atomic_write_json", "atomic_write_npz", "default_run_dir",
           "make_folder"]


def make_folder(path: Path) -> Path:
    """mkdir -p path, which may be a symlink to a folder not made yet (then
    its target is made). Returns path."""
    path = Path(path)
    if path.is_symlink() and not path.exists():
        Path(os.path.realpath(path)).mkdir(parents=True, exist_ok=True)
    path.mkdir(parents=True, exist_ok=True)
    return path


def atomic_write_bytes(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_json(path: Path, obj) -> None:
    atomic_write_bytes(path, (json.dumps(obj, indent=2, default=json_default) + "\n").encode())


def atomic_write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    atomic_write_bytes(path, buf.getvalue())


def json_default(o):
    """json.dumps' default for NumPy scalars and arrays and paths."""
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o)}")


def default_run_dir(name: str) -> Path:
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%S.%fZ")
    return logs_dir() / f"{name}-{stamp}"
