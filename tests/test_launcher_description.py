"""Launch descriptions: arguments, substitution, conditions, parameter files and overrides.
Nothing is started here."""
import json
import re
import textwrap

import pytest

from ros_fixtures.graph import FIXTURES
from sil_tools.launcher import (LOCALHOST_PROFILE, RECORDER_MODULE, LaunchError, LauncherConfig,
                                 default_domain_id, load_description, main, render_param)

DEMO = FIXTURES / "demo_launch.yaml"


def write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


def node(desc, name):
    return {n.name: n for n in desc.nodes}[name]


def test_demo_description_argv_with_typed_args_and_overrides():
    desc = load_description(DEMO, {"text": "0", "rate": "20"}, {"talker": {"width": "40"}})
    argv = node(desc, "talker").argv()
    i = argv.index("--ros-args")
    assert argv[:i][-1].endswith("talker.py")
    assert argv[i:i + 3] == ["--ros-args", "-r", "__node:=talker"]
    assert argv[argv.index("--params-file") + 1] == str(FIXTURES / "talker.yaml")
    # rate is a float argument: "20" becomes 20.0; text "0" must stay a string for rcl's YAML.
    assert "rate_hz:=20.0" in argv and "text:='0'" in argv and "width:=40" in argv
    assert desc.arg("rate") == 20.0 and desc.arg("task") == "ABCDEF"


def test_cli_override_takes_the_type_the_yaml_file_gives():
    desc = load_description(DEMO, None, {"talker": {"rate_hz": "20", "text": "5"}})
    ovr = dict(node(desc, "talker").overrides)
    assert ovr["rate_hz"] == 20.0 and isinstance(ovr["rate_hz"], float)
    assert ovr["text"] == "5"


@pytest.mark.parametrize("args,povr,match", [
    ({"nope": "1"}, None, r"unknown launch argument 'nope'; known: .*rate"),
    ({"rate": "fast"}, None, r"launch argument rate: expected float, got 'fast'"),
    ({"driver": "ur5"}, None, r"driver must be one of \('sim', 'external'\)"),
    ({"task": "XYZ"}, None, r"launch argument task: unknown task 'XYZ'"),
    ({"rtf": "0"}, None, r"rtf must be > 0"),
    ({"scenario": "/no/such.yaml"}, None, r"scenario: file '/no/such.yaml' does not exist"),
    (None, {"ghost": {"x": "1"}}, r"overrides for nodes not in the launch: \['ghost'\]"),
])
def test_bad_arguments_are_rejected_clearly(args, povr, match):
    with pytest.raises(LaunchError, match=match):
        load_description(DEMO, args, povr)


def test_conditions_env_record_and_global_parameters(tmp_path, monkeypatch):
    monkeypatch.setenv("SIL_TEST_GREETING", "hi")
    p = write(tmp_path, "g.yaml", f"""
        arguments: {{extra: false}}
        global_parameters: {{use_sim_time: true}}
        nodes:
          - name: bridge
            script: {FIXTURES / 'talker.py'}
            if: "$(arg driver) == sim"
          - name: extra
            module: some.module
            if: $(arg extra)
          - name: talk
            executable: "echo $(env SIL_TEST_GREETING) $(env SIL_TEST_UNSET fallback)"
            overrides: {{seed: "$(arg seed)", label: "run-$(arg seed)"}}
        """)
    desc = load_description(p, {"driver": "external", "seed": "7", "record": "true"})
    names = [n.name for n in desc.nodes]
    assert names == ["recorder", "talk"]  # recorder first: started first, stopped last
    rec = node(desc, "recorder")
    assert rec.command[1:] == ("-m", RECORDER_MODULE)
    assert dict(rec.overrides)["output"] == f"{desc.arg('run_dir')}/run.mcap"
    assert json.loads(dict(rec.overrides)["run_info"])["seed"] == 7
    talk = node(desc, "talk")
    assert talk.command == ("echo", "hi", "fallback")
    assert dict(talk.overrides) == {"use_sim_time": True, "seed": 7, "label": "run-7"}
    desc = load_description(p, {"extra": "yes"})
    assert [n.name for n in desc.nodes] == ["bridge", "extra", "talk"]


@pytest.mark.parametrize("params_text,match", [
    (None, r"parameter file for node a: .*missing.yaml does not exist"),
    ("other:\n  ros__parameters: {x: 1}\n", r"has no 'a:' or '/\*\*:' section"),
    ("a:\n  x: 1\n", r"section 'a' needs a 'ros__parameters:' mapping"),
    ("a: [unclosed\n", r"is not valid YAML"),
])
def test_bad_parameter_files(tmp_path, params_text, match):
    if params_text is not None:
        write(tmp_path, "missing.yaml", params_text)
    p = write(tmp_path, "l.yaml", """
        nodes:
          - {name: a, module: m, parameters: [missing.yaml]}
        """)
    with pytest.raises(LaunchError, match=match):
        load_description(p)


@pytest.mark.parametrize("text,match", [
    ("nodes: {a: 1}\n", "needs a 'nodes:' list"),
    ("nodes:\n  - {name: a}\n", "exactly one of module / script / executable"),
    ("nodes:\n  - {name: a, module: m, respwan: true}\n", r"unknown keys \['respwan'\]"),
    ("nodes:\n  - {name: 'bad name', module: m}\n", "not a valid ROS node name"),
    ("nodes:\n  - {name: a, module: m}\n  - {name: a, module: n}\n", "duplicate node names"),
    ("nodes:\n  - {name: a, module: m, respawn_delay: -1}\n", "respawn_delay must be >= 0"),
    ("nodes:\n  - {name: a, module: m, if: maybe}\n", "neither true/false"),
])
def test_bad_descriptions(tmp_path, text, match):
    with pytest.raises(LaunchError, match=match):
        load_description(write(tmp_path, "l.yaml", text))


