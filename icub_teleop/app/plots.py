"""Plots of a teleoperation run, like the paper's figures.

- fig5_zmp.png       ZMP (from the measured CoM motion, LIPM) and the
                     corrector's ZMP against the support polygon (Fig. 5)
- fig6_com.png       CoM desired (retargeted) vs stabilised (corrected) and
                     measured (Fig. 6)
- fig8_com_zmp.png   CoM and ZMP trajectories on the ground plane (Fig. 8)
- fig9_joints.png    retargeted vs actual upper-body joint trajectories (Fig. 9)
- contact_mode.png   contact mode and support phase, CoM and ZMP against the
                     changing polygons, swing sole height (single support)
- support_polygons.png  ground plane: the ZMP polygon of each support phase,
                     the CoM and ZMP paths by phase

`icub-teleop plot RUN_DIR` remakes them from a run's log (cli_plot).
"""

import json
import warnings
from pathlib import Path

import numpy as np

from ..balance.monitor import SLICES as BAL
from ..balance.support_planner import LOG, PHASE_NAMES, Phase
from ..errors import RunFolderError
from ..robot.icub import JOINT_NAMES, upper_body_indices
from .run_folder import atomic_write_json, atomic_write_npz
from .run_log import load_run
from .scenario import load_scenario
from .summary import rebuilt_summary


def _mpl():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _t(signals, name):
    return signals[f"{name}.t"]


def shoelace_area(outline: np.ndarray) -> float:
    """Area [m^2] of a simple polygon's vertices (K, 2), in order (a closed
    outline, last vertex = first, gives the same)."""
    x, y = outline[:, 0], outline[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def polygon_outline(signals):
    """The support polygon of the run: of the logged contact polygons
    (`support_polygon`, NaN-padded CCW vertices per sample) the one of
    largest area, i.e. the whole feet's when both soles stood flat at any
    time (the first samples, before the contact settles, may hold only a
    sliver of the front corners). Closed outline (K + 1, 2) [m], or None."""
    if "support_polygon" not in signals:
        return None
    V = signals["support_polygon"].T  # (N, 16): x0 y0 x1 y1 ...
    best, best_area = None, 0.0
    seen = set()
    for row in V:
        key = row.tobytes()
        if key in seen:
            continue
        seen.add(key)
        pts = row.reshape(-1, 2)
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        if len(pts) >= 3:
            a = shoelace_area(pts)
            if a > best_area:
                best, best_area = pts, a
    return None if best is None else np.vstack([best, best[:1]])


def plot_zmp(signals, out: Path, title=""):
    fig = zmp_figure(signals, title)
    fig.savefig(out, dpi=120)
    _mpl().close(fig)


def zmp_figure(signals, title=""):
    """Fig. 5: the ZMP on the ground against the support polygon's area,
    and the ZMP's and CoP's margins in it over time."""
    plt = _mpl()
    b = signals["balance"].T
    tb = _t(signals, "balance")
    zmp_lipm = b[:, BAL["p_WZmp_lipm"]]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    ax = axes[0]
    poly = polygon_outline(signals)
    if poly is not None:
        ax.fill(poly[:, 0], poly[:, 1], color="0.85", label="support polygon")
    ax.plot(zmp_lipm[:, 0], zmp_lipm[:, 1], color="tab:red", lw=1, label="ZMP (measured CoM, LIPM)")
    if "zmp_corrector" in signals:
        z = signals["zmp_corrector"].T
        ax.plot(z[:, 0], z[:, 1], color="tab:blue", lw=1, label="ZMP of the corrector")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(fontsize=8, loc="best")
    ax.set_title("ZMP on the ground")
    ax = axes[1]
    margin = b[:, BAL["polygon_margin_zmp"]]
    ax.plot(tb, np.where(np.isfinite(margin), margin, np.nan) * 1000, color="tab:red",
            label="ZMP margin (LIPM)")
    ax.plot(tb, np.where(np.isfinite(b[:, BAL["polygon_margin_cop"]]),
                         b[:, BAL["polygon_margin_cop"]], np.nan) * 1000,
            color="tab:green", lw=0.8, label="CoP margin")
    ax.axhline(0, color="k", lw=0.8)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("distance inside the support polygon [mm]")
    ax.legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def plot_com(signals, out: Path, title=""):
    plt = _mpl()
    fig, axes = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
    b = signals["balance"].T
    for k, ax in enumerate(axes):
        if "com_desired" in signals:
            ax.plot(_t(signals, "com_desired"), signals["com_desired"][k], color="tab:red",
                    label="desired (retargeted)")
        if "com_corrected" in signals:
            ax.plot(_t(signals, "com_corrected"), signals["com_corrected"][k], color="tab:blue",
                    label="stabilised (ZMP corrector)")
        ax.plot(_t(signals, "balance"), b[:, BAL["p_WCoM"]][:, k], color="tab:green", lw=0.8,
                label="measured")
        ax.set_ylabel(f"CoM {'xy'[k]} [m]")
    axes[0].legend(fontsize=8)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)


