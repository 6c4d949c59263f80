"""The paper's with/without comparison, on scenarios and on recordings.

    icub-teleop compare [squat hip_roll grasp fall_back] --out DIR

runs each scenario twice, with the ZMP correction and without it (the
corrector passing the retargeted CoM through), and writes DIR/<scenario>-
{zmp,nozmp}/ (full run folders), DIR/comparison.md (a markdown table),
DIR/fig5_zmp_comparison.png (the ZMP of the measured CoM motion with and
without correction against the support polygon, as the paper's Fig. 5) and
DIR/fig6_com_comparison.png (CoM desired vs stabilised, Fig. 6).

    icub-teleop compare --input REC [REC ...] --out DIR [--modes M,...]
                        [--speed K] [--start S --end S] [--jobs N]

runs each recording (an .mvnx, .bvh or YARP-dump folder) in each mode
(`MODES`, typed scenario overrides: `CompareMode`) on the `replay` scenario
(or the one scenario named), and writes DIR/<take>/<mode>/ (run folders),
DIR/results.json (a list of rows: take, mode, speed and the summary's
figures: `ROW_KEYS`), DIR/results.md (the tables, the command, the machine),
DIR/results_summary.md (a compact table for a README) and per take
DIR/<take>/fig5_zmp_modes.png, fig6_com_modes.png and corrector_zmp.png. The four
modes of the paper's ablation:
- correction: the shipped system;
- no_correction: the ZMP corrector passes the retargeted CoM through;
- raw: no correction and no CoM clamp in the mapper (retargeting.com.clamp
  false): the retargeted references straight into the controller;
- paper_stack: the correction on, the paper's stack
  (lFoot + rFoot + head) / (com + base + torso + lArm + rArm) (and its
  single-support counterparts: the CoM back on the base's level).
"""

import json
import os
import platform
import shlex
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Optional

import numpy as np
from pydrake.common.yaml import yaml_dump_typed, yaml_load_typed

from ..balance.monitor import SLICES as BAL
from ..control.controller import PAPER_STACK
from ..errors import UsageError
from .plots import polygon_outline
from .run import check_input, run_scenario
from .run_folder import (
    atomic_write_bytes,
    atomic_write_json,
    default_run_dir,
    make_folder,
)
from .scenario import Scenario, load_scenario

DEFAULT_SCENARIOS = ("squat", "hip_roll", "grasp", "fall_back")
ROWS = (
    ("fell", "fell", "{}"),
    ("zmp_inside_fraction", "ZMP inside polygon", "{:.3f}"),
    ("zmp_min_margin_m", "min ZMP margin [mm]", "mm"),
    ("max_foot_tilt_deg", "max foot tilt [deg]", "{:.2f}"),
    ("max_foot_slip_m", "max foot slip [mm]", "mm"),
    ("upper_body_rmse_deg", "upper-body RMSE [deg]", "{:.2f}"),
    ("com_correction_max_m", "max CoM correction [mm]", "mm"),
)


def _fmt(v, fmt):
    if v is None:
        return "–"
    if fmt == "mm":
        return "–inf" if v == -np.inf else f"{1000 * v:.1f}"
    return fmt.format(v)


def run_pair(name: str, out_dir: Path, quiet: bool = True) -> dict:
    res = {}
    for zmp in (True, False):
        sc = load_scenario(name)
        sc.zmp.enabled = zmp
        sc.log.replay_html = False
        tag = "zmp" if zmp else "nozmp"
        run_dir = out_dir / f"{name}-{tag}"
        res[tag] = (run_scenario(sc, run_dir, progress=not quiet), run_dir)
    return res


