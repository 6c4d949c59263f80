"""Where the project's files are: models/, diagrams/, logs/ and the cache."""

from __future__ import annotations

import os
from pathlib import Path

_REPO = Path(__file__).resolve().parent.parent
_PACKAGE_DATA = Path(__file__).resolve().parent / "_data"


def installed() -> bool:
    """Whether the package runs from an installed wheel (it carries models/
    and diagrams/ as package data, setup.py) rather than from a checkout."""
    return _PACKAGE_DATA.is_dir()


def _data_root() -> Path:
    """The folder holding models/ and diagrams/: the wheel's package data
    (icub_teleop/_data) when installed, else the source checkout."""
    return _PACKAGE_DATA if installed() else _REPO


def models_dir() -> Path:
    return _data_root() / "models"


def diagrams_dir() -> Path:
    return _data_root() / "diagrams"


def logs_dir() -> Path:
    """Default parent of run folders: ./logs of the current directory when
    installed from a wheel, else logs/ of the checkout."""
    return Path.cwd() / "logs" if installed() else _REPO / "logs"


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

