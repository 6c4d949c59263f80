"""Where the project's files are: models/, diagrams/, logs/ and the cache."""

from __future__ import annotations

import os
import sys
from pathlib import Path

_REPO = Path(__file__).resolve().parent.parent


def _data_root() -> Path:
    """The folder holding models/ and diagrams/: the source checkout when the
    package runs from one (editable install), else the copy a wheel installs
    under <prefix>/share/icub_teleop."""
    if (_REPO / "models").is_dir():
        return _REPO
    return Path(sys.prefix) / "share" / "icub_teleop"


def models_dir() -> Path:
    return _data_root() / "models"


def diagrams_dir() -> Path:
    return _data_root() / "diagrams"


def logs_dir() -> Path:
    """Default parent of run folders: ./logs of the checkout, or of the
    current directory when installed from a wheel."""
    if (_REPO / "logs").is_dir():
        return _REPO / "logs"
    return Path.cwd() / "logs"


def cache_dir() -> Path:
    """Per-user cache (converted meshes): $ICUB_TELEOP_CACHE, else
    $XDG_CACHE_HOME/icub_teleop, else ~/.cache/icub_teleop."""
    env = os.environ.get("ICUB_TELEOP_CACHE")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg) if xdg else Path.home() / ".cache"
    return base / "icub_teleop"


def shared_data_dir() -> Path:
    """The real recordings (never copied into the repository):
    $ICUB_TELEOP_SHARED_DATA, else ../shared/data next to the checkout."""
    env = os.environ.get("ICUB_TELEOP_SHARED_DATA")
    if env:
        return Path(env)
    return _REPO.parent / "shared" / "data"
