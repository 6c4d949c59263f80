"""replay.html: a self-contained Meshcat recording of the robot and of the
operator beside it, made after the run from its log, so that a run of any
length keeps nothing of it in memory and writes an HTML a browser opens.

`replay_html(t, q, robot, fps)` animates configurations q (K, nq) at times t
[s]; `replay_html_from_log(run_dir, ...)` takes them from a run's log (the
`plant_state` signal's positions, the CoM and ZMP markers of the
TeleopVisualizer: desired, corrected, measured CoM and the measured CoM's
LIPM ZMP, and the operator's skeleton from `human_segments`, drawn by
TeleopVisualizer's SkeletonDrawer with the log's `skeleton` metadata) over a
window [start, end] [s] at `fps` frames per second (default: the scenario's
visualization rate; the run's last `log.replay_max_s` seconds);
`icub-teleop replay-html RUN [--start S] [--end S] [--fps F]` writes one for
any window of a log.
"""

import copy
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Optional

import numpy as np
from pydrake.geometry import MeshcatVisualizer, MeshcatVisualizerParams, Role, Sphere
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from ..balance.monitor import SLICES as BAL
from ..errors import RunFolderError, UsageError
from ..robot.icub import load_robot_config
from ..robot.station import AddKinematicStation
from .human_segments import split_segment_rows
from .meshcat_viz import (
    MARKER_COLOURS,
    ROOT,
    SkeletonDrawer,
    SkeletonView,
    offline_meshcat,
    set_default_camera,
)
from .run_folder import atomic_write_bytes
from .run_log import LOG_FILE, load_run, read_run_metadata
from .scenario import Scenario, load_scenario

__all__ = ["SKELETON_METADATA", "Skeleton", "cli_replay_html", "replay_html",
           "replay_html_from_log", "replay_window"]

SKELETON_METADATA = "skeleton"  # the run log's metadata record of the SkeletonView


# markers drawn from the log (TeleopVisualizer's names and colours): signal,
# its rows with the ground-plane point
_MARKERS = (("com_desired", "com_desired", slice(0, 2)),
            ("com_corrected", "com_corrected", slice(0, 2)),
            ("com_measured", "balance", BAL["p_WCoM"]),
            ("zmp", "balance", BAL["p_WZmp_lipm"]))


def _markers(signals: dict, a: float, b: float) -> dict:
    """name -> (t (K,) [s], p (K, 2) [m]) of the markers the log holds over [a, b]."""
    out = {}
    for name, signal, rows in _MARKERS:
        if signal in signals and signals[f"{signal}.t"].size:
            t = signals[f"{signal}.t"]
            sel = (t >= a - 1e-12) & (t <= b + 1e-12)
            out[name] = (t[sel], signals[signal][rows, sel][:2].T)
    return out


@dataclass
class Skeleton:
    """The operator's logged segments over a replay's window: t (K,) [s],
    p_WS (K, 23, 3) [m], quat_WPelvis (K, 4), drawn as `view` says (a live
    run's view, which has no start, starts at the log's first finite
    sample, the first frame TeleopVisualizer drew)."""

    t: np.ndarray
    p_WS: np.ndarray
    quat_WPelvis: np.ndarray
    view: SkeletonView


def _skeleton(signals: dict, metadata: dict, a: float, b: float) -> Optional[Skeleton]:
    """The skeleton the log holds over [a, b] (None: no human_segments or
    no skeleton metadata)."""
    if "human_segments" not in signals or SKELETON_METADATA not in metadata:
        return None
    t_all = signals["human_segments.t"]
    p_all, quat_all = split_segment_rows(signals["human_segments"])
    view = SkeletonView.from_metadata(metadata[SKELETON_METADATA])
    finite = np.isfinite(p_all).all(axis=(1, 2)) & np.isfinite(quat_all).all(axis=1)
    if not finite.any():
        return None
    if view.p_WPelvis_start is None:  # live: the first frame drawn is the start
        j = int(np.argmax(finite))
        view = replace(view, p_WPelvis_start=tuple(p_all[j, 0]),
                       quat_WPelvis_start=tuple(quat_all[j]))
    sel = (t_all >= a - 1e-12) & (t_all <= b + 1e-12) & finite
    return Skeleton(t_all[sel], p_all[sel], quat_all[sel], view)


def _frames(tm: np.ndarray, t0: float, fps: float):
    """(recording frame k, index of the last sample at or before its time)
    for every frame of the recording a sample of times tm [s] lands on."""
    frames = np.unique(np.clip(np.rint((tm - t0) * fps).astype(int), 0, None))
    for k in frames:
        j = int(np.searchsorted(tm - t0, k / fps + 1e-9, side="right")) - 1
        if j >= 0:
            yield int(k), j