def table(results: dict) -> str:
    names = list(results)
    head = "| | " + " | ".join(f"{n} with | {n} without" for n in names) + " |"
    sep = "|---|" + "---|---|" * len(names)
    lines = [head, sep]
    for key, label, fmt in ROWS:
        cells = []
        for n in names:
            for tag in ("zmp", "nozmp"):
                cells.append(_fmt(results[n][tag][0].get(key), fmt))
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def figures(results: dict, out_dir: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(results)
    cols = 2
    rows = int(np.ceil(len(names) / cols))
    fig5, axes5 = plt.subplots(rows, cols, figsize=(11, 4.5 * rows), squeeze=False)
    fig6, axes6 = plt.subplots(rows, cols, figsize=(11, 3.6 * rows), squeeze=False)
    for k, n in enumerate(names):
        ax, ax6 = axes5.flat[k], axes6.flat[k]
        for tag, colour, label in (("nozmp", "tab:red", "without correction"),
                                   ("zmp", "tab:blue", "with correction")):
            summary, run_dir = results[n][tag]
            sig = dict(np.load(run_dir / "signals.npz"))
            b = sig["balance"].T
            t = sig["balance.t"]
            if summary.get("fell_at_s") is not None:
                keep = t <= summary["fell_at_s"] + 0.1
            else:
                keep = np.ones_like(t, dtype=bool)
            if tag == "zmp":
                poly = polygon_outline(sig)
                if poly is not None:
                    ax.fill(poly[:, 0], poly[:, 1], color="0.85", label="support polygon", zorder=0)
                ax6.plot(sig["com_desired.t"], sig["com_desired"][1], color="tab:red",
                         label="CoM y desired")
                ax6.plot(sig["com_corrected.t"], sig["com_corrected"][1], color="tab:blue",
                         label="CoM y stabilised")
                ax6.plot(sig["com_desired.t"], sig["com_desired"][0], color="tab:red", ls="--",
                         label="CoM x desired")
                ax6.plot(sig["com_corrected.t"], sig["com_corrected"][0], color="tab:blue",
                         ls="--", label="CoM x stabilised")
            z = b[keep][:, BAL["p_WZmp_lipm"]]
            fell = " (fell)" if summary.get("fell") else ""
            ax.plot(z[:, 0], z[:, 1], color=colour, lw=1, label=label + fell)
        ax.set_title(n)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_xlim(-0.2, 0.2)
        ax.set_ylim(-0.2, 0.2)
        ax.set_aspect("equal")
        ax.legend(fontsize=7, loc="upper right")
        ax6.set_title(n)
        ax6.set_xlabel("t [s]")
        ax6.set_ylabel("[m]")
        ax6.legend(fontsize=7)
    for axes in (axes5, axes6):
        for ax in list(axes.flat)[len(names):]:
            ax.axis("off")
    fig5.suptitle("ZMP of the measured CoM motion (LIPM), with and without the ZMP correction")
    fig5.tight_layout()
    fig5.savefig(out_dir / "fig5_zmp_comparison.png", dpi=100)
    fig6.suptitle("CoM desired (retargeted) and stabilised (ZMP corrector)")
    fig6.tight_layout()
    fig6.savefig(out_dir / "fig6_com_comparison.png", dpi=100)
    plt.close(fig5)
    plt.close(fig6)


def compare(names, out_dir: Path, quiet: bool = True) -> dict:
    out_dir = Path(out_dir)
    make_folder(out_dir)
    results = {n: run_pair(n, out_dir, quiet) for n in names}
    md = table(results)
    (out_dir / "comparison.md").write_text(md + "\n")
    figures(results, out_dir)
    (out_dir / "comparison.json").write_text(json.dumps(
        {n: {tag: {k: r[0].get(k) for k, _, _ in ROWS} for tag, r in v.items()}
         for n, v in results.items()}, indent=1, default=float))
    return results


# ---------------------------------------------------------------- recordings
# the paper's stack with single support: the stance foot and the swing sole
# where the double-support stack has the feet, the CoM on the base's level
PAPER_SINGLE_SUPPORT_STACKS = {
    "left": "(lFoot + rSwing + head) / (com + base + torso + lArm + rArm)",
    "right": "(rFoot + lSwing + head) / (com + base + torso + lArm + rArm)",
}


@dataclass
class CompareMode:
    """One mode of the comparison: typed overrides of a scenario.

    zmp_correction: scenario.zmp.enabled (false: the corrector passes the
      retargeted CoM through).
    com_clamp: scenario.retargeting.com.clamp (false: the mapper's CoM map
      unclamped, the paper's eq. 4-7).
    stack, single_support_stacks: the controller's stacks ("" / {}: the
      scenario's).
    orthogonal_reference: scenario.retargeting.com.orthogonal_reference
      ("": the scenario's; "feet_line" is the paper's eq. 6-7).
    kinematic: scenario.kinematic (None: the scenario's).
    task_weights: the controller tasks' weights by task name ({}: the
      scenario's).
    com_feedback_gain_per_s: scenario.zmp.com_feedback_gain_per_s, the
      single-support measured CoM feedback (None: the scenario's);
      com_feedback_planned: scenario.zmp.com_feedback_planned (None: the
      scenario's).
    """

    description: str = ""
    zmp_correction: bool = True
    com_clamp: bool = True
    stack: str = ""
    single_support_stacks: dict[str, str] = field(default_factory=dict)
    orthogonal_reference: str = ""
    kinematic: Optional[bool] = None
    task_weights: dict[str, float] = field(default_factory=dict)
    com_feedback_gain_per_s: Optional[float] = None
    com_feedback_planned: Optional[bool] = None

    def apply(self, scenario: Scenario) -> Scenario:
        """A copy of `scenario` with this mode's overrides, validated."""
        sc = yaml_copy(scenario)
        sc.zmp.enabled = self.zmp_correction
        sc.retargeting.com.clamp = self.com_clamp
        if self.stack:
            sc.controller.stack = self.stack
        if self.single_support_stacks:
            sc.controller.single_support_stacks = dict(self.single_support_stacks)
        if self.orthogonal_reference:
            sc.retargeting.com.orthogonal_reference = self.orthogonal_reference
        if self.kinematic is not None:
            sc.kinematic = self.kinematic
        for task, w in self.task_weights.items():
            sc.controller.tasks[task].weight = float(w)
        if self.com_feedback_gain_per_s is not None:
            sc.zmp.com_feedback_gain_per_s = float(self.com_feedback_gain_per_s)
        if self.com_feedback_planned is not None:
            sc.zmp.com_feedback_planned = bool(self.com_feedback_planned)
        sc.validate()
        return sc


_PAPER = dict(stack=PAPER_STACK, single_support_stacks=PAPER_SINGLE_SUPPORT_STACKS)
MODES: dict[str, CompareMode] = {
    "correction": CompareMode("the shipped system"),
    "no_correction": CompareMode("the ZMP corrector passes the CoM through",
                                 zmp_correction=False),
    "raw": CompareMode("no ZMP correction, no CoM clamp in the mapper",
                       zmp_correction=False, com_clamp=False),
    "paper_stack": CompareMode("correction on, the paper's stack", **_PAPER),
    # targeted variants: which element keeps the robot up
    "raw_paper_stack": CompareMode("raw, with the paper's stack (the CoM soft, beside "
                                   "the base)", zmp_correction=False, com_clamp=False,
                                   **_PAPER),
    "raw_paper_feet_line": CompareMode("raw_paper_stack with the paper's feet-line CoM "
                                       "map (eq. 6-7, not anchored at the start)",
                                       zmp_correction=False, com_clamp=False,
                                       orthogonal_reference="feet_line", **_PAPER),
    "raw_paper_com_weight_1": CompareMode("raw_paper_stack with the CoM task weighted as "
                                          "the base's (1, not 10)", zmp_correction=False,
                                          com_clamp=False, task_weights={"com": 1.0}, **_PAPER),
    "raw_kinematic": CompareMode("raw without physics: the controller's own model, "
                                 "ideal position control", zmp_correction=False,
                                 com_clamp=False, kinematic=True),
    # the single-support measured CoM feedback, off as shipped
    "com_feedback": CompareMode("correction, with the single-support measured CoM "
                                "feedback (zmp.com_feedback_gain_per_s 2)",
                                com_feedback_gain_per_s=2.0, com_feedback_planned=False),
    "com_feedback_planned": CompareMode("com_feedback with its offset planned by the ZMP "
                                        "QP (zmp.com_feedback_planned)",
                                        com_feedback_gain_per_s=2.0,
                                        com_feedback_planned=True),
}
DEFAULT_MODES = ("correction", "no_correction", "raw", "paper_stack")


def yaml_copy(scenario: Scenario) -> Scenario:
    """A deep copy of a scenario (its typed YAML round trip)."""
    return yaml_load_typed(schema=Scenario, data=yaml_dump_typed(scenario))


# figures of a row, from the run's summary.json (dotted: nested keys)
ROW_KEYS = (
    "completed", "fell", "fell_at_s", "zmp_inside_fraction", "zmp_min_margin_m",
    "cop_min_margin_m", "max_foot_tilt_deg", "max_foot_slip_m", "max_stance_foot_tilt_deg",
    "max_stance_foot_slip_m", "max_swing_foot_tilt_deg", "max_swing_foot_slip_m",
    "upper_body_rmse_deg", "upper_body_lag_s", "leg_joint_rmse_deg", "leg_joint_correlation",
    "com_rmse_m", "com_correction_max_m", "com_drift_m", "base_height_drop_m",
    "corrector_zmp_max_jump_m", "corrector_zmp_p99_jump_m", "com_desired_max_step_m",
    "com_desired_held_fraction", "zmp_constraint_active_fraction",
    "cop_model_gap.lipm_rms_m", "cop_model_gap.lipm_p99_m",
    "cop_model_gap.lipm_angular_rms_m", "cop_model_gap.lipm_angular_p99_m",
    "reference_speed_fraction_of_limit.p95", "reference_speed_fraction_of_limit.max",
    "command.max_speed_fraction_of_limit", "single_support", "leg_joint_rmse_deg_per_joint",
    "leg_joint_correlation_per_joint", "simulated_s", "realtime_factor", "reason",
)


@dataclass
class CompareJob:
    """One run of the comparison: a recording in a mode."""

    take: str
    source: str
    mode: str
    run_dir: str
    base_scenario: str = "replay"
    speed: float = 1.0
    start_s: float = 0.0
    end_s: float = 0.0
    kinematic: bool = False
    resume: bool = False
    existing_only: bool = False  # report a finished run folder, never run


JOB_FILE = "compare_job.yaml"  # in a run folder: the scenario compare resolved for it


def take_name(source: str) -> str:
    """A recording's name: its folder's or its file's stem."""
    p = Path(source.rstrip("/"))
    return p.stem if p.suffix else p.name


def job_scenario(job: CompareJob) -> Scenario:
    """The scenario a job runs: its base scenario on its recording (as
    `--input` sets it), windowed, time-warped by its speed, in its mode."""
    sc = load_scenario(job.base_scenario)
    sc.motion.source = job.source
    sc.requires_input = False
    if sc.mvn_source.mode == "live":
        sc.mvn_source.mode = "replay"
    sc.motion.start_s, sc.motion.end_s = job.start_s, job.end_s
    if job.speed != 1.0:
        sc.motion.variant = ",".join(v for v in (sc.motion.variant, f"speed={job.speed:g}") if v)
    if job.kinematic:
        sc.kinematic = True
    sc.log.replay_html = False
    sc = MODES[job.mode].apply(sc)
    sc.name = f"{job.take}-{job.mode}" + ("" if job.speed == 1.0 else f"-x{job.speed:g}")
    return sc


def _get(summary: dict, key: str):
    v = summary
    for part in key.split("."):
        if not isinstance(v, dict):
            return None
        v = v.get(part)
    return v


def run_job(job: CompareJob) -> Optional[dict]:
    """Run one job (or, with job.resume, reuse its run folder when it holds
    a summary of the same resolved scenario) and return its row (None: with
    job.existing_only, no such folder)."""
    sc = job_scenario(job)
    run_dir = Path(job.run_dir)
    resolved = yaml_dump_typed(sc)
    summary = None
    if job.resume and (run_dir / "summary.json").is_file():
        # the job's scenario as compare resolved it (the kinematic fast path
        # writes scenario.yaml with its own periods)
        same = [f for f in (JOB_FILE, "scenario.yaml")
                if (run_dir / f).is_file() and (run_dir / f).read_text() == resolved]
        if same:
            summary = json.loads((run_dir / "summary.json").read_text())
    if summary is None and job.existing_only:
        return None
    if summary is None:
        summary = run_scenario(sc, run_dir, progress=False)
        atomic_write_bytes(run_dir / JOB_FILE, resolved.encode())
    row = {"take": job.take, "mode": job.mode, "speed": job.speed, "source": job.source,
           "window_s": [job.start_s, job.end_s], "run_dir": str(run_dir)}
    row.update({k: _get(summary, k) for k in ROW_KEYS})
    return row


def compare_recordings(sources: list[str], out_dir: Path, modes=DEFAULT_MODES, *,
                       base_scenario: str = "replay", speed: float = 1.0,
                       start_s: float = 0.0, end_s: float = 0.0, kinematic: bool = False,
                       jobs: int = 1, resume: bool = False, existing_only: bool = False,
                       command: str = "", progress: bool = True) -> list[dict]:
    """Run every recording in every mode; write results.json, results.md and
    the per-take figures into out_dir. Returns the rows (take-major, in the
    order given). existing_only: run nothing, report the run folders that
    hold a finished job (the tables of a comparison stopped part-way)."""
    unknown = [m for m in modes if m not in MODES]
    if unknown:
        raise UsageError(f"unknown compare mode(s) {unknown}; known: {', '.join(MODES)}")
    if not (np.isfinite(speed) and speed > 0):
        raise UsageError(f"--speed must be > 0, got {speed}")
    names = [take_name(s) for s in sources]
    if len(set(names)) != len(names):
        raise UsageError(f"two recordings have the same name: {names}")
    out_dir = Path(out_dir)
    make_folder(out_dir)
    todo = [CompareJob(n, str(s), m, str(out_dir / n / m), base_scenario, speed, start_s,
                       end_s, kinematic, resume or existing_only, existing_only)
            for n, s in zip(names, sources) for m in modes]
    for job in todo:  # a bad mode or scenario fails here, before any run
        job_scenario(job)
    for job in todo[::len(modes)]:  # and a bad recording (each loaded once)
        check_input(job_scenario(job))
    wall0 = time.perf_counter()
    rows: list[Optional[dict]] = [None] * len(todo)

    def done(k: int, row: Optional[dict]) -> None:
        if row is None:
            if progress:
                print(f"  {todo[k].take} {todo[k].mode}: not run", file=sys.stderr)
            return
        rows[k] = row
        if progress:
            print(f"  [{sum(r is not None for r in rows)}/{len(todo)}] {row['take']} "
                  f"{row['mode']}: fell {row['fell']}, ZMP inside "
                  f"{_fmt(row['zmp_inside_fraction'], '{:.3f}')} "
                  f"({time.perf_counter() - wall0:.0f} s)", file=sys.stderr, flush=True)
        # what is done so far, whatever stops the rest
        atomic_write_json(out_dir / "results.json", [r for r in rows if r is not None])

    if jobs > 1:
        with ProcessPoolExecutor(max_workers=jobs, mp_context=get_context("spawn")) as pool:
            futures = {pool.submit(run_job, job): k for k, job in enumerate(todo)}
            for fut in as_completed(futures):
                done(futures[fut], fut.result())
    else:
        for k, job in enumerate(todo):
            done(k, run_job(job))
    final = [r for r in rows if r is not None]
    atomic_write_json(out_dir / "results.json", final)
    md = results_markdown(final, command=command,
                          wall_s=None if existing_only else time.perf_counter() - wall0)
    atomic_write_bytes(out_dir / "results.md", md.encode())
    atomic_write_bytes(out_dir / "results_summary.md", summary_markdown(final).encode())
    for n in dict.fromkeys(r["take"] for r in final):
        try:
            mode_figures([r for r in final if r["take"] == n], out_dir / n)
        except Exception as e:  # a figure never costs the results
            print(f"icub-teleop: warning: {n}: figures failed: {type(e).__name__}: {e}",
                  file=sys.stderr)
    return final


# ---- the tables
def _mm(v):
    return "–" if v is None else ("–inf" if v == -np.inf else f"{1000 * v:.1f}")


def _num(v, f="{:.2f}"):
    return "–" if v is None else f.format(v)


def _bold_if(text: str, cond: bool) -> str:
    return f"**{text}**" if cond else text


MAIN_COLUMNS = (
    ("fell", "fell", lambda r: _bold_if(str(r["fell"]), bool(r["fell"]))),
    ("zmp_in", "ZMP inside", lambda r: _bold_if(_num(r["zmp_inside_fraction"], "{:.3f}"),
                                                 (r["zmp_inside_fraction"] or 0) < 1.0)),
    ("zmp_m", "min ZMP margin [mm]", lambda r: _mm(r["zmp_min_margin_m"])),
    ("cop_m", "min CoP margin [mm]", lambda r: _mm(r["cop_min_margin_m"])),
    ("tilt", "max stance tilt [°]", lambda r: _num(r["max_stance_foot_tilt_deg"])),
    ("slip", "max stance slip [mm]", lambda r: _mm(r["max_stance_foot_slip_m"])),
    ("swing", "max swing tilt [°]", lambda r: _num(r["max_swing_foot_tilt_deg"])),
    ("ub", "upper-body RMSE [°]", lambda r: _num(r["upper_body_rmse_deg"])),
    ("lag", "upper-body lag [ms]", lambda r: _mm(r["upper_body_lag_s"])),
    ("leg", "leg RMSE [°]", lambda r: _num(r["leg_joint_rmse_deg"])),
    ("legc", "leg corr.", lambda r: _num(r["leg_joint_correlation"], "{:.3f}")),
    ("corr", "max CoM correction [mm]", lambda r: _mm(r["com_correction_max_m"])),
)


def _machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        from importlib.metadata import version
        drake = version("drake")
    except Exception:
        drake = "?"
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return (f"{cpu}, {os.cpu_count()} cores (`nproc`), {platform.system()} "
            f"{platform.release()}, Python {platform.python_version()}, Drake {drake}, "
            f"load average {load:.2f} at the end")


def results_markdown(rows: list[dict], command: str = "", wall_s: Optional[float] = None
                     ) -> str:
    """results.md: the main table (take x mode), the single-support and the
    corrector-ZMP tables, the modes, the command and the machine."""
    modes = list(dict.fromkeys(r["mode"] for r in rows))
    lines = []
    if command:
        lines += [f"Made by `{command}`"
                  + (f", {wall_s / 60:.0f} min" if wall_s else "") + f" on {_machine()}.", ""]
    lines += ["Modes: " + "; ".join(f"`{m}`: {MODES[m].description}" for m in modes) + ".", ""]
    head = "| take | mode | " + " | ".join(c[1] for c in MAIN_COLUMNS) + " |"
    lines += [head, "|" + "---|" * (len(MAIN_COLUMNS) + 2)]
    for r in rows:
        take = r["take"] + ("" if r.get("speed", 1.0) == 1.0 else f" ×{r['speed']:g}")
        if not r.get("completed"):
            take += " (not completed)"
        lines.append(f"| {take} | {r['mode']} | "
                     + " | ".join(c[2](r) for c in MAIN_COLUMNS) + " |")
    lines += ["", "ZMP: of the measured CoM motion (LIPM), against the polygon of the sole "
              "corners in contact; CoP: of the contact forces. Stance / swing: each foot by "
              "its role at the time (both stance in double support). Leg RMSE and correlation: "
              "the robot's hip, knee and ankle angles against the operator's mapped by the "
              "joint map (12 joints pooled). Lag: the delay at which the measured upper body "
              "best fits its references. –inf: fewer than three sole corners in contact at "
              "some tick."]
    single = [r for r in rows if r.get("single_support")]
    if single:
        lines += ["", "Single support (the SWING phase: the robot on one foot):", "",
                  "| take | mode | on one foot [s] | ZMP inside stance polygon | min ZMP margin "
                  "in it [mm] | min CoP margin [mm] | max stance tilt [°] | max stance slip "
                  "[mm] | landed | landing delay [s] |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for r in single:
            s = r["single_support"]
            delays = [x["landing_delay_s"] for x in s.get("landings", [])]
            lines.append(
                f"| {r['take']} | {r['mode']} | {s['single_support_s']:.2f} | "
                f"{_num(s.get('zmp_inside_stance_polygon_fraction'), '{:.3f}')} | "
                f"{_mm(s.get('zmp_min_margin_stance_polygon_m'))} | "
                f"{_mm(s.get('cop_min_margin_m'))} | {_num(s.get('max_stance_foot_tilt_deg'))} | "
                f"{_mm(s.get('max_stance_foot_slip_m'))} | {s.get('landed')} | "
                + ", ".join("–" if d is None else f"{d:.2f}" for d in delays) + " |")
        lines += ["", "Stance polygon: the corrector's (the stance sole shrunk by the "
                  "single-support margins). Landing delay: the robot's foot down (the "
                  "support phases leave LAND) after the operator's (the mapper's contact "
                  "mode back to double support)."]
    lines += ["", "The corrector's ZMP from one 4 ms sample to the next, against the "
              "desired CoM's steps:", "",
              "| take | mode | max ZMP jump [mm] | p99 ZMP jump [mm] | max CoM step [mm] | "
              "CoM held [%] | ZMP constraint active [%] |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        if r.get("corrector_zmp_max_jump_m") is None:
            continue
        lines.append(
            f"| {r['take']} | {r['mode']} | {_mm(r['corrector_zmp_max_jump_m'])} | "
            f"{_mm(r['corrector_zmp_p99_jump_m'])} | {_mm(r['com_desired_max_step_m'])} | "
            f"{_num(100 * r['com_desired_held_fraction'], '{:.0f}')} | "
            f"{_num(100 * (r['zmp_constraint_active_fraction'] or 0), '{:.0f}')} |")
    gap = [r for r in rows if r.get("cop_model_gap.lipm_rms_m") is not None]
    if gap:
        lines += ["", ("The CoP of the contact forces against the LIPM ZMP of the measured "
                       "CoM motion, and against it plus the angular momentum's ZMP shift "
                       "(−L̇_y, L̇_x)/(m g) (three sole corners or more in contact):"), "",
                  ("| take | mode | CoP − LIPM ZMP rms [mm] | p99 [mm] | CoP − (LIPM + "
                   "angular) rms [mm] | p99 [mm] | CoM tracking rms [mm] |"),
                  "|---|---|---|---|---|---|---|"]
        for r in gap:
            take = r["take"] + ("" if r.get("speed", 1.0) == 1.0 else f" ×{r['speed']:g}")
            lines.append(
                f"| {take} | {r['mode']} | {_mm(r['cop_model_gap.lipm_rms_m'])} | "
                f"{_mm(r['cop_model_gap.lipm_p99_m'])} | "
                f"{_mm(r['cop_model_gap.lipm_angular_rms_m'])} | "
                f"{_mm(r['cop_model_gap.lipm_angular_p99_m'])} | {_mm(r.get('com_rmse_m'))} |")
    return "\n".join(lines) + "\n"


def summary_markdown(rows: list[dict]) -> str:
    """A compact table for a README: per take, per mode, fell / ZMP inside
    / min CoP margin [mm]."""
    modes = list(dict.fromkeys(r["mode"] for r in rows))
    takes = list(dict.fromkeys(r["take"] for r in rows))
    by = {(r["take"], r["mode"]): r for r in rows}
    lines = ["| take | " + " | ".join(modes) + " |", "|---|" + "---|" * len(modes),
             ]
    for t in takes:
        cells = []
        for m in modes:
            r = by.get((t, m))
            cells.append("–" if r is None else
                         f"{'**fell**' if r['fell'] else 'up'} / "
                         f"{_num(r['zmp_inside_fraction'], '{:.3f}')} / "
                         f"{_mm(r['cop_min_margin_m'])}")
        lines.append(f"| {t} | " + " | ".join(cells) + " |")
    lines += ["", "Each cell: up or fell / fraction of the run with the ZMP inside the "
              "support polygon / least CoP margin [mm]."]
    return "\n".join(lines) + "\n"


def mode_figures(rows: list[dict], take_dir: Path) -> None:
    """Fig. 5 (the measured ZMP of each mode against the support polygon)
    and Fig. 6 (the CoM desired and stabilised of each mode) of one take."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not rows:
        return
    colours = dict(zip(MODES, ("tab:blue", "tab:orange", "tab:red", "tab:green",
                               "tab:purple", "tab:brown", "tab:gray", "tab:olive",
                               "tab:cyan")))
    fig5, ax = plt.subplots(figsize=(6.5, 5.5))
    fig6, axes6 = plt.subplots(2, 1, figsize=(10, 5.5), sharex=True)
    drew_poly = False
    for r in rows:
        path = Path(r["run_dir"]) / "signals.npz"
        if not path.is_file():
            continue
        sig = dict(np.load(path))
        b, t = sig["balance"].T, sig["balance.t"]
        keep = t <= (r["fell_at_s"] + 0.1) if r.get("fell_at_s") is not None else slice(None)
        if not drew_poly:
            poly = polygon_outline(sig)
            if poly is not None:
                ax.fill(poly[:, 0], poly[:, 1], color="0.85", label="support polygon", zorder=0)
                drew_poly = True
        c = colours.get(r["mode"], None)
        z = b[keep][:, BAL["p_WZmp_lipm"]]
        ax.plot(z[:, 0], z[:, 1], lw=0.9, color=c,
                label=r["mode"] + (" (fell)" if r.get("fell") else ""))
        t_end = r["fell_at_s"] + 0.1 if r.get("fell_at_s") is not None else np.inf
        kc, kd = sig["com_corrected.t"] <= t_end, sig["com_desired.t"] <= t_end
        fell = " (fell)" if r.get("fell") else ""
        for k, ax6 in enumerate(axes6):
            ax6.plot(sig["com_corrected.t"][kc], sig["com_corrected"][k, kc], color=c, lw=1.0,
                     label=f"{r['mode']}: stabilised{fell}")
            ax6.plot(sig["com_desired.t"][kd], sig["com_desired"][k, kd], color=c, lw=0.8,
                     ls="--", label=f"{r['mode']}: desired")
            ax6.set_ylabel(f"CoM {'xy'[k]} [m]")
    take = rows[0]["take"]
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(fontsize=7, loc="upper right")
    ax.set_title(f"{take}: ZMP of the measured CoM motion (LIPM)")
    fig5.tight_layout()
    fig5.savefig(take_dir / "fig5_zmp_modes.png", dpi=110)
    axes6[0].legend(fontsize=6, ncol=2)
    axes6[-1].set_xlabel("t [s]")
    fig6.suptitle(f"{take}: CoM desired (retargeted, dashed) and stabilised (corrector)")
    fig6.tight_layout()
    fig6.savefig(take_dir / "fig6_com_modes.png", dpi=110)
    plt.close(fig5)
    plt.close(fig6)
    first = next((r for r in rows if (Path(r["run_dir"]) / "signals.npz").is_file()), None)
    if first is not None:
        corrector_zmp_figure(dict(np.load(Path(first["run_dir"]) / "signals.npz")),
                             take_dir / "corrector_zmp.png", f"{take} ({first['mode']})")


def corrector_zmp_figure(signals: dict, out: Path, title: str = "", window_s: float = 0.4
                         ) -> None:
    """The corrector's ZMP and the desired CoM it corrects, sample by
    sample, over `window_s` around the largest ZMP jump, per axis: whether
    the ZMP's jumps follow the CoM's motion or the source's sample times."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    z, tz = signals["zmp_corrector"], signals["zmp_corrector.t"]
    cd = signals.get("com_planned", signals["com_desired"])
    tc = signals.get("com_planned.t", signals["com_desired.t"])
    if z.shape[1] < 3:
        return
    jump = np.linalg.norm(np.diff(z, axis=1), axis=0)
    jump[~np.isfinite(jump)] = 0.0
    t_mid = tz[int(np.argmax(jump)) + 1]
    fig, axes = plt.subplots(2, 1, figsize=(10, 5.5), sharex=True)
    for k, ax in enumerate(axes):
        sel = np.abs(tz - t_mid) <= window_s / 2
        ax.plot(tz[sel], z[k, sel], ".-", color="tab:blue", lw=0.6, ms=3,
                label="ZMP of the corrector")
        ax.plot(tz[sel], signals["com_corrected"][k, sel], ".-", color="tab:green", lw=0.8,
                ms=2, label="CoM stabilised")
        sel_c = np.abs(tc - t_mid) <= window_s / 2
        ax.plot(tc[sel_c], cd[k, sel_c], ".-", color="tab:red", lw=0.8, ms=2,
                label="CoM desired (held between source samples)")
        ax.set_ylabel(f"{'xy'[k]} [m]")
    axes[0].legend(fontsize=7)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(f"{title}: the corrector's ZMP per 4 ms tick around its largest jump")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


DOC_BEGIN = "<!-- compare:begin -->"
DOC_END = "<!-- compare:end -->"


def doc_markers(block: str = "") -> tuple[str, str]:
    """The markers of a generated block of a document: DOC_BEGIN / DOC_END,
    or for a named block <!-- compare:NAME:begin --> / ...:end -->."""
    if not block:
        return DOC_BEGIN, DOC_END
    return f"<!-- compare:{block}:begin -->", f"<!-- compare:{block}:end -->"


def update_doc(doc: Path, generated: str, block: str = "") -> None:
    """Replace the text between the block's markers (doc_markers) in `doc`
    by `generated` (the markers appended to a new or unmarked file)."""
    doc = Path(doc)
    begin, end = doc_markers(block)
    text = doc.read_text() if doc.is_file() else ""
    block_text = f"{begin}\n{generated.rstrip()}\n{end}"
    if begin in text and end in text:
        head, rest = text.split(begin, 1)
        tail = rest.split(end, 1)[1]
        text = head + block_text + tail
    else:
        text = (text.rstrip() + "\n\n" if text.strip() else "") + block_text + "\n"
    doc.parent.mkdir(parents=True, exist_ok=True)
    doc.write_text(text)


def command_line(args) -> str:
    """The `icub-teleop compare --input ...` command that `args` stand for
    (the options that differ from their defaults)."""
    parts = ["icub-teleop", "compare", *args.scenarios, "--input", *args.input]
    for flag, value, default in (("--modes", args.modes, None), ("--speed", args.speed, 1.0),
                                 ("--start", args.start, None), ("--end", args.end, None),
                                 ("--jobs", args.jobs, 1), ("--out", args.out, None),
                                 ("--update-doc", args.update_doc, None),
                                 ("--doc-block", args.doc_block, None)):
        if value != default:
            parts += [flag, f"{value:g}" if isinstance(value, float) else str(value)]
    for flag, on in (("--kinematic", args.kinematic), ("--resume", args.resume),
                     ("--existing-only", args.existing_only)):
        if on:
            parts.append(flag)
    return " ".join(shlex.quote(p) for p in parts)


def cli_compare(args) -> int:
    """`icub-teleop compare`: scenarios with and without the ZMP correction,
    or recordings (--input) in the comparison's modes."""
    out = Path(args.out) if args.out else default_run_dir("compare")
    if getattr(args, "input", None):
        if len(args.scenarios) > 1:
            raise UsageError("compare --input runs the recordings on one scenario "
                             f"(default replay), got {args.scenarios}")
        modes = tuple(m.strip() for m in (args.modes or ",".join(DEFAULT_MODES)).split(",")
                      if m.strip())
        command = command_line(args)
        compare_recordings(args.input, out, modes,
                           base_scenario=args.scenarios[0] if args.scenarios else "replay",
                           speed=args.speed, start_s=args.start or 0.0, end_s=args.end or 0.0,
                           kinematic=args.kinematic, jobs=args.jobs, resume=args.resume,
                           existing_only=args.existing_only, command=command,
                           progress=not args.quiet)
        md = (out / "results.md").read_text()
        if args.update_doc:
            update_doc(Path(args.update_doc), md, args.doc_block or "")
        print(md)
        print(f"results: {out / 'results.json'}, {out / 'results.md'}")
        return 0
    compare(args.scenarios or DEFAULT_SCENARIOS, out, quiet=args.quiet)
    print((out / "comparison.md").read_text())
    print(f"figures: {out / 'fig5_zmp_comparison.png'}, {out / 'fig6_com_comparison.png'}")
    return 0