def test_render_param_keeps_rcl_types():
    assert render_param(2.0) == "2.0" and render_param(1e-5) == "1e-05"
    assert render_param(True) == "true" and render_param(3) == "3"
    assert render_param("abc") == "abc" and render_param("1.5") == "'1.5'"
    assert render_param([1.0, 2.0]) == "[1.0, 2.0]"


def test_domain_id_defaults_and_validation(monkeypatch):
    monkeypatch.setenv("ROS_DOMAIN_ID", "33")
    assert default_domain_id() == 33 and LauncherConfig().domain_id == 33
    monkeypatch.delenv("ROS_DOMAIN_ID")
    assert 102 <= default_domain_id() <= 201
    with pytest.raises(LaunchError, match="domain id must be in 0..232, got 300"):
        LauncherConfig(domain_id=300)
    with pytest.raises(LaunchError, match="discovery_range must be"):
        LauncherConfig(discovery_range="WAN")


def test_main_reports_errors_and_dry_run(capsys, monkeypatch):
    for var in ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE",
                "ROS_STATIC_PEERS", "ROS_DISCOVERY_SERVER", "RMW_IMPLEMENTATION"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    assert main([str(DEMO), "--dry-run", "bogus:=1"]) == 2
    assert "unknown launch argument 'bogus'" in capsys.readouterr().err
    assert main([str(DEMO), "--dry-run", "-p", "rate_hz:=1.0"]) == 2
    assert "must name its node" in capsys.readouterr().err
    assert main([str(DEMO), "--dry-run", "--domain-id", "12", "--record", "--run-dir", "/tmp/r",
                 "-p", "talker.rate_hz:=5"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert [ln.split()[0] for ln in out] == ["[recorder]", "[talker]", "[listener]"]
    # LOCALHOST: the loopback-only profile, with the rmw told to leave its transports alone.
    assert all(f"ROS_DOMAIN_ID=12 ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT "
               f"FASTRTPS_DEFAULT_PROFILES_FILE={LOCALHOST_PROFILE} " in ln for ln in out)
    assert "output:=/tmp/r/run.mcap" in out[0] and "rate_hz:=5.0" in out[1]
    assert main([str(DEMO), "--dry-run", "--discovery-range", "SUBNET"]) == 0
    out = capsys.readouterr().out
    assert all(ln.split()[2] == "ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET" and "PROFILES" not in ln
               for ln in out.splitlines())


@pytest.mark.parametrize("content, match", [
    (bytes(range(128, 256)) * 8, r"l\.yaml is not UTF-8 text \(byte 0"),
    (b"nodes:\n  - {name: a, module: m\n", r"l\.yaml is not valid YAML: .* at line 3, column 1$"),
    (b"arguments: [a, b]\nnodes: []\n", r"l\.yaml: 'arguments' must be a mapping"),
    (b"global_parameters: 5\nnodes: []\n", r"l\.yaml: 'global_parameters' must be a mapping"),
    (b"nodes:\n  - {name: a, module: m, env: [X]}\n", r"l\.yaml: node a: 'env' must be a mapping"),
    (b"nodes:\n  - {name: a, module: m, args: 5}\n", r"node a: 'args' must be a list, got 5"),
    (b"nodes:\n  - {name: a, module: m, parameters: p.yaml}\n", r"node a: 'parameters' must be"),
    (b"nodes:\n  - {name: a, module: m, overrides: [x]}\n", r"node a: 'overrides' must be"),
    (b"nodes:\n  - {name: a, executable: 5}\n", r"node a: 'executable' must be a command line"),
])
def test_bad_launch_files_give_one_line_naming_file_and_field(tmp_path, capsys, content, match):
    path = tmp_path / "l.yaml"
    path.write_bytes(content)
    assert main([str(path), "--dry-run"]) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and err.startswith("[launcher] error: "), err
    assert re.search(match, err.strip()), err


def test_a_parameter_file_of_random_bytes_is_named(tmp_path):
    (tmp_path / "p.yaml").write_bytes(bytes(range(255, 127, -1)))
    desc = write(tmp_path, "l.yaml", "nodes:\n  - {name: a, module: m, parameters: [p.yaml]}\n")
    with pytest.raises(LaunchError, match=r"parameter file for node a: .*p\.yaml is not UTF-8"):
        load_description(desc)


def test_recording_into_a_run_dir_that_holds_one_is_refused(tmp_path):
    (tmp_path / "run.mcap").write_bytes(b"earlier run")
    with pytest.raises(LaunchError, match="already holds a recording"):
        load_description(DEMO, {"record": "true", "run_dir": str(tmp_path)})
    # Without --record nothing there would be written; an empty run dir is fine either way.
    assert load_description(DEMO, {"run_dir": str(tmp_path)}).arg("run_dir") == str(tmp_path)
    (tmp_path / "new").mkdir()
    assert load_description(DEMO, {"record": "true", "run_dir": str(tmp_path / "new")}).nodes
    assert (tmp_path / "run.mcap").read_bytes() == b"earlier run"