def replay_html(t: np.ndarray, q: np.ndarray, robot: str, fps: float,
                markers: Optional[dict] = None,
                skeleton: Optional[Skeleton] = None) -> Optional[str]:
    """A self-contained Meshcat recording (HTML) of the robot `robot`
    following configurations q (K, nq) at times t (K,) [s], published at
    `fps` frames per second; the recording's time 0 is t[0]. markers: name
    -> (t, p (K, 2) [m]) ground-plane points drawn as TeleopVisualizer's
    markers; skeleton: the operator drawn beside the robot (SkeletonDrawer).
    None without Meshcat."""
    meshcat = offline_meshcat()
    if meshcat is None:
        return None
    t0 = float(t[0])
    t = np.asarray(t, dtype=float) - t0
    q = np.asarray(q, dtype=float)
    if len(t) < 2:
        t, q = np.r_[t, t[-1] + 1e-3], np.vstack([q, q])
    builder = DiagramBuilder()
    station = AddKinematicStation(builder, load_robot_config(robot=robot))
    source = builder.AddSystem(TrajectorySource(PiecewisePolynomial.ZeroOrderHold(t, q.T)))
    builder.Connect(source.get_output_port(), station.to_geometry_pose.get_input_port())
    set_default_camera(meshcat)
    viz = MeshcatVisualizer.AddToBuilder(
        builder, station.scene_graph, meshcat,
        MeshcatVisualizerParams(publish_period=1.0 / fps, role=Role.kIllustration))
    sim = Simulator(builder.Build())
    viz.StartRecording(False)
    sim.Initialize()
    sim.AdvanceTo(float(t[-1]))
    for name, (tm, p) in (markers or {}).items():
        path = f"{ROOT}/markers/{name}"
        meshcat.SetObject(path, Sphere(0.012), MARKER_COLOURS[name])
        for k, j in _frames(tm, t0, fps):  # the last sample at or before each frame's time
            if np.all(np.isfinite(p[j])):
                meshcat.SetTransform(path, RigidTransform([p[j][0], p[j][1], 0.002]),
                                     time_in_recording=k / fps)
    if skeleton is not None and skeleton.t.size:
        drawer = SkeletonDrawer(meshcat, skeleton.view)
        for k, j in _frames(skeleton.t, t0, fps):
            drawer.draw(skeleton.p_WS[j], skeleton.quat_WPelvis[j], k / fps)
    viz.StopRecording()
    viz.PublishRecording()
    return meshcat.StaticHtml()


def replay_window(t_first: float, t_last: float, start: Optional[float], end: Optional[float],
                  max_s: Optional[float]) -> tuple[float, float]:
    """The window [a, b] [s] of a log spanning [t_first, t_last]: from start
    (default: max_s before the end, or the beginning) to end (default the end)."""
    b = t_last if end is None else min(float(end), t_last)
    if start is not None:
        a = max(float(start), t_first)
    elif max_s is not None:
        a = max(t_first, b - float(max_s))
    else:
        a = t_first
    if not b > a:
        raise UsageError(f"the window [{start}, {end}] s holds no part of the log "
                         f"[{t_first:.3f}, {t_last:.3f}] s")
    return a, b


def _scenario_of(run_dir: Path) -> Scenario:
    path = run_dir / "scenario.yaml"
    if not path.is_file():
        raise RunFolderError(f"{run_dir}: no scenario.yaml (is it a run folder?)")
    return load_scenario(str(path))


def replay_html_from_log(run_dir, scenario: Optional[Scenario] = None, *,
                         start: Optional[float] = None, end: Optional[float] = None,
                         fps: Optional[float] = None, signals: Optional[dict] = None
                         ) -> Optional[str]:
    """replay.html of a run folder's log over [start, end] [s] (default the
    last scenario.log.replay_max_s seconds) at fps (default the scenario's
    visualization rate). signals: the run's signals already loaded (its
    plant_state, markers and human_segments). The skeleton is drawn when
    the log has human_segments and its `skeleton` metadata (and the
    scenario's visualizer.show_skeleton)."""
    run_dir = Path(run_dir)
    scenario = scenario if scenario is not None else _scenario_of(run_dir)
    if signals is None or "plant_state" not in signals:
        signals = load_run(run_dir, names=["plant_state", "balance", "com_desired",
                                           "com_corrected", "human_segments"])
    log = run_dir / LOG_FILE
    metadata = read_run_metadata(log) if log.is_file() else {}
    if "plant_state" not in signals or signals["plant_state.t"].size == 0:
        raise RunFolderError(f"{run_dir}: the log has no plant_state samples")
    t_all = signals["plant_state.t"]
    fps = float(fps) if fps is not None else 1.0 / scenario.visualization.publish_period
    if not fps > 0:
        raise UsageError(f"--fps must be > 0, got {fps}")
    max_s = scenario.log.replay_max_s if start is None else None
    a, b = replay_window(float(t_all[0]), float(t_all[-1]), start, end, max_s)
    sel = (t_all >= a - 1e-12) & (t_all <= b + 1e-12)
    nq = int(round(signals["plant_state"].shape[0] + 1) // 2)  # [q (nq), v (nq - 1)]
    q = signals["plant_state"][:nq, sel].T
    skeleton = _skeleton(signals, metadata, a, b) if scenario.visualizer.show_skeleton else None
    return replay_html(t_all[sel], q, scenario.robot, fps, markers=_markers(signals, a, b),
                       skeleton=skeleton)


def cli_replay_html(args) -> int:
    """`icub-teleop replay-html RUN [--start S] [--end S] [--fps F] [--out FILE]`."""
    run_dir = Path(args.run_dir)
    if not run_dir.is_dir():
        raise RunFolderError(f"{run_dir}: no such run folder")
    scenario = copy.deepcopy(_scenario_of(run_dir))
    html = replay_html_from_log(run_dir, scenario, start=args.start, end=args.end, fps=args.fps)
    if html is None:
        raise RunFolderError("Meshcat could not start: no replay.html written")
    out = Path(args.out) if args.out else run_dir / "replay.html"
    atomic_write_bytes(out, html.encode())
    print(f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB)")
    return 0