def plot_com_zmp(signals, out: Path, title=""):
    fig = com_zmp_figure(signals, title)
    fig.savefig(out, dpi=120)
    _mpl().close(fig)


def com_zmp_figure(signals, title=""):
    """Fig. 8: the CoM and the ZMP paths on the ground against the support
    polygon's area."""
    plt = _mpl()
    b = signals["balance"].T
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    poly = polygon_outline(signals)
    for ax, (label, data) in zip(axes, (("CoM", b[:, BAL["p_WCoM"]][:, :2]),
                                        ("ZMP", b[:, BAL["p_WZmp_lipm"]]))):
        if poly is not None:
            ax.fill(poly[:, 0], poly[:, 1], color="0.85")
        ax.plot(data[:, 0], data[:, 1], lw=1)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_title(f"{label} trajectory")
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def plot_joints(signals, out: Path, joint_names, upper_idx, q_index, title=""):
    plt = _mpl()
    qd = signals["q_desired"]
    td = _t(signals, "q_desired")
    x = signals["plant_state"]
    tx = _t(signals, "plant_state")
    n = len(upper_idx)
    cols = 4
    rows = int(np.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(14, 2.0 * rows), sharex=True)
    for k, j in enumerate(upper_idx):
        ax = axes.flat[k]
        ax.plot(td, np.degrees(qd[j]), color="tab:red", lw=1, label="retargeted")
        ax.plot(tx, np.degrees(x[q_index[j]]), color="tab:blue", lw=1, label="actual")
        ax.set_title(joint_names[j], fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=7)
    fig.suptitle(title + " (deg)")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def _extents(signals, name, k):
    """(t, lo, hi) of a logged NaN-padded polygon's extent along axis k, or None."""
    if name not in signals:
        return None
    V = signals[name].T.reshape(len(_t(signals, name)), -1, 2)
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return _t(signals, name), np.nanmin(V[:, :, k], axis=1), np.nanmax(V[:, :, k], axis=1)


def _shade_single_support(ax, signals):
    """Grey bands over the times the robot stood on one foot (SWING)."""
    if "support_phase" not in signals:
        return
    t = _t(signals, "support_phase")
    on = np.rint(signals["support_phase"][LOG["phase"]]) == Phase.SWING
    edges = np.flatnonzero(np.diff(np.concatenate([[0], on.astype(int), [0]])))
    for a, b in zip(edges[::2], edges[1::2]):
        ax.axvspan(t[a], t[min(b, len(t) - 1)], color="tab:orange", alpha=0.12, lw=0)


