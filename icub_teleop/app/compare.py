"""The paper's with/without comparison: each scenario run twice, with the
ZMP correction and without it (the corrector passing the retargeted CoM
through), side by side.

    icub-teleop compare [squat hip_roll grasp fall_back] --out DIR

writes DIR/<scenario>-{zmp,nozmp}/ (full run folders), DIR/comparison.md (a
markdown table), DIR/fig5_zmp_comparison.png (the ZMP of the measured CoM
motion with and without correction against the support polygon, as the
paper's Fig. 5) and DIR/fig6_com_comparison.png (CoM desired vs stabilised,
Fig. 6).
"""

import json
from pathlib import Path

import numpy as np

from ..balance.monitor import SLICES as BAL
from .plots import polygon_outline
from .run import run_scenario
from .run_folder import default_run_dir
from .scenario import load_scenario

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
    out_dir.mkdir(parents=True, exist_ok=True)
    results = {n: run_pair(n, out_dir, quiet) for n in names}
    md = table(results)
    (out_dir / "comparison.md").write_text(md + "\n")
    figures(results, out_dir)
    (out_dir / "comparison.json").write_text(json.dumps(
        {n: {tag: {k: r[0].get(k) for k, _, _ in ROWS} for tag, r in v.items()}
         for n, v in results.items()}, indent=1, default=float))
    return results


def cli_compare(args) -> int:
    """`icub-teleop compare`: the scenarios with and without the ZMP correction."""
    out = Path(args.out) if args.out else default_run_dir("compare")
    compare(args.scenarios or DEFAULT_SCENARIOS, out, quiet=args.quiet)
    print((out / "comparison.md").read_text())
    print(f"figures: {out / 'fig5_zmp_comparison.png'}, {out / 'fig6_com_comparison.png'}")
    return 0
