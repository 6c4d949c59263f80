"""The iCub URDF of `icub-models`, made loadable by Drake.

The URDFs reference COLLADA meshes (`package://iCub/meshes/.../*.dae`), which
Drake cannot read. `prepared_urdf(robot)` converts every referenced mesh once
(trimesh + pycollada) to Wavefront OBJ, writes a copy of the URDF pointing at
the OBJ files, and returns the paths. Everything lives in a cache folder keyed
by the icub-models version (never in the repository), so the conversion runs
once per machine and version; a second load only reads the cache.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import re
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

import icub_models
import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw

from ..errors import RobotConfigError, UnknownRobotError
from ..paths import cache_dir

log = logging.getLogger(__name__)

_MESH_RE = re.compile(r'filename="package://iCub/([^"]+)\.dae"')
_CACHE_FORMAT = 5  # bump when the conversion changes


@dataclass(frozen=True)
class PreparedUrdf:
    urdf: Path  # the converted URDF
    package_root: Path  # directory to register as package "iCub"
    robot: str
    icub_models_version: str
    converted_meshes: int  # meshes converted by this call (0 on a cache hit)
    inertia_fixes: tuple[str, ...] = ()  # what fix_inertias repaired


def robot_names() -> list[str]:
    """Robots `icub-models` ships that are full iCubs (with a model.urdf)."""
    names = []
    for n in icub_models.get_robot_names():
        try:
            if Path(icub_models.get_model_file(n)).is_file():
                names.append(n)
        except Exception:  # pragma: no cover - depends on the package layout
            continue
    return sorted(names)


def source_urdf(robot: str) -> Path:
    names = robot_names()
    if robot not in names:
        raise UnknownRobotError(
            f"unknown robot {robot!r}; icub-models "
            f"{_icub_models_version()} has: {', '.join(names)}")
    return Path(icub_models.get_model_file(robot))


def _icub_models_version() -> str:
    try:
        return metadata.version("icub-models")
    except metadata.PackageNotFoundError:  # pragma: no cover
        return "unknown"


def _atomic_write_text(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=path.suffix)
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.replace(tmp, path)


def _convert_mesh(src: Path, dst: Path) -> None:
    """One COLLADA file -> OBJ (geometry only, metres as in the source)."""
    import trimesh  # heavy import, only on a cache miss

    mesh = trimesh.load(str(src), force="mesh")
    if mesh.is_empty:
        raise RobotConfigError(f"{src}: mesh has no triangles")
    dst.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=dst.parent, prefix=".tmp-", suffix=".obj")
    os.close(fd)
    mesh.export(tmp, file_type="obj", include_normals=True, include_texture=False)
    os.replace(tmp, dst)


def fix_inertias(urdf_text: str) -> tuple[str, list[str]]:
    """Repair the inertias Drake rejects, returning the new text and one note
    per repair.

    - A link with zero mass but non-zero rotational inertia (iDynTree's
      virtual links between two torso joints, torso_1 / torso_2): the inertia
      is zeroed, which is what a massless link means.
    - A rotational inertia violating the triangle inequality (iCubNancy01's
      l/r_ankle_1 have ixx = 4.76593 next to iyy = 0.0041, izz = 0.0037: a
      slip of a factor 1000 in one entry, the other robots of icub-models
      have ~0.0004-0.0006 there): an entry 100x larger than the sum of the
      others is divided by 1000 when that makes it valid; otherwise the
      inertia is replaced by a solid sphere's of the same mass and 5 cm radius.
    """
    root = ET.fromstring(urdf_text)
    notes: list[str] = []
    keys = ("ixx", "iyy", "izz", "ixy", "ixz", "iyz")
    for link in root.iter("link"):
        inertial = link.find("inertial")
        if inertial is None:
            continue
        mass_el, inertia_el = inertial.find("mass"), inertial.find("inertia")
        if mass_el is None or inertia_el is None:
            continue
        mass = float(mass_el.get("value", "0"))
        vals = {k: float(inertia_el.get(k, "0")) for k in keys}
        name = link.get("name")
        if mass <= 0.0:
            if any(v != 0.0 for v in vals.values()):
                for k in keys:
                    inertia_el.set(k, "0")
                notes.append(f"{name}: massless with inertia -> inertia zeroed")
            continue

        def valid(v):
            I = np.array([[v["ixx"], v["ixy"], v["ixz"]],
                          [v["ixy"], v["iyy"], v["iyz"]],
                          [v["ixz"], v["iyz"], v["izz"]]])
            e = np.linalg.eigvalsh(I)
            tol = 1e-12 + 1e-9 * abs(e[2])  # zero (point-mass) inertias are valid
            return e[0] >= -tol and e[0] + e[1] >= e[2] - tol

        if valid(vals):
            continue
        fixed = None
        for k in ("ixx", "iyy", "izz"):
            others = sum(vals[o] for o in ("ixx", "iyy", "izz") if o != k)
            if vals[k] > 100 * others:
                trial = dict(vals, **{k: vals[k] / 1000.0})
                if valid(trial):
                    fixed = trial
                    notes.append(f"{name}: {k} {vals[k]:g} -> {trial[k]:g} (x1/1000 slip)")
                    break
        if fixed is None:
            i = 0.4 * mass * 0.05 ** 2
            fixed = dict(ixx=i, iyy=i, izz=i, ixy=0.0, ixz=0.0, iyz=0.0)
            notes.append(f"{name}: invalid inertia replaced by a 5 cm solid sphere's")
        for k in keys:
            inertia_el.set(k, repr(fixed[k]))
    return ET.tostring(root, encoding="unicode"), notes


def _root_link_as_base(urdf_text: str) -> str:
    """Drop the massless `base_link` welded to `root_link` (identity pose), so
    that Drake makes root_link, the waist, the floating base body."""
    root = ET.fromstring(urdf_text)
    for j in root.findall("joint"):
        parent, child = j.find("parent"), j.find("child")
        if (j.get("type") == "fixed" and parent is not None and child is not None
                and parent.get("link") == "base_link" and child.get("link") == "root_link"):
            origin = j.find("origin")
            vals = [] if origin is None else (origin.get("xyz", "0 0 0").split()
                                              + origin.get("rpy", "0 0 0").split())
            if all(abs(float(v)) < 1e-12 for v in vals):
                root.remove(j)
                for link in root.findall("link"):
                    if link.get("name") == "base_link":
                        root.remove(link)
    return ET.tostring(root, encoding="unicode")


def _strip_collisions(urdf_text: str) -> str:
    root = ET.fromstring(urdf_text)
    for link in root.iter("link"):
        for c in link.findall("collision"):
            link.remove(c)
    return ET.tostring(root, encoding="unicode")


def _pose_of(el) -> "RigidTransform":
    """X_PC of a URDF joint's <origin> (or of a <frame>'s own xyz/rpy)."""
    o = el if el.tag == "frame" else el.find("origin")
    if o is None:
        return RigidTransform()
    xyz = [float(v) for v in o.get("xyz", "0 0 0").split()]
    rpy = [float(v) for v in o.get("rpy", "0 0 0").split()]
    return RigidTransform(RollPitchYaw(rpy), xyz)


def _pose_attrs(X) -> dict[str, str]:
    return {"xyz": " ".join(repr(float(v)) for v in X.translation()),
            "rpy": " ".join(repr(float(v)) for v in RollPitchYaw(X.rotation()).vector())}


def lump_massless_links(urdf_text: str) -> tuple[str, list[str]]:
    """Turn every link that is welded to its parent (fixed joint) and has no
    mass and no geometry into a Drake `<frame>` on the nearest body that
    stays (its pose composed along the chain), re-attaching the joints
    below it. (text, names of the links made frames).

    Without link collisions iCub's URDF has 22 such links (sensor, DH and
    skin frames, the soles): as bodies they made 60 bodies for 39 positions,
    and each step of the plant walked all of them. A massless, geometry-free
    welded body adds nothing to the dynamics, so the physics is the same
    (tests/test_robot.py compares mass matrices, CoM and frame poses) and
    each step walks fewer bodies (docs/performance.md). Frames keep their
    names: `plant.GetFrameByName("l_sole")` works as before, and `.body()`
    is the foot."""
    root = ET.fromstring(urdf_text)
    links = {link.get("name"): link for link in root.findall("link")}

    def massless_bare(link) -> bool:
        inertial = link.find("inertial")
        mass = inertial.find("mass") if inertial is not None else None
        m = 0.0 if mass is None else float(mass.get("value", "0"))
        return m == 0.0 and link.find("visual") is None and link.find("collision") is None

    lumped: dict[str, tuple] = {}  # link -> (parent link, X_PL)
    for joint in root.findall("joint"):
        parent, child = joint.find("parent"), joint.find("child")
        if joint.get("type") != "fixed" or parent is None or child is None:
            continue
        name = child.get("link")
        if name in links and massless_bare(links[name]):
            lumped[name] = (parent.get("link"), _pose_of(joint))
            root.remove(joint)
            root.remove(links.pop(name))

    def on_body(name: str):
        """(the body `name` ends up on, X_BN)."""
        X_BN = RigidTransform()
        while name in lumped:
            parent, X_PL = lumped[name]
            X_BN = X_PL.multiply(X_BN)
            name = parent
        return name, X_BN

    for joint in root.findall("joint"):  # joints hanging below a lumped link
        parent = joint.find("parent")
        if parent is not None and parent.get("link") in lumped:
            body, X_BP = on_body(parent.get("link"))
            parent.set("link", body)
            origin = joint.find("origin")
            X_BC = X_BP.multiply(_pose_of(joint))
            if origin is None:
                origin = ET.SubElement(joint, "origin")
            origin.attrib.update(_pose_attrs(X_BC))
    for frame in root.findall("frame"):  # frames already on a lumped link
        if frame.get("link") in lumped:
            body, X_BL = on_body(frame.get("link"))
            frame.set("link", body)
            frame.attrib.update(_pose_attrs(X_BL.multiply(_pose_of(frame))))
    for name in sorted(lumped):
        body, X_BF = on_body(name)
        ET.SubElement(root, "frame", {"name": name, "link": body, **_pose_attrs(X_BF)})
    return ET.tostring(root, encoding="unicode"), sorted(lumped)


def prepared_urdf(robot: str = "iCubNancy01", *, link_collisions: bool = True,
                  lump_massless: bool = False) -> PreparedUrdf:
    """The URDF of `robot` with OBJ meshes and repaired inertias, converting
    into the cache on the first call for this icub-models version.
    link_collisions=False drops the links' collision meshes (the feet get
    their own contact points in robot/icub.py); lump_massless=True makes the
    massless geometry-free welded links Drake frames (lump_massless_links:
    for Drake only, other URDF readers do not know `<frame>`)."""
    src = source_urdf(robot)
    share = src.parents[2]  # .../share/iCub (robots/<name>/model.urdf)
    version = _icub_models_version()
    text = src.read_text()
    digest = hashlib.sha1(text.encode()).hexdigest()[:12]
    root = cache_dir() / f"icub-models-{version}-f{_CACHE_FORMAT}" / "iCub"
    suffix = ("" if link_collisions else "-nocollision") + ("-lumped" if lump_massless else "")
    out_urdf = root / "robots" / robot / f"model-{digest}{suffix}.urdf"
    meshes = sorted(set(_MESH_RE.findall(text)))
    converted = 0
    for rel in meshes:
        dst = root / f"{rel}.obj"
        if not dst.is_file():
            _convert_mesh(share / f"{rel}.dae", dst)
            converted += 1
    # The URDF paints every link black (rgba 0 0 0 1); iCub's covers are
    # light grey, which also shows the shape in Meshcat.
    text_obj = _MESH_RE.sub(r'filename="package://iCub/\1.obj"', text)
    text_obj = text_obj.replace('rgba="0 0 0 1"', 'rgba="0.78 0.78 0.76 1"')
    fixed_text, notes = fix_inertias(text_obj)
    fixed_text = _root_link_as_base(fixed_text)
    if not link_collisions:
        fixed_text = _strip_collisions(fixed_text)
    if lump_massless:
        fixed_text, _ = lump_massless_links(fixed_text)
    if not out_urdf.is_file():
        _atomic_write_text(out_urdf, fixed_text)
        _atomic_write_text(root / "package.xml", _PACKAGE_XML)
        _atomic_write_text(root / "cache.json", json.dumps(
            {"icub_models": version, "format": _CACHE_FORMAT}, indent=1))
    if converted:
        log.info("converted %d COLLADA meshes of %s to OBJ in %s", converted, robot, root)
    return PreparedUrdf(out_urdf, root, robot, version, converted, tuple(notes))


_PACKAGE_XML = """<?xml version="1.0"?>
<package format="2">
  <name>iCub</name>
  <version>0.0.0</version>
  <description>iCub meshes converted to OBJ by icub_teleop (cache)</description>
  <maintainer email="none@example.com">icub_teleop</maintainer>
  <license>see icub-models</license>
</package>
"""