def plot_contact_mode(signals, out: Path, title=""):
    """Contact mode (the mapper's) and support phase; CoM and ZMP against
    the changing polygons (the feet in contact, and the corrector's ZMP
    polygon: the planned feet shrunk by the phase's margins), per axis;
    the swing sole's height. Single support shaded."""
    plt = _mpl()
    if "contact_mode" not in signals:
        return
    phases = "support_phase" in signals
    b = signals["balance"].T
    tb = _t(signals, "balance")
    n = 4 if phases else 3
    fig, axes = plt.subplots(n, 1, figsize=(10, 2.2 * n + 0.6), sharex=True)
    ax = axes[0]
    ax.step(_t(signals, "contact_mode"), signals["contact_mode"][0], where="post",
            label="operator (mapper)")
    ax.set_yticks([0, 1, 2], ["double", "left", "right"])
    ax.set_ylabel("contact mode")
    if phases:

        sp = signals["support_phase"]
        ax.step(_t(signals, "support_phase"), sp[LOG["support_mode"]], where="post",
                color="tab:red", lw=0.9, ls="--", label="robot's support feet")
        ax2 = ax.twinx()
        ax2.step(_t(signals, "support_phase"), sp[LOG["phase"]], where="post",
                 color="tab:green", lw=0.9, label="support phase")
        ax2.set_yticks(range(len(PHASE_NAMES)), PHASE_NAMES, fontsize=7)
        ax2.set_ylabel("phase", color="tab:green")
        ax2.legend(fontsize=7, loc="upper right")
    ax.legend(fontsize=7, loc="upper left")
    for k, ax in enumerate(axes[1:3]):
        e = _extents(signals, "support_polygon", k)
        if e is not None:
            ax.fill_between(e[0], e[1], e[2], color="0.85", step="post",
                            label="feet in contact")
        e = _extents(signals, "zmp_polygon", k)
        if e is not None:
            ax.step(e[0], e[1], where="post", color="tab:blue", lw=1.0, ls="--",
                    label="ZMP polygon (corrector)")
            ax.step(e[0], e[2], where="post", color="tab:blue", lw=1.0, ls="--")
        ax.plot(tb, b[:, BAL["p_WCoM"]][:, k], color="k", lw=1.0, label="CoM (measured)")
        ax.plot(tb, b[:, BAL["p_WZmp_lipm"]][:, k], color="tab:red", lw=0.7,
                label="ZMP (measured CoM, LIPM)")
        if "zmp_corrector" in signals:
            ax.plot(_t(signals, "zmp_corrector"), signals["zmp_corrector"][k], color="tab:blue",
                    lw=0.5, alpha=0.5, label="ZMP of the corrector")
        _shade_single_support(ax, signals)
        ax.set_ylabel(f"{'xy'[k]} [m]")
        ax.legend(fontsize=6, loc="upper left", ncol=3, framealpha=0.7)
    if phases:
        ax = axes[3]

        sp = signals["support_phase"]
        ts = _t(signals, "support_phase")
        ax.plot(ts, sp[LOG["swing_height_m"]] * 100, color="k", lw=1.0,
                label="swing sole height (measured)")
        ax.plot(ts, sp[LOG["swing_dz"]] * 100, color="tab:purple", lw=0.8, ls="--",
                label="its reference offset")
        ax.axhline(2.0, color="tab:red", lw=0.6, ls=":")
        _shade_single_support(ax, signals)
        ax.set_ylabel("height [cm]")
        ax.legend(fontsize=7, loc="upper right")
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)


