"""The command line's edge: the package's errors are one line and exit 2,
checked before the plant is built; any other exception keeps its traceback;
--version; `run --help` lists the scenarios."""

import subprocess
import sys
from importlib import metadata

import pytest

from icub_teleop.app import cli
from icub_teleop.app.scenario import scenario_names
from icub_teleop.robot import station


@pytest.fixture
def no_plant(monkeypatch):
    """Records every robot added to a plant (robot.station.AddIcub, which
    every station and the kinematic plant call) and refuses it."""
    calls = []

    def refuse(*args, **kwargs):
        calls.append(args)
        raise AssertionError("the plant was built")

    monkeypatch.setattr(station, "AddIcub", refuse)
    return calls


def _run_main(capsys, *argv):
    rc = cli.main(list(argv))
    return rc, capsys.readouterr()


def _one_error_line(err: str) -> str:
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("icub-teleop: error: "), err
    assert "Traceback" not in err
    return lines[0]


def test_a_bad_recording_is_one_line_and_exit_2_before_the_plant(tmp_path, capsys, no_plant):
    bad = tmp_path / "take.mvnx"
    bad.write_text("<mvnx><subject frameRate='60'><frames>this is not MVNX")
    rc, out = _run_main(capsys, "run", "replay", "--input", str(bad), "--out",
                        str(tmp_path / "run"), "--quiet")
    assert rc == 2
    assert str(bad) in _one_error_line(out.err)
    assert no_plant == []
    missing = tmp_path / "nowhere.bvh"
    rc, out = _run_main(capsys, "run", "replay", "--input", str(missing), "--quiet")
    assert rc == 2 and "no such file" in _one_error_line(out.err)
    assert no_plant == []


def test_a_bad_scenario_is_one_line_and_exit_2_before_the_plant(tmp_path, capsys, no_plant):
    p = tmp_path / "bad.yaml"
    p.write_text("name: bad\nmode: teleop\nduraton_s: 3\n")
    rc, out = _run_main(capsys, "run", str(p), "--quiet")
    assert rc == 2 and "bad.yaml" in _one_error_line(out.err)
    rc, out = _run_main(capsys, "run", "no_such_scenario", "--quiet")
    assert rc == 2 and "unknown scenario" in _one_error_line(out.err)
    assert no_plant == []


@pytest.mark.parametrize("flags, words", [
    (["--duration", "0"], "--duration"),
    (["--fault", "gremlins=0.5"], "unknown fault"),
    (["--fault", "reorder=0.1"], "icub-teleop stream --fault"),
    (["--input", "synthetic:moonwalk"], "unknown synthetic motion"),
    (["--input", "udp://nohost", "--duration", "1"], "udp://HOST:PORT"),
    (["--start", "3", "--end", "1"], "start_s"),
])
def test_a_bad_flag_is_one_line_and_exit_2_before_the_plant(flags, words, tmp_path, capsys,
                                                           no_plant):
    rc, out = _run_main(capsys, "run", "squat", *flags, "--out", str(tmp_path / "run"),
                        "--quiet")
    assert rc == 2
    assert words in _one_error_line(out.err)
    assert no_plant == []
    assert not (tmp_path / "run").exists()


def test_a_usage_error_of_argparse_stays_exit_2(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["run", "squat", "--duration", "soon"])
    assert e.value.code == 2
    assert "invalid float value" in capsys.readouterr().err


def test_an_internal_error_keeps_its_traceback_and_is_not_exit_2(tmp_path):
    """A bug (here an IndexError raised where the scenario is read) is not
    the user's: it propagates with its traceback, Python's exit code 1."""
    code = ("import sys\n"
            "from icub_teleop.app import cli, run\n"
            "def broken(name):\n"
            "    return [][1]\n"
            "run.load_scenario = broken\n"
            "sys.exit(cli.main(['run', 'squat', '--quiet']))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       cwd=tmp_path, timeout=300)
    assert r.returncode not in (0, 2)
    assert "Traceback" in r.stderr and "IndexError" in r.stderr
    assert "icub-teleop: error" not in r.stderr


def test_debug_env_reraises_the_packages_errors(monkeypatch):
    from icub_teleop.errors import ScenarioError

    monkeypatch.setenv("ICUB_TELEOP_DEBUG", "1")
    with pytest.raises(ScenarioError, match="unknown scenario"):
        cli.main(["run", "no_such_scenario"])


def test_version_comes_from_the_installed_metadata(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["--version"])
    assert e.value.code == 0
    assert capsys.readouterr().out.strip() == f"icub-teleop {metadata.version('icub_teleop')}"


def test_run_help_lists_every_scenario_with_its_description(capsys):
    with pytest.raises(SystemExit):
        cli.main(["run", "--help"])
    out = capsys.readouterr().out
    names = scenario_names()
    assert names and "squat" in names
    rows = dict(cli.scenario_descriptions())
    assert sorted(rows) == names
    for name in names:
        assert rows[name], f"{name} has no description"
        assert any(line.split()[:1] == [name] and rows[name] in line
                   for line in out.splitlines()), name
