"""TeleopVisualizer: the human skeleton beside the robot in Meshcat, and
markers for the CoM (desired / corrected / measured), the ZMP and the support
polygon.

The skeleton is the MVN segments (a sphere per segment origin, a bone per
joint), scaled by `scale` (default: robot/human height ratio) and placed
beside the robot (`offset_W`), its start heading turned to face world +x like
the robot (`SkeletonView`). `SkeletonDrawer` draws it, for TeleopVisualizer
during a run and for replay.py from the logged `human_segments`, with
Meshcat.SetTransform(..., time) so it lands in the Meshcat recording as well
as live.

`offline_meshcat()`: a Meshcat server for recording only (no browser);
`set_default_camera(meshcat)`: the three-quarter view every run starts with.
"""

import dataclasses
import json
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


@dataclass(frozen=True)
class SkeletonView:
    """How the operator's skeleton is drawn beside the robot: the segment
    origins p_WS scaled by `scale` about the ground at `ground_z` [m] (the
    motion's world), then turned and moved by skeleton_placement so that the
    start pelvis (p_WPelvis_start [m], quat_WPelvis_start (w, x, y, z))
    stands at offset_W [m] facing +x; without a start (live), the first
    frame drawn is the start. The run log keeps it as the metadata record
    `skeleton` (to_metadata / from_metadata), so that replay.py draws what
    TeleopVisualizer drew."""

    scale: float
    ground_z: float = 0.0
    offset_W: tuple = (0.0, 0.75, 0.0)
    p_WPelvis_start: Optional[tuple] = None
    quat_WPelvis_start: Optional[tuple] = None

    @staticmethod
    def make(config: TeleopVisualizerConfig, start: Optional[HumanFrame] = None,
             ground_z: float = 0.0, scale: float = 0.55) -> "SkeletonView":
        """config.scale when > 0, else `scale` (the robot's base height over
        the operator's pelvis height); start: the operator's start frame
        (None: the first frame drawn)."""
        p = q = None
        if start is not None:
            p = tuple(float(v) for v in np.asarray(start.p_WS, dtype=float)[0])
            q = tuple(float(v) for v in np.asarray(start.quat_WS, dtype=float)[0])
        return SkeletonView(float(config.scale if config.scale > 0 else scale), float(ground_z),
                            tuple(float(v) for v in config.offset_W), p, q)

    def placement(self, p_WS: np.ndarray, quat_WPelvis: np.ndarray) -> RigidTransform:
        """skeleton_placement of the start, or of this frame without one."""
        if self.p_WPelvis_start is not None:
            p_WS = np.asarray(self.p_WPelvis_start, dtype=float)[None, :]
            quat_WPelvis = np.asarray(self.quat_WPelvis_start, dtype=float)
        return skeleton_placement(p_WS, quat_WPelvis, self.ground_z, self.scale, self.offset_W)

    def points(self, X_placement: RigidTransform, p_WS: np.ndarray) -> np.ndarray:
        """(23, 3) where the segment origins p_WS (23, 3) [m] are drawn [m]."""
        R = X_placement.rotation().matrix()
        return (R @ (self.scale * (p_WS - [0, 0, self.ground_z])).T).T + X_placement.translation()

    def to_metadata(self) -> dict[str, str]:
        return {k: json.dumps(v) for k, v in dataclasses.asdict(self).items()}

    @staticmethod
    def from_metadata(data: dict) -> "SkeletonView":
        values = {k: json.loads(v) for k, v in data.items()
                  if k in {f.name for f in dataclasses.fields(SkeletonView)}}
        for k in ("offset_W", "p_WPelvis_start", "quat_WPelvis_start"):
            if values.get(k) is not None:
                values[k] = tuple(values[k])
        return SkeletonView(**values)


class SkeletonDrawer:
    """Draws the skeleton of a SkeletonView into `meshcat`: a sphere per
    segment origin at `{ROOT}/human/joint/<segment>`, a bone per joint at
    `{ROOT}/human/bone/<parent>-<child>` (its length the first frame's), with
    SetTransform(..., time_in_recording) so that it lands in a recording.
    TeleopVisualizer calls it during a run, replay.py on the logged
    segments."""

    def __init__(self, meshcat: Meshcat, view: SkeletonView) -> None:
        self._meshcat = meshcat
        self.view = view
        self.X_placement: Optional[RigidTransform] = None
        if view.p_WPelvis_start is not None:
            self.X_placement = view.placement(None, None)
        self._objects_made = False
        self._bone_len: dict[str, float] = {}

    def make_objects(self) -> None:
        m, r = self._meshcat, _JOINT_RADIUS * self.view.scale / 0.55
        for name in SEGMENT_INDEX:
            m.SetObject(f"{ROOT}/human/joint/{name}", Sphere(r), MARKER_COLOURS["skeleton"])
        self._objects_made = True

    def draw(self, p_WS: np.ndarray, quat_WPelvis: np.ndarray, t: float) -> None:
        """The operator with segment origins p_WS (23, 3) [m] and pelvis
        orientation quat_WPelvis (4,) at time t [s]."""
        if not self._objects_made:
            self.make_objects()
        if self.X_placement is None:
            self.X_placement = self.view.placement(p_WS, quat_WPelvis)
        p = self.view.points(self.X_placement, p_WS)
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
            if path not in self._bone_len:
                m.SetObject(path, Cylinder(_BONE_RADIUS * self.view.scale / 0.55, length),
                            MARKER_COLOURS["bone"])
                self._bone_len[path] = length
            z = d / length
            Rb = RotationMatrix.MakeFromOneVector(z, 2)
            m.SetTransform(path, RigidTransform(Rb, (a + b) / 2), time_in_recording=t)


class TeleopVisualizer(LeafSystem):
    """Inputs (all optional to connect except human_frame): `human_frame`
    (abstract HumanFrame), `p_WCoM_desired` (2), `p_WCoM_corrected` (2),
    `com_state` (6: measured p_WCoM, v_WCoM), `p_WZmp` (2), `support_polygon`
    (abstract Optional[SupportPolygon])."""

    def __init__(self, meshcat: Meshcat, config: TeleopVisualizerConfig,
                 *, skeleton: Optional[SkeletonView] = None):
        super().__init__()
        self.set_name("teleop_visualizer")
        self._meshcat = meshcat
        self._cfg = config
        self.skeleton = SkeletonDrawer(meshcat, skeleton if skeleton is not None
                                       else SkeletonView.make(config))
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
            self.skeleton.make_objects()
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
            self.skeleton.draw(frame.p_WS, frame.quat_WS[0], t)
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
