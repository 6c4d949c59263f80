"""Every scenario in diagrams/ loads and runs; bad scenarios give clear errors."""

import subprocess
import sys

import pytest

from icub_teleop.app.run import run_scenario
from icub_teleop.app.scenario import load_scenario, scenario_names
from icub_teleop.errors import ScenarioError


@pytest.mark.parametrize("name", scenario_names())
def test_every_scenario_loads_and_runs_briefly(name, tmp_path):
    sc = load_scenario(name)
    if sc.requires_input:  # `replay`: give it the synthetic operator
        sc.motion.source = "synthetic:n_pose"
        sc.requires_input = False
    if sc.motion.is_live:  # `live`: an ephemeral port (nothing streams)
        sc.motion.source = "udp://127.0.0.1:0"
    sc.duration_s = 0.1
    sc.log.replay_html = False
    sc.log.plots = False
    s = run_scenario(sc, tmp_path, progress=False)
    assert s["completed"], s.get("reason")
    assert s["simulated_s"] == pytest.approx(0.1)


def test_unknown_scenario_is_an_error_listing_the_known_ones():
    with pytest.raises(ScenarioError, match="stand"):
        load_scenario("no_such_scenario")


def test_bad_key_in_yaml_is_an_error(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("name: bad\nmode: stand\nduraton_s: 3\n")
    with pytest.raises(ScenarioError, match="bad.yaml"):
        load_scenario(str(p))


def test_bad_value_is_an_error(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("name: bad\nmode: dance\n")
    with pytest.raises(ScenarioError, match="mode"):
        load_scenario(str(p))


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "icub_teleop.app.cli", *args],
                          capture_output=True, text=True)


def test_cli_errors_are_one_line_without_traceback(tmp_path):
    r = _cli("run", "no_such_scenario")
    assert r.returncode == 2
    assert "Traceback" not in r.stderr and "unknown scenario" in r.stderr
    p = tmp_path / "bad.yaml"
    p.write_text("name: [unclosed\n")
    r = _cli("run", str(p))
    assert r.returncode == 2 and "Traceback" not in r.stderr and "bad.yaml" in r.stderr


def test_cli_run_writes_the_run_folder(tmp_path):
    out = tmp_path / "run"
    r = _cli("run", "stand", "--duration", "0.2", "--out", str(out), "--quiet")
    assert r.returncode == 0, r.stderr
    for f in ("scenario.yaml", "summary.json", "signals.npz", "replay.html"):
        assert (out / f).is_file(), f
    assert "fell: False" in r.stdout


def test_diagram_command_renders_the_teleop_diagram(tmp_path):
    import shutil

    if shutil.which("dot") is None:
        pytest.skip("Graphviz `dot` not installed (.ci/run installs it)")
    out = tmp_path / "teleop.svg"
    r = _cli("diagram", "--out", str(out))
    assert r.returncode == 0, r.stderr
    svg = out.read_text()
    for name in ("mvn_source", "retargeting_mapper", "zmp_corrector", "diff_ik_controller",
                 "plant", "balance_monitor"):
        assert name in svg, name
