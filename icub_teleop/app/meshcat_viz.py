"""TeleopVisualizer: the human skeleton beside the robot in Meshcat, and
markers for the CoM (desired / corrected / measured), the ZMP and the support
polygon.

The skeleton is the MVN segments (a sphere per segment origin, a bone per
joint), scaled by `scale` (default: robot/human height ratio) and placed
beside the robot (`offset_W`), its start heading turned to face world +x like
the robot. Everything is drawn with Meshcat.SetTransform(..., time) so it
lands in the Meshcat recording (replay.html) as well as live.

`offline_meshcat()`: a Meshcat server for recording only (no browser);
`set_default_camera(meshcat)`: the three-quarter view every run starts with.
"""

from dataclasses import dataclass, field
from typing import Optional

import numpy as np
from pydrake.common.value import Value
from pydrake.geometry import Cylinder, Meshcat, MeshcatParams, Rgba, Sphere
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import LeafSystem

from ..geometry.rotations import quat_to_matrix
from ..motion.model import JOINT_SEGMENTS, SEGMENT_INDEX, HumanFrame

ROOT = "/teleop"


def offline_meshcat() -> Optional[Meshcat]:
    """A Meshcat server for recording only (no browser needed), or None when
    one cannot start."""
    try:
        return Meshcat(MeshcatParams(host="localhost", port=None))
    except Exception:
        return None


def set_default_camera(meshcat: Meshcat) -> None:
    """A three-quarter view of the robot (and of the skeleton beside it)."""
    meshcat.SetCameraPose(camera_in_world=[1.6, -1.3, 1.0], target_in_world=[0.0, 0.3, 0.4])


@dataclass
class TeleopVisualizerConfig:
    period_s: float = 1.0 / 32
    offset_W: list[float] = field(default_factory=lambda: [0.0, 0.75, 0.0])  # m
    scale: float = 0.0  # 0: robot base height / human pelvis height
    show_skeleton: bool = True
    show_markers: bool = True


_BONE_RADIUS = 0.012
_JOINT_RADIUS = 0.02
MARKER_COLOURS = {
    "com_desired": Rgba(0.9, 0.2, 0.2, 1.0),
    "com_corrected": Rgba(0.2, 0.4, 0.95, 1.0),
    "com_measured": Rgba(0.1, 0.75, 0.2, 1.0),
    "zmp": Rgba(0.95, 0.6, 0.0, 1.0),
    "polygon": Rgba(0.1, 0.1, 0.1, 1.0),
    "skeleton": Rgba(0.95, 0.75, 0.45, 1.0),
    "bone": Rgba(0.35, 0.55, 0.85, 1.0),
}


def skeleton_placement(p_WS_start: np.ndarray, quat_pelvis_start: np.ndarray,
                       ground_z: float, scale: float, offset_W) -> RigidTransform:
    """Similarity (applied as rotation about z + translation after scaling)
    mapping the human's start pelvis onto `offset_W` facing +x."""
    R = quat_to_matrix(quat_pelvis_start)
    yaw = np.arctan2(R[1, 0], R[0, 0])
    R_turn = RotationMatrix.MakeZRotation(-yaw)
    p_pelvis = np.array([p_WS_start[0, 0], p_WS_start[0, 1], ground_z])
    p = np.asarray(offset_W, float) - R_turn.multiply(scale * p_pelvis)
    return RigidTransform(R_turn, p)


