"""A non-editable install runs: a wheel built from the repository, installed
into a fresh venv, carries models/ and diagrams/ and runs a scenario from a
folder outside the repository (its run folder under ./logs of that folder)."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from icub_teleop.app.scenario import scenario_names

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parent.parent
# what a source tree holds that is not source (build/ in particular: a stale
# build/lib would leak deleted modules into the wheel)
_NOT_SOURCE = shutil.ignore_patterns(".git", ".venv", "build", "dist", "logs", "*.egg-info",
                                     "__pycache__", ".pytest_cache", ".hypothesis", "_data")


def _run(cmd, **kw):
    r = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, **kw)
    assert r.returncode == 0, f"{cmd}\n{r.stdout}\n{r.stderr}"
    return r


def test_a_wheel_installed_into_a_fresh_venv_runs_from_any_folder(tmp_path):
    src = tmp_path / "src"
    shutil.copytree(REPO, src, ignore=_NOT_SOURCE)
    wheels = tmp_path / "wheels"
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", wheels, src])
    (wheel,) = wheels.glob("icub_teleop-*.whl")
    venv = tmp_path / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", venv])
    python = venv / "bin" / "python"
    # this venv's pip installs into the new one (dependencies from pip's cache)
    _run([sys.executable, "-m", "pip", "--python", python, "install", "-q", wheel])

    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    where = tmp_path / "elsewhere"
    where.mkdir()
    exe = venv / "bin" / "icub-teleop"
    r = _run([python, "-c", "import icub_teleop, sys; print(icub_teleop.__file__)"],
             cwd=where, env=env)
    assert Path(r.stdout.strip()).is_relative_to(venv)

    r = _run([exe, "--version"], cwd=where, env=env)
    version = _run([python, "-c", "from importlib.metadata import version; "
                    "print(version('icub_teleop'))"], cwd=where, env=env).stdout.strip()
    assert r.stdout.strip() == f"icub-teleop {version}" and version != "unknown"

    r = _run([exe, "run", "--help"], cwd=where, env=env)
    listed = r.stdout[r.stdout.index("scenarios (in "):]
    assert str(venv) in listed.splitlines()[0]  # the wheel's own copy of diagrams/
    for name in scenario_names():
        assert f"  {name} " in listed, name

    r = _run([exe, "run", "stand", "--duration", "0.1", "--quiet"], cwd=where, env=env,
             timeout=900)
    (run_dir,) = (where / "logs").glob("stand-*")
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["completed"] is True and summary["fell"] is False
    assert summary["simulated_s"] == pytest.approx(0.1)
    for f in ("scenario.yaml", "signals.npz"):
        assert (run_dir / f).is_file(), f
    assert str(run_dir) in r.stdout
