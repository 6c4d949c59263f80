"""`icub-teleop compare --input REC ...`: recordings in the ablation's modes
(typed scenario overrides), results.json / results.md / figures, and the
generated block of a markdown document."""

import json

from pydrake.common.yaml import yaml_load_typed

from icub_teleop.app.cli import main, make_parser
from icub_teleop.app.compare import (
    DEFAULT_MODES,
    DOC_BEGIN,
    DOC_END,
    MODES,
    PAPER_SINGLE_SUPPORT_STACKS,
    ROW_KEYS,
    CompareJob,
    command_line,
    compare_recordings,
    job_scenario,
    take_name,
    update_doc,
)
from icub_teleop.app.scenario import Scenario, load_scenario
from icub_teleop.control.controller import PAPER_STACK, load_controller_config


def _job(shared_data, mode, **kw):
    src = str(shared_data / "yarp" / "N-squat")
    return CompareJob(take_name(src), src, mode, "unused", **kw)


def test_the_four_modes_are_the_ablation(shared_data):
    assert DEFAULT_MODES == ("correction", "no_correction", "raw", "paper_stack")
    shipped = load_scenario("replay")
    sc = {m: job_scenario(_job(shared_data, m)) for m in DEFAULT_MODES}
    for s in sc.values():
        assert s.motion.source.endswith("N-squat") and not s.requires_input
        assert s.log.replay_html is False
    assert sc["correction"].zmp.enabled and sc["correction"].retargeting.com.clamp
    assert sc["correction"].controller.stack == shipped.controller.stack
    assert not sc["no_correction"].zmp.enabled and sc["no_correction"].retargeting.com.clamp
    assert not sc["raw"].zmp.enabled and not sc["raw"].retargeting.com.clamp
    assert sc["raw"].controller.stack == shipped.controller.stack
    p = sc["paper_stack"]
    assert p.zmp.enabled and p.retargeting.com.clamp
    assert p.controller.stack == PAPER_STACK
    assert p.controller.single_support_stacks == PAPER_SINGLE_SUPPORT_STACKS
    assert p.controller.stack != load_controller_config().stack  # the shipped one differs
    # overrides never leak into the scenario they were applied to
    base = load_scenario("replay")
    MODES["raw"].apply(base)
    assert base.zmp.enabled and base.retargeting.com.clamp
    # windows and the time-warp
    j = job_scenario(_job(shared_data, "raw", speed=2.0, start_s=1.0, end_s=3.0))
    assert j.motion.variant == "speed=2" and (j.motion.start_s, j.motion.end_s) == (1.0, 3.0)


def test_compare_recordings_writes_rows_tables_and_figures(shared_data, tmp_path):
    src = str(shared_data / "yarp" / "N-squat")
    rows = compare_recordings([src], tmp_path, ("correction", "raw"), start_s=0.0, end_s=0.6,
                              kinematic=True, command="icub-teleop compare (test)",
                              progress=False)
    assert [(r["take"], r["mode"]) for r in rows] == [("N-squat", "correction"),
                                                     ("N-squat", "raw")]
    on_disk = json.loads((tmp_path / "results.json").read_text())
    assert on_disk == json.loads(json.dumps(rows))
    for r in rows:
        assert set(ROW_KEYS) <= set(r)
        assert r["completed"] and r["fell"] is False
        assert r["leg_joint_rmse_deg"] is not None
        sc = yaml_load_typed(schema=Scenario,
                             filename=str(tmp_path / "N-squat" / r["mode"] / "scenario.yaml"))
        assert sc.zmp.enabled == (r["mode"] == "correction")
        assert sc.retargeting.com.clamp == (r["mode"] == "correction")
    md = (tmp_path / "results.md").read_text()
    assert "icub-teleop compare (test)" in md
    assert "| N-squat | correction |" in md and "| N-squat | raw |" in md
    for f in ("fig5_zmp_modes.png", "fig6_com_modes.png"):
        assert (tmp_path / "N-squat" / f).stat().st_size > 10_000
    # resume: the same scenario's folder is reused, not run again
    stamp = (tmp_path / "N-squat" / "raw" / "summary.json").stat().st_mtime_ns
    again = compare_recordings([src], tmp_path, ("raw",), start_s=0.0, end_s=0.6,
                               kinematic=True, resume=True, progress=False)
    assert (tmp_path / "N-squat" / "raw" / "summary.json").stat().st_mtime_ns == stamp
    assert again[0]["zmp_min_margin_m"] == rows[1]["zmp_min_margin_m"]
    # existing only: the finished folders reported, nothing run
    seen = compare_recordings([src], tmp_path, ("raw", "paper_stack"), start_s=0.0,
                              end_s=0.6, kinematic=True, existing_only=True, progress=False)
    assert [r["mode"] for r in seen] == ["raw"]
    assert not (tmp_path / "N-squat" / "paper_stack").exists()


def test_bad_modes_and_inputs_fail_before_any_run(shared_data, tmp_path, capsys):
    src = str(shared_data / "yarp" / "N-squat")
    assert main(["compare", "--input", src, "--modes", "correction,upside_down",
                 "--out", str(tmp_path / "a")]) == 2
    assert "upside_down" in capsys.readouterr().err
    assert main(["compare", "--input", str(tmp_path / "missing.mvnx"),
                 "--out", str(tmp_path / "b")]) == 2
    assert main(["compare", "--input", src, "--speed", "0", "--out", str(tmp_path / "c")]) == 2
    assert not (tmp_path / "a" / "N-squat").exists()
    # the scenario form still parses
    args = make_parser().parse_args(["compare", "squat", "hip_roll", "--out", "x"])
    assert args.scenarios == ["squat", "hip_roll"] and args.input is None


def test_command_line_names_the_options_given():
    args = make_parser().parse_args(["compare", "--input", "a", "b c", "--speed", "2",
                                     "--jobs", "3", "--out", "o", "--resume"])
    assert command_line(args) == ("icub-teleop compare --input a 'b c' --speed 2 --jobs 3 "
                                  "--out o --resume")


def test_update_doc_replaces_only_the_generated_block(tmp_path):
    doc = tmp_path / "results.md"
    update_doc(doc, "table one")
    assert doc.read_text() == f"{DOC_BEGIN}\ntable one\n{DOC_END}\n"
    doc.write_text(f"# Results\n\nintro\n\n{DOC_BEGIN}\nold\n{DOC_END}\n\n## Analysis\nkept\n")
    update_doc(doc, "table two\n")
    text = doc.read_text()
    assert text == f"# Results\n\nintro\n\n{DOC_BEGIN}\ntable two\n{DOC_END}\n\n## Analysis\nkept\n"
    assert "old" not in text
    # a named block beside it
    update_doc(doc, "fast runs", block="speed")
    update_doc(doc, "fast runs again", block="speed")
    text = doc.read_text()
    assert text.count("<!-- compare:speed:begin -->") == 1
    assert "fast runs again\n<!-- compare:speed:end -->" in text and "table two" in text
