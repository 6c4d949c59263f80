"""Another revision of the package, next to the working tree: the export and
the layout map shared by the A/B tools and the same-outputs check.

A revision is exported from git (`git archive`) with its models/ and
diagrams/ into a folder, either keeping the package name (for a subprocess
whose PYTHONPATH points there) or renamed (for the in-process A/B tools,
which import two versions side by side: `icub_teleop_a`, `icub_teleop_b`).
The source "tree" is the working tree itself (uncommitted changes
included): in place as `icub_teleop`, or copied when it is needed twice
(an A/A run of the working tree).

The package's module names changed when the flat layout became
subpackages, so each tool asks for a symbol by its name
(`symbol("icub_teleop_a", "MakeTeleopDiagram")`) and the layout of the
revision (`layout_of`, from the files present) says where it lives.
"""

import importlib
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any, Optional

REPO = Path(__file__).resolve().parent.parent
TREE = "tree"  # the source name of the working tree
DATA_FOLDERS = ("icub_teleop", "models", "diagrams")

# where each symbol the tools use lives, per layout (module under the package)
LAYOUTS: dict[str, dict[str, str]] = {
    # the flat package (up to e105030)
    "flat": {
        "DifferentialIkController": "diff_ik_controller",
        "load_controller_config": "diff_ik_controller",
        "PAPER_STACK": "diff_ik_controller",
        "MakeKinematicPlant": "diff_ik_controller",
        "joint_groups": "robot",
        "load_scenario": "scenario",
        "MakeTeleopDiagram": "teleop_diagram",
        "SLICES": "balance_monitor",
        "KinematicSetup": "kinematic",
        "retarget_kinematic": "kinematic",
        "with_periods": "kinematic",
        "load_motion": "motion.load",
    },
    # subpackages along the data flow
    "subpackages": {
        "DifferentialIkController": "control.controller",
        "load_controller_config": "control.controller",
        "PAPER_STACK": "control.controller",
        "MakeKinematicPlant": "robot.station",
        "joint_groups": "robot.icub",
        "load_scenario": "app.scenario",
        "MakeTeleopDiagram": "app.diagrams",
        "SLICES": "balance.monitor",
        "KinematicSetup": "app.kinematic",
        "retarget_kinematic": "app.kinematic",
        "with_periods": "app.kinematic",
        "load_motion": "motion.load",
    },
}

# the module of each layout's command line (`python -m PACKAGE.MODULE`)
CLI_MODULES = {"flat": "cli", "subpackages": "app.cli"}

# package name -> layout, for the packages this process imported through load()
_LAYOUT_OF_PACKAGE: dict[str, str] = {}


def layout_of(package_dir: Path) -> str:
    """'subpackages' or 'flat', from the files of the package folder."""
    if (package_dir / "app" / "cli.py").is_file():
        return "subpackages"
    if (package_dir / "cli.py").is_file() and (package_dir / "diff_ik_controller.py").is_file():
        return "flat"
    raise RuntimeError(f"{package_dir}: neither the flat nor the subpackage layout")


def cli_module(package_dir: Path, package: str = "icub_teleop") -> str:
    """The module `python -m` runs for the package's command line."""
    return f"{package}.{CLI_MODULES[layout_of(package_dir)]}"


def describe(source: str) -> str:
    """'tree (HEAD abc1234, N changed files)' or 'REV (abc1234)'."""
    if source == TREE:
        head = _git("rev-parse", "--short", "HEAD").strip()
        dirty = len(_git("status", "--porcelain", "--untracked-files=no").splitlines())
        return f"working tree (HEAD {head}{f', {dirty} changed files' if dirty else ''})"
    return f"{source} ({_git('rev-parse', '--short', source + '^{commit}').strip()})"


def export(source: str, into: Path, package: str = "icub_teleop",
           folders: tuple = DATA_FOLDERS) -> Path:
    """Write `source`'s `folders` (a git revision, or TREE: the working
    tree's files) into `into`, the package folder named `package`; the
    folder to put on sys.path / PYTHONPATH. A renamed package's absolute
    imports of itself (older revisions had some) are rewritten."""
    into.mkdir(parents=True, exist_ok=True)
    if source == TREE:
        for f in folders:
            if (REPO / f).is_dir():
                shutil.copytree(REPO / f, into / f,
                                ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    else:
        present = [f for f in folders
                   if _git("ls-tree", "--name-only", f"{source}^{{commit}}", f).strip()]
        archive = subprocess.run(["git", "-C", str(REPO), "archive", source, *present],
                                 check=True, capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", str(into)], input=archive, check=True)
    if package != "icub_teleop":
        shutil.move(str(into / "icub_teleop"), str(into / package))
        for f in (into / package).rglob("*.py"):
            text = f.read_text()
            new = (text.replace("from icub_teleop.", f"from {package}.")
                   .replace("import icub_teleop.", f"import {package}.")
                   .replace('f"icub_teleop.', f'f"{package}.')
                   .replace('"icub_teleop.', f'"{package}.'))
            if new != text:
                f.write_text(new)
    return into


def load(source: str, package: str, tmp: Path) -> str:
    """Make `source` importable in this process; its package name. The
    working tree the first time is `icub_teleop` itself (no copy); any
    other source, or the tree again, is exported into `tmp` as `package`."""
    if source == TREE and "icub_teleop" not in _LAYOUT_OF_PACKAGE:
        _LAYOUT_OF_PACKAGE["icub_teleop"] = layout_of(REPO / "icub_teleop")
        return "icub_teleop"
    root = export(source, tmp / package, package)
    sys.path.insert(0, str(root))
    _LAYOUT_OF_PACKAGE[package] = layout_of(root / package)
    return package


def add_ab_arguments(ap) -> None:
    """--rev, --aa and --against of the in-process A/B tools (ab_*.py)."""
    ap.add_argument("--rev", default="HEAD", help="A: a git revision, or 'tree'")
    ap.add_argument("--aa", action="store_true", help="B = a second copy of A (the noise)")
    ap.add_argument("--against", default=None,
                    help="B: this git revision instead of the working tree")


def load_ab(args, tmp: Path) -> tuple[str, str, str, str]:
    """The A and B packages of add_ab_arguments' arguments, loaded under tmp:
    (package A, package B, label A, label B). A is --rev as `icub_teleop_a`;
    B the working tree, --against, or with --aa a second copy of A."""
    pa = load(args.rev, "icub_teleop_a", tmp)
    pb = load(args.rev if args.aa else (args.against or TREE), "icub_teleop_b", tmp)
    lb = f"B {args.rev} again" if args.aa else (
        f"B {args.against}" if args.against else "B working tree")
    return pa, pb, f"A {args.rev}", lb


def describe_ab(args) -> str:
    """The A/B header line: what A and B are (describe)."""
    b = "A again" if args.aa else describe(args.against or TREE)
    return f"A: {describe(args.rev)}; B: {b}"


def symbol(package: str, name: str, layout: Optional[str] = None) -> Any:
    """`name` of `package` (a package made importable by load(), or the
    working tree's icub_teleop), wherever its layout puts it."""
    lay = layout or _LAYOUT_OF_PACKAGE.get(package)
    if lay is None:
        lay = layout_of(Path(importlib.import_module(package).__file__).parent)
        _LAYOUT_OF_PACKAGE[package] = lay
    return getattr(importlib.import_module(f"{package}.{LAYOUTS[lay][name]}"), name)


def _git(*args: str) -> str:
    return subprocess.run(["git", "-C", str(REPO), *args], check=True, capture_output=True,
                          text=True).stdout