class TeleopVisualizer(LeafSystem):
    """Inputs (all optional to connect except human_frame): `human_frame`
    (abstract HumanFrame), `p_WCoM_desired` (2), `p_WCoM_corrected` (2),
    `com_state` (6: measured p_WCoM, v_WCoM), `p_WZmp` (2), `support_polygon`
    (abstract Optional[SupportPolygon])."""

    def __init__(self, meshcat: Meshcat, config: TeleopVisualizerConfig,
                 *, human_start: Optional[HumanFrame] = None, ground_z: float = 0.0,
                 scale: float = 0.55):
        super().__init__()
        self.set_name("teleop_visualizer")
        self._meshcat = meshcat
        self._cfg = config
        self._scale = config.scale if config.scale > 0 else scale
        self._ground_z = ground_z
        self._X_placement: Optional[RigidTransform] = None
        if human_start is not None:
            self._X_placement = skeleton_placement(
                human_start.p_WS, human_start.quat_WS[0], ground_z, self._scale,
                config.offset_W)
        self._human = self.DeclareAbstractInputPort("human_frame", Value[object](None))
        self._vec_inputs = {
            name: self.DeclareVectorInputPort(name, n)
            for name, n in (("p_WCoM_desired", 2), ("p_WCoM_corrected", 2),
                            ("com_state", 6), ("p_WZmp", 2))
        }
        self._poly = self.DeclareAbstractInputPort("support_polygon", Value[object](None))
        self.DeclarePeriodicPublishEvent(config.period_s, 0.0, self._publish)
        self._objects_made = False
        self._last_poly_vertices = None

    # ------------------------------------------------------------------
    def _make_objects(self):
        m = self._meshcat
        if self._cfg.show_skeleton:
            for name in SEGMENT_INDEX:
                m.SetObject(f"{ROOT}/human/joint/{name}", Sphere(_JOINT_RADIUS * self._scale / 0.55),
                            MARKER_COLOURS["skeleton"])
        if self._cfg.show_markers:
            for name in ("com_desired", "com_corrected", "com_measured", "zmp"):
                m.SetObject(f"{ROOT}/markers/{name}", Sphere(0.012), MARKER_COLOURS[name])
        self._objects_made = True

    def _publish(self, context):
        if not self._objects_made:
            self._make_objects()
        t = context.get_time()
        m = self._meshcat
        frame = self._human.Eval(context) if self._human.HasValue(context) else None
        if self._cfg.show_skeleton and isinstance(frame, HumanFrame) and frame.is_finite():
            self._draw_skeleton(frame, t)
        if not self._cfg.show_markers:
            return
        z = 0.002
        for name, port_name in (("com_desired", "p_WCoM_desired"),
                                ("com_corrected", "p_WCoM_corrected"), ("zmp", "p_WZmp")):
            port = self._vec_inputs[port_name]
            if port.HasValue(context):
                p = port.Eval(context)
                if np.all(np.isfinite(p)):
                    m.SetTransform(f"{ROOT}/markers/{name}", RigidTransform([p[0], p[1], z]),
                                   time_in_recording=t)
        port = self._vec_inputs["com_state"]
        if port.HasValue(context):
            p = port.Eval(context)[:3]
            if np.all(np.isfinite(p)):
                m.SetTransform(f"{ROOT}/markers/com_measured", RigidTransform([p[0], p[1], z]),
                               time_in_recording=t)
        if self._poly.HasValue(context):
            poly = self._poly.Eval(context)
            if poly is not None:
                V = np.asarray(poly.vertices)
                if (self._last_poly_vertices is None or V.shape != self._last_poly_vertices.shape
                        or np.abs(V - self._last_poly_vertices).max() > 1e-3):
                    loop = np.vstack([V, V[:1]])
                    pts = np.vstack([loop.T, np.full((1, len(loop)), z)])
                    m.SetLine(f"{ROOT}/markers/support_polygon", pts, 3.0, MARKER_COLOURS["polygon"])
                    self._last_poly_vertices = V.copy()

    def _draw_skeleton(self, frame: HumanFrame, t: float):
        if self._X_placement is None:
            self._X_placement = skeleton_placement(
                frame.p_WS, frame.quat_WS[0], self._ground_z, self._scale, self._cfg.offset_W)
        X = self._X_placement
        R = X.rotation().matrix()
        p = (R @ (self._scale * (frame.p_WS - [0, 0, self._ground_z])).T).T + X.translation()
        m = self._meshcat
        for name, i in SEGMENT_INDEX.items():
            m.SetTransform(f"{ROOT}/human/joint/{name}", RigidTransform(p[i]),
                           time_in_recording=t)
        for parent, child in JOINT_SEGMENTS:
            a, b = p[SEGMENT_INDEX[parent]], p[SEGMENT_INDEX[child]]
            d = b - a
            length = float(np.linalg.norm(d))
            path = f"{ROOT}/human/bone/{parent}-{child}"
            if length < 1e-6:
                continue
            if not hasattr(self, "_bone_len"):
                self._bone_len = {}
            if path not in self._bone_len:
                m.SetObject(path, Cylinder(_BONE_RADIUS * self._scale / 0.55, length),
                            MARKER_COLOURS["bone"])
                self._bone_len[path] = length
            z = d / length
            Rb = RotationMatrix.MakeFromOneVector(z, 2)
            m.SetTransform(path, RigidTransform(Rb, (a + b) / 2), time_in_recording=t)