def plot_support_polygons(signals, out: Path, title=""):
    """Ground plane: the corrector's ZMP polygon at each change of support
    phase, with the CoM and the measured ZMP paths, coloured by phase."""
    if "support_phase" not in signals or "zmp_polygon" not in signals:
        return
    plt = _mpl()

    sp, ts = signals["support_phase"], _t(signals, "support_phase")
    phase = np.rint(sp[LOG["phase"]]).astype(int)
    b, tb = signals["balance"].T, _t(signals, "balance")
    colours = plt.get_cmap("Dark2")
    fig, ax = plt.subplots(figsize=(7, 6))
    poly = signals["zmp_polygon"].T
    shapes: dict = {}  # distinct polygons (to the mm) -> the phases that used them
    for i in np.concatenate([[0], np.flatnonzero(np.diff(phase)) + 1]):
        pts = poly[min(i, len(poly) - 1)].reshape(-1, 2)
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        if len(pts) >= 3:
            key = np.round(pts, 3).tobytes()
            entry = shapes.setdefault(key, (pts, []))
            if PHASE_NAMES[phase[i]] not in entry[1]:
                entry[1].append(PHASE_NAMES[phase[i]])
    for n, (pts, names) in enumerate(shapes.values()):
        c = np.vstack([pts, pts[:1]])
        ax.plot(c[:, 0], c[:, 1], color=f"C{n}", lw=1.4, ls=("-", "--", ":", "-.")[n % 4],
                label="ZMP polygon: " + ", ".join(names))
    ph_b = np.rint(np.interp(tb, ts, phase)).astype(int)
    for k, name in enumerate(PHASE_NAMES):
        sel = ph_b == k
        if sel.any():
            ax.plot(b[sel, BAL["p_WZmp_lipm"]][:, 0], b[sel, BAL["p_WZmp_lipm"]][:, 1], ".",
                    ms=1.5, color=colours(k), alpha=0.5)
            ax.plot(b[sel, BAL["p_WCoM"]][:, 0], b[sel, BAL["p_WCoM"]][:, 1], ".", ms=2.5,
                    color=colours(k), label=f"CoM ({name})")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(fontsize=7, loc="best")
    ax.set_title("CoM (large dots), measured ZMP (small) and the ZMP polygons")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)


def make_plots(out_dir: Path, signals: dict, summary: dict) -> None:
    """Every plot of a run folder from its signals and summary (its title and,
    for the joints, `q_index`: the joints' rows in the plant's q)."""
    joint_names, upper_idx = JOINT_NAMES, upper_body_indices()
    q_index = summary.get("q_index") or list(range(7, 7 + 32))
    title = f"{summary.get('scenario', '')}" + (
        "" if summary.get("zmp_correction", True) else " (no ZMP correction)")
    out_dir = Path(out_dir)
    plot_zmp(signals, out_dir / "fig5_zmp.png", title)
    plot_com(signals, out_dir / "fig6_com.png", title)
    plot_com_zmp(signals, out_dir / "fig8_com_zmp.png", title)
    if "q_desired" in signals:
        plot_joints(signals, out_dir / "fig9_joints.png", joint_names, upper_idx, q_index, title)
    plot_contact_mode(signals, out_dir / "contact_mode.png", title)
    plot_support_polygons(signals, out_dir / "support_polygons.png", title)


def cli_plot(args) -> int:
    """`icub-teleop plot RUN_DIR`: remake a run folder's plots from its log
    (or its signals.npz). A run that ended without its wrap-up (SIGKILL, a
    crash: no summary.json) gets them too: signals.npz and summary.json are
    rebuilt from what its log holds, up to its last complete chunk."""
    run = Path(args.run_dir)
    if not run.is_dir():
        raise RunFolderError(f"{run}: no such run folder")
    signals = load_run(run)
    if not any(k.endswith(".t") and signals[k].size for k in signals):
        raise RunFolderError(f"{run}: the log holds no samples")
    summary_path = run / "summary.json"
    if summary_path.is_file():
        summary = json.loads(summary_path.read_text())
    else:
        scenario = load_scenario(str(run / "scenario.yaml"))
        summary = rebuilt_summary(signals, scenario, str(run))
        atomic_write_npz(run / "signals.npz", signals)
        atomic_write_json(summary_path, summary)
        print(f"{run}: no summary.json (the run was killed?): rebuilt it and signals.npz "
              f"from the log, {summary['simulated_s']:.2f} s")
    make_plots(run, signals, summary)
    print(f"plots written to {run}")
    return 0
