"""The ros2launch stand-in: start a graph of nodes, one process each, from a YAML description.

    python -m sil_tools.launcher DESCRIPTION.yaml [--task ABC] [--seed 3] [--record]
        [-p talker.rate_hz:=20.0] [name:=value ...] [--domain-id 42]

See docs/launcher.md for the description format. ROS-free: nodes are separate processes and only
their environment and ``--ros-args`` command line come from here, so this module never imports
rclpy. Each node runs in its own process group (its own session), so a signal reaches the node and
anything it started, and the terminal's Ctrl-C reaches only the launcher, which then shuts the
nodes down in order: SIGINT to all, wait, SIGTERM, wait, SIGKILL.
"""
from __future__ import annotations

import argparse
import ctypes
import json
import os
import re
import shlex
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from sil_common.contract import task_spec

#: Launch arguments the launcher always knows (the description may change the defaults).
#: run_dir's default is filled in at load time (runs/<UTC time>).
STANDARD_ARGS = {"task": "ABCDEF", "scenario": "", "seed": 0, "rtf": 1.0, "record": False,
                 "driver": "sim", "run_dir": ""}
DRIVERS = ("sim", "external")
RECORDER_MODULE = "sil_tools.recorder_node"
_SUBST = re.compile(r"\$\((arg|env)\s+([A-Za-z_][A-Za-z0-9_]*)(?:\s+([^)]*))?\)")
_TRUE, _FALSE = ("true", "1", "yes", "on"), ("false", "0", "no", "off", "")
#: A node's exit code for a bad configuration or file (sil_common.node_utils.run_node): starting
#: it again would load the same file and fail the same way, so it is never respawned.
EXIT_CONFIG = 2
#: The prefix of the launcher's lines that name why a run failed (launch_errors() finds them).
ERROR_PREFIX = "[launcher] error: "   # the launcher's own tag, then "error: "


class LaunchError(ValueError):
    """A bad launch description or launch argument; the launcher starts nothing."""


def default_domain_id() -> int:
    """$ROS_DOMAIN_ID if set, else a per-user id in 102..201 (tests use 1..101), so two users of
    one machine and the test suite do not see each other's graphs. The topic tool uses the same
    default, so it finds a graph launched from another shell."""
    env = os.environ.get("ROS_DOMAIN_ID", "").strip()
    if env:
        return parse_domain_id(env)
    return 102 + os.getuid() % 100


#: Keeps every DDS socket of a LOCALHOST graph on 127.0.0.1 (the file says why it is needed).
LOCALHOST_PROFILE = Path(__file__).with_name("fastdds_localhost.xml")
#: What a user sets to choose the DDS setup; the profile then stays out of the way.
_USER_DDS_VARS = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE",
                  "ROS_STATIC_PEERS", "ROS_DISCOVERY_SERVER")


def discovery_env(discovery_range: str, environ=None) -> dict:
    """The environment that puts a process on ``discovery_range``. rmw_fastrtps's own LOCALHOST
    setup still binds sockets on 0.0.0.0 and the external interfaces, so with Fast DDS the
    loopback profile replaces it (SYSTEM_DEFAULT makes the rmw leave the profile's transports
    alone). Not when the user chose a profile, static peers (LOCALHOST plus peers) or a
    discovery server: the profile would silently override them."""
    environ = os.environ if environ is None else environ
    rmw = environ.get("RMW_IMPLEMENTATION", "").strip() or "rmw_fastrtps_cpp"
    if (discovery_range == "LOCALHOST" and rmw.startswith("rmw_fastrtps")
            and not any(environ.get(v, "").strip() for v in _USER_DDS_VARS)):
        return {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SYSTEM_DEFAULT",
                "FASTRTPS_DEFAULT_PROFILES_FILE": str(LOCALHOST_PROFILE)}
    return {"ROS_AUTOMATIC_DISCOVERY_RANGE": discovery_range}


def parse_domain_id(value) -> int:
    try:
        d = int(value)
    except (TypeError, ValueError):
        raise LaunchError(f"domain id must be an integer 0..232, got {value!r}") from None
    if not 0 <= d <= 232:  # Fast DDS port arithmetic allows 0..232
        raise LaunchError(f"domain id must be in 0..232, got {d}")
    return d


# ---------------------------------------------------------------------------------------------
# Values: typed launch arguments, rendering for `-p name:=value`
# ---------------------------------------------------------------------------------------------

def coerce(value, like, what: str):
    """Convert ``value`` (usually a command-line string) to the type of ``like``."""
    if isinstance(like, bool):
        if isinstance(value, bool):
            return value
        s = str(value).strip().lower()
        if s in _TRUE or s in _FALSE:
            return s in _TRUE
        raise LaunchError(f"{what}: expected true/false, got {value!r}")
    if isinstance(like, (int, float)):
        try:
            v = float(value) if isinstance(like, float) else int(str(value).strip())
        except ValueError:
            raise LaunchError(f"{what}: expected {type(like).__name__}, got {value!r}") from None
        return v
    return value if isinstance(like, (list, tuple)) else str(value)


def render_param(value) -> str:
    """A value as rcl parses it after ``-p name:=`` (YAML): floats keep their point so strictly
    typed double parameters accept them, strings that look like numbers stay strings."""
    if isinstance(value, float):
        return repr(value) if ("." in repr(value) or "e" in repr(value) or "n" in repr(value)) \
            else repr(value) + ".0"
    text = yaml.safe_dump(value, default_flow_style=True, width=1 << 20).strip()
    return text[:-4].strip() if text.endswith("\n...") else text


def parse_cli_value(text: str, like=None):
    """A `-p` value from the command line, made to fit the type the parameter has in the node's
    YAML / description (so `-p rate:=2` works for a float parameter)."""
    try:
        v = yaml.safe_load(text)
    except yaml.YAMLError:
        v = text
    if like is None:
        return v
    if isinstance(like, float) and isinstance(v, int) and not isinstance(v, bool):
        return float(v)
    if isinstance(like, str) and not isinstance(v, str):
        return text
    return v


# ---------------------------------------------------------------------------------------------
# Description
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class NodeSpec:
    name: str
    command: tuple[str, ...]            # argv before --ros-args
    param_files: tuple[str, ...] = ()
    overrides: tuple[tuple[str, object], ...] = ()
    respawn: bool = False
    respawn_delay: float = 1.0
    respawn_max: int = 0                # 0: no limit
    required: bool = True               # gone for good: the whole graph shuts down
    env: tuple[tuple[str, str], ...] = ()
    file_params: tuple[tuple[str, object], ...] = ()   # what the YAML files set (for typing)

    def __post_init__(self):
        if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", self.name):
            raise LaunchError(f"node name {self.name!r} is not a valid ROS node name")
        if self.respawn_delay < 0:
            raise LaunchError(f"node {self.name}: respawn_delay must be >= 0, got "
                              f"{self.respawn_delay}")
        if self.respawn_max < 0:
            raise LaunchError(f"node {self.name}: respawn_max must be >= 0, got {self.respawn_max}")

    def argv(self) -> list[str]:
        out = list(self.command) + ["--ros-args", "-r", f"__node:={self.name}"]
        for f in self.param_files:
            out += ["--params-file", f]
        for k, v in self.overrides:
            out += ["-p", f"{k}:={render_param(v)}"]
        return out


@dataclass(frozen=True)
class LaunchDescription:
    path: str
    arguments: tuple[tuple[str, object], ...]
    nodes: tuple[NodeSpec, ...]

    def arg(self, name: str):
        return dict(self.arguments)[name]


def _substitute(value, args: dict, where: str):
    """Replace $(arg x) / $(env X [default]) in strings; a string that is exactly one $(arg x)
    takes the argument's typed value."""
    if isinstance(value, list):
        return [_substitute(v, args, where) for v in value]
    if isinstance(value, dict):
        return {k: _substitute(v, args, where) for k, v in value.items()}
    if not isinstance(value, str):
        return value

    def lookup(m):
        kind, name, default = m.group(1), m.group(2), m.group(3)
        if kind == "arg":
            if name not in args:
                raise LaunchError(f"{where}: unknown launch argument $(arg {name}); known: "
                                  f"{', '.join(sorted(args))}")
            return args[name]
        if name in os.environ:
            return os.environ[name]
        if default is None:
            raise LaunchError(f"{where}: environment variable {name} is not set and "
                              f"$(env {name}) has no default")
        return default.strip()

    def as_text(mm):
        v = lookup(mm)
        return v if isinstance(v, str) else render_param(v)

    m = _SUBST.fullmatch(value.strip())
    if m and m.group(1) == "arg":
        return lookup(m)
    return _SUBST.sub(as_text, value)


def _condition(text, where: str) -> bool:
    """`if:` values: a boolean, or "a == b" / "a != b" after substitution."""
    if isinstance(text, bool):
        return text
    s = str(text).strip()
    for op in ("==", "!="):
        if op in s:
            a, b = (x.strip().strip("'\"") for x in s.split(op, 1))
            return (a == b) if op == "==" else (a != b)
    if s.lower() in _TRUE or s.lower() in _FALSE:
        return s.lower() in _TRUE
    raise LaunchError(f"{where}: condition {text!r} is neither true/false nor 'a == b' / 'a != b'")


def _read_yaml(path: Path, what: str):
    """A YAML file's data; every way a file can be unreadable is one LaunchError line."""
    try:
        text = Path(path).read_bytes().decode("utf-8")
        return yaml.safe_load(text)
    except FileNotFoundError:
        raise LaunchError(f"{what} {path} does not exist") from None
    except OSError as e:
        raise LaunchError(f"{what} {path} cannot be read: {e.strerror or e}") from None
    except UnicodeDecodeError as e:
        raise LaunchError(f"{what} {path} is not UTF-8 text (byte {e.start}: {e.reason}); "
                          f"is it the right file?") from None
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(e, "problem", None) or str(e).splitlines()[0]
        raise LaunchError(f"{what} {path} is not valid YAML: {problem}{where}") from None


def _expect(value, kind, where: str, field_name: str, default):
    """``value`` (``default`` when absent / null) if it is a ``kind``, else a LaunchError."""
    if value is None:
        return default
    if not isinstance(value, kind):
        names = {dict: "a mapping", list: "a list", str: "a string"}
        raise LaunchError(f"{where}: '{field_name}' must be {names.get(kind, kind.__name__)}, "
                          f"got {value!r}")
    return value


def _params_in_file(path: Path, node: str) -> dict:
    """The parameters a `<node>: ros__parameters:` file sets for ``node`` (checks the layout)."""
    data = _read_yaml(path, f"parameter file for node {node}:")
    if not isinstance(data, dict):
        raise LaunchError(f"parameter file {path} must map node names to 'ros__parameters'")
    found = {}
    for key in ("/**", node, "/" + node):
        sect = data.get(key)
        if sect is None:
            continue
        if not isinstance(sect, dict) or not isinstance(sect.get("ros__parameters"), dict):
            raise LaunchError(f"parameter file {path}: section {key!r} needs a "
                              f"'ros__parameters:' mapping")
        found.update(_flatten(sect["ros__parameters"]))
    if not found:
        raise LaunchError(f"parameter file {path} has no '{node}:' or '/**:' section, so it "
                          f"would set nothing for node {node}; sections: {list(data)}")
    return found


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[prefix + str(k)] = v
    return out


def _launch_args(data: dict, path: Path, launch_args: dict | None) -> dict:
    """The launch arguments: the standard ones and the description's, with the command line's
    values coerced to each default's type, and checked."""
    defaults = dict(STANDARD_ARGS)
    defaults["run_dir"] = "runs/" + time.strftime("%Y%m%d-%H%M%S", time.gmtime())
    defaults.update(_expect(data.get("arguments"), dict, path.name, "arguments", {}))
    args = dict(defaults)
    for k, v in (launch_args or {}).items():
        if k not in defaults:
            raise LaunchError(f"unknown launch argument {k!r}; known: "
                              f"{', '.join(sorted(defaults))}")
        args[k] = coerce(v, defaults[k], f"launch argument {k}")
    if args["driver"] not in DRIVERS:
        raise LaunchError(f"launch argument driver must be one of {DRIVERS}, got "
                          f"{args['driver']!r}")
    if args["task"]:
        try:
            task_spec(args["task"])
        except ValueError as e:
            raise LaunchError(f"launch argument task: {e}") from None
    if float(args["rtf"]) <= 0:
        raise LaunchError(f"launch argument rtf must be > 0, got {args['rtf']}")
    if args["scenario"] and not Path(args["scenario"]).is_file():
        raise LaunchError(f"launch argument scenario: file {args['scenario']!r} does not exist")
    if args["record"] and (Path(str(args["run_dir"])) / "run.mcap").exists():
        # The recorder would overwrite it without a word.
        raise LaunchError(f"launch argument run_dir: {args['run_dir']} already holds a recording "
                          f"(run.mcap); choose another --run-dir or remove it")
    return args


def _node_command(raw: dict, where: str, base: Path, python: str) -> list[str]:
    """The command line that starts one node: its module, script or executable, then its args."""
    kinds = [k for k in ("module", "script", "executable") if k in raw]
    if len(kinds) != 1:
        raise LaunchError(f"{where}: give exactly one of module / script / executable")
    if "module" in raw:
        cmd = [python, "-m", str(raw["module"])]
    elif "script" in raw:
        script = (base / str(raw["script"])).resolve()
        if not script.is_file():
            raise LaunchError(f"{where}: script {script} does not exist")
        cmd = [python, str(script)]
    else:
        exe = raw["executable"]
        if not isinstance(exe, (str, list)) or not exe:
            raise LaunchError(f"{where}: 'executable' must be a command line or a list, got "
                              f"{exe!r}")
        cmd = shlex.split(exe) if isinstance(exe, str) else [str(x) for x in exe]
    return cmd + [str(a) for a in _expect(raw.get("args"), list, where, "args", [])]


def _node_spec(raw: dict, name: str, where: str, base: Path, python: str, global_params: dict,
               cli_overrides: dict) -> NodeSpec:
    """One node, substituted and checked: its command, parameter files and overrides (the
    description's, then the command line's, parsed to the type of the value they replace)."""
    cmd = _node_command(raw, where, base, python)
    files = [str((base / str(f)).resolve())
             for f in _expect(raw.get("parameters"), list, where, "parameters", [])]
    file_params = {}
    for f in files:
        file_params.update(_params_in_file(Path(f), name))
    ovr = {**global_params, **_expect(raw.get("overrides"), dict, where, "overrides", {})}
    known = {**file_params, **ovr}
    for k, text in cli_overrides.items():
        ovr[k] = parse_cli_value(text, known.get(k))
    return NodeSpec(
        name=name, command=tuple(cmd), param_files=tuple(files),
        overrides=tuple(ovr.items()), respawn=coerce(raw.get("respawn", False), True,
                                                     f"{where}: respawn"),
        respawn_delay=coerce(raw.get("respawn_delay", 1.0), 1.0, f"{where}: respawn_delay"),
        respawn_max=coerce(raw.get("respawn_max", 0), 0, f"{where}: respawn_max"),
        required=coerce(raw.get("required", True), True, f"{where}: required"),
        env=tuple((str(k), str(v))
                  for k, v in _expect(raw.get("env"), dict, where, "env", {}).items()),
        file_params=tuple(file_params.items()))


def load_description(path, launch_args: dict | None = None,
                     param_overrides: dict | None = None, python: str | None = None
                     ) -> LaunchDescription:
    """Read a launch description, apply launch arguments (strings from the command line, coerced
    to the type of each argument's default) and per-node parameter overrides
    ({node: {param: text}}), and return it with every substitution done."""
    path = Path(path).resolve()
    data = _read_yaml(path, "launch description")
    if not isinstance(data, dict) or not isinstance(data.get("nodes"), list):
        raise LaunchError(f"launch description {path} needs a 'nodes:' list")
    unknown = set(data) - {"arguments", "nodes", "global_parameters"}
    if unknown:
        raise LaunchError(f"launch description {path}: unknown keys {sorted(unknown)}")
    args = _launch_args(data, path, launch_args)

    base, python = path.parent, python or sys.executable
    global_params = _substitute(_expect(data.get("global_parameters"), dict, path.name,
                                        "global_parameters", {}), args, "global_parameters")
    raw_nodes = list(data["nodes"])
    if args["record"] and not any(isinstance(n, dict) and n.get("module") == RECORDER_MODULE
                                  for n in raw_nodes):
        # First in the list, so it is started first and stopped last: it sees the whole run.
        raw_nodes.insert(0, {"name": "recorder", "module": RECORDER_MODULE,
                             "overrides": {"output": "$(arg run_dir)/run.mcap",
                                           "run_info": json.dumps(args, sort_keys=True)}})
    nodes, overrides = [], {k: dict(v) for k, v in (param_overrides or {}).items()}
    for i, raw in enumerate(raw_nodes):
        where = f"{path.name}: nodes[{i}]"
        if not isinstance(raw, dict) or "name" not in raw:
            raise LaunchError(f"{where} must be a mapping with at least 'name'")
        raw = _substitute(raw, args, where)
        name = str(raw["name"])
        where = f"{path.name}: node {name}"
        bad = set(raw) - {"name", "module", "script", "executable", "args", "parameters",
                          "overrides", "respawn", "respawn_delay", "respawn_max", "required",
                          "env", "if"}
        if bad:
            raise LaunchError(f"{where}: unknown keys {sorted(bad)}")
        if "if" in raw and not _condition(raw["if"], where):
            overrides.pop(name, None)
            continue
        nodes.append(_node_spec(raw, name, where, base, python, global_params,
                                overrides.pop(name, {})))
    if overrides:
        raise LaunchError(f"parameter overrides for nodes not in the launch: {sorted(overrides)}; "
                          f"nodes: {[n.name for n in nodes]}")
    names = [n.name for n in nodes]
    if len(set(names)) != len(names):
        raise LaunchError(f"{path.name}: duplicate node names {names}")
    return LaunchDescription(str(path), tuple(args.items()), tuple(nodes))


# ---------------------------------------------------------------------------------------------
# Running
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class LauncherConfig:
    domain_id: int = field(default_factory=default_domain_id)
    discovery_range: str = "LOCALHOST"
    sigint_timeout_s: float = 5.0
    sigterm_timeout_s: float = 3.0
    color: bool = False
    poll_s: float = 0.05
    log_dir: str = ""      # also write each node's output to <log_dir>/<name>.log

    def __post_init__(self):
        parse_domain_id(self.domain_id)
        if self.discovery_range not in ("LOCALHOST", "SUBNET", "SYSTEM_DEFAULT", "OFF"):
            raise LaunchError(f"discovery_range must be LOCALHOST, SUBNET, SYSTEM_DEFAULT or OFF, "
                              f"got {self.discovery_range!r}")
        for name in ("sigint_timeout_s", "sigterm_timeout_s", "poll_s"):
            if getattr(self, name) <= 0:
                raise LaunchError(f"{name} must be > 0, got {getattr(self, name)}")


_COLORS = ("36", "32", "33", "35", "34", "31", "96", "92", "93", "95")
_PR_SET_PDEATHSIG = 1


def _die_with_parent():
    # A launcher killed with SIGKILL cannot clean up; the kernel then sends SIGTERM to its
    # direct children. Runs in the child between fork and exec.
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    except OSError:
        pass


_SEVERE = re.compile(r"^\[(ERROR|FATAL)\] (?:\[[^\]]*\] )?\[[^\]]*\]: (.*)$")
_EXCEPTION = re.compile(r"^[A-Za-z_][\w.]*(Error|Exception|Exit|Interrupt)\b(: .*)?$")


class ErrorWatch:
    """Follows one process's output and names why it failed: its first ERROR / FATAL log line,
    else the exception line of its last Python traceback (the one that ended it). A node that
    loads a bad file logs the reason once and then shuts down with lines that say nothing, so
    the first error line is the cause."""

    def __init__(self):
        self.first_error: str | None = None
        self.exception: str | None = None
        self._in_traceback = False

    def feed(self, line: str) -> None:
        m = _SEVERE.match(line)
        if m and self.first_error is None:
            self.first_error = m.group(2).strip()
        if line.startswith("Traceback (most recent call last):"):
            self._in_traceback = True
        elif self._in_traceback and line[:1] not in (" ", "\t", ""):
            if _EXCEPTION.match(line):
                self.exception = line.strip()
            self._in_traceback = False

    def cause(self) -> str | None:
        """One line, or None when the output named no error."""
        if self.first_error and self.first_error.endswith(":") and self.exception:
            # `node crashed:` and the like introduce a traceback: its last line is the cause.
            return f"{self.first_error} {self.exception}"
        return self.first_error or self.exception


def launch_errors(text: str) -> list[str]:
    """The launcher's error lines in its output (a launch.log), without the prefix: what callers
    that run the launcher as a child show their user when it ends early."""
    return [line[len(ERROR_PREFIX):].strip() for line in text.splitlines()
            if line.startswith(ERROR_PREFIX)]


class _Proc:
    def __init__(self, spec: NodeSpec):
        self.spec = spec
        self.popen: subprocess.Popen | None = None
        self.reader: threading.Thread | None = None
        self.watch = ErrorWatch()
        self.restarts = 0
        self.restart_at: float | None = None
        self.exit_code: int | None = None
        self.done = False      # exited and will not be restarted


class Launcher:
    """Starts the description's nodes and supervises them until a signal or until all exit."""

    def __init__(self, description: LaunchDescription, config: LauncherConfig | None = None,
                 out=None):
        self.desc, self.cfg = description, config or LauncherConfig()
        self.out = out or sys.stdout
        self._lock = threading.Lock()
        self._procs = [_Proc(s) for s in description.nodes]
        self._stop = threading.Event()
        self._failures: list[str] = []
        self._logs: dict = {}

    # -- output --------------------------------------------------------------------------------
    def _emit(self, tag: str, line: str, color: str | None = None) -> None:
        prefix = f"\033[{color}m[{tag}]\033[0m" if (self.cfg.color and color) else f"[{tag}]"
        with self._lock:
            if self.cfg.log_dir:
                if tag not in self._logs:
                    os.makedirs(self.cfg.log_dir, exist_ok=True)
                    self._logs[tag] = open(os.path.join(self.cfg.log_dir, f"{tag}.log"), "a")
                self._logs[tag].write(line + "\n")
                self._logs[tag].flush()
            try:
                self.out.write(f"{prefix} {line}\n")
                self.out.flush()
            except (BrokenPipeError, ValueError):
                pass  # e.g. piped into `head`: keep draining the nodes' pipes so they never block

    def log(self, line: str) -> None:
        self._emit("launcher", line, "1")

    def _pump(self, proc: _Proc, stream, watch: ErrorWatch, color: str) -> None:
        for raw in iter(stream.readline, b""):
            line = raw.decode(errors="replace").rstrip("\n")
            watch.feed(line)
            self._emit(proc.spec.name, line, color)
        stream.close()

    # -- processes -----------------------------------------------------------------------------
    def env(self, spec: NodeSpec) -> dict:
        env = {**os.environ, **dict(spec.env)}
        env.update(ROS_DOMAIN_ID=str(self.cfg.domain_id), PYTHONUNBUFFERED="1",
                   RCUTILS_COLORIZED_OUTPUT="0",
                   **discovery_env(self.cfg.discovery_range, env))
        env.update(dict(spec.env))
        return env

    def _start(self, proc: _Proc) -> None:
        color = _COLORS[self._procs.index(proc) % len(_COLORS)]
        proc.popen = subprocess.Popen(
            proc.spec.argv(), env=self.env(proc.spec), stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True,
            preexec_fn=_die_with_parent)
        proc.exit_code, proc.restart_at, proc.watch = None, None, ErrorWatch()
        proc.reader = threading.Thread(target=self._pump,
                                       args=(proc, proc.popen.stdout, proc.watch, color),
                                       daemon=True)
        proc.reader.start()
        again = f" (restart {proc.restarts})" if proc.restarts else ""
        self.log(f"started {proc.spec.name} pid {proc.popen.pid}{again}")

    def pids(self) -> list[int]:
        return [p.popen.pid for p in self._procs if p.popen and p.popen.poll() is None]

    def _reap(self, proc: _Proc) -> None:
        code = proc.popen.returncode
        proc.exit_code = code
        if proc.reader:
            proc.reader.join(timeout=1.0)
        how = f"signal {signal.Signals(-code).name}" if code < 0 else f"exit code {code}"
        if self._stop.is_set():
            proc.done = True
            return
        spec = proc.spec
        cause = proc.watch.cause() if code != 0 else None
        permanent = code == EXIT_CONFIG
        if spec.respawn and not permanent and (spec.respawn_max == 0
                                               or proc.restarts < spec.respawn_max):
            proc.restarts += 1
            proc.restart_at = time.monotonic() + spec.respawn_delay
            self.log(f"{spec.name} (pid {proc.popen.pid}) died with {how}"
                     + (f" ({cause})" if cause else "")
                     + f"; respawning in {spec.respawn_delay:g} s (restart {proc.restarts})")
            return
        proc.done = True
        why = ""
        if spec.respawn and permanent:
            why = ": a bad configuration or file, not respawned"
        elif spec.respawn and code != 0:
            why = f": no restarts left ({spec.respawn_max})"
        self.log(f"{spec.name} (pid {proc.popen.pid}) exited with {how}{why}")
        if code != 0:
            self._failures.append(spec.name)
            self.log(f"error: {spec.name} failed ({how}): "
                     + (cause or "it logged no error; see its output above"))
        if spec.required:
            self.log(f"{spec.name} is required: shutting down")
            self._stop.set()

    def _signal_groups(self, sig: int, procs) -> None:
        for p in procs:
            try:
                os.killpg(p.popen.pid, sig)
            except (ProcessLookupError, PermissionError):
                pass

    def _wait(self, procs, timeout: float) -> list[_Proc]:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if all(p.popen.poll() is not None for p in procs):
                break
            time.sleep(0.02)
        return [p for p in procs if p.popen.poll() is None]

    def shutdown(self) -> None:
        """SIGINT to every node (last started first), then SIGTERM, then SIGKILL, each after
        its timeout; finally SIGKILL to any process left in the nodes' groups."""
        self._stop.set()
        running = [p for p in reversed(self._procs) if p.popen and p.popen.poll() is None]
        for sig, timeout in ((signal.SIGINT, self.cfg.sigint_timeout_s),
                             (signal.SIGTERM, self.cfg.sigterm_timeout_s),
                             (signal.SIGKILL, 5.0)):
            if not running:
                break
            self.log(f"sending {sig.name} to {', '.join(p.spec.name for p in running)}")
            self._signal_groups(sig, running)
            running = self._wait(running, timeout)
        started = [p for p in self._procs if p.popen]
        self._signal_groups(signal.SIGKILL, started)  # leftovers of a node's own children
        for p in started:
            if p.done:
                continue
            p.popen.wait()
            self._reap(p)
            self.log(f"{p.spec.name} stopped ({p.exit_code})")

    def run(self) -> int:
        """Start everything, supervise, shut down; return 0 for a signal-initiated or clean end,
        1 if a node ended for good with an error (a required one also ended the graph)."""
        prev = {s: signal.signal(s, lambda *_: self._stop.set())
                for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            loopback = "FASTRTPS_DEFAULT_PROFILES_FILE" in discovery_env(self.cfg.discovery_range)
            self.log(f"ROS_DOMAIN_ID={self.cfg.domain_id} ROS_AUTOMATIC_DISCOVERY_RANGE="
                     f"{self.cfg.discovery_range}"
                     + (" (Fast DDS profile: loopback only)" if loopback else "")
                     + "; launch arguments: "
                     + " ".join(f"{k}={v}" for k, v in self.desc.arguments))
            for p in self._procs:
                if self._stop.is_set():
                    break
                self._start(p)
            while not self._stop.is_set():
                now = time.monotonic()
                for p in self._procs:
                    if p.done or p.popen is None:
                        continue
                    if p.restart_at is not None:
                        if now >= p.restart_at:
                            self._start(p)
                    elif p.popen.poll() is not None:
                        self._reap(p)
                if all(p.done for p in self._procs):
                    break
                self._stop.wait(self.cfg.poll_s)
            self.shutdown()
        finally:
            for s, h in prev.items():
                signal.signal(s, h)
            with self._lock:
                for fh in self._logs.values():
                    fh.close()
                self._logs.clear()
        return 1 if self._failures else 0


# ---------------------------------------------------------------------------------------------
# Command line
# ---------------------------------------------------------------------------------------------

def stop_launched(launcher: subprocess.Popen, timeout: float = 60.0) -> None:
    """Stop a launcher run as a child process (in its own session): SIGINT lets it shut its nodes
    down in order; if it is still there after ``timeout``, its whole group is killed."""
    if launcher.poll() is None:
        launcher.send_signal(signal.SIGINT)
    try:
        launcher.wait(timeout)
    except subprocess.TimeoutExpired:
        os.killpg(launcher.pid, signal.SIGKILL)
        launcher.wait()


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="sil-launch", description="Start a graph of ROS 2 nodes from a YAML launch "
        "description (the ros2launch stand-in; docs/launcher.md).")
    ap.add_argument("description", help="launch description YAML")
    ap.add_argument("launch_args", nargs="*", metavar="name:=value",
                    help="launch arguments, substituted for $(arg name) in the description")
    ap.add_argument("-p", "--param", action="append", default=[], metavar="NODE.PARAM:=VALUE",
                    help="parameter override for one node (after its YAML files)")
    ap.add_argument("--task", help="launch argument task (contract task name)")
    ap.add_argument("--scenario", help="launch argument scenario (scenario file)")
    ap.add_argument("--seed", help="launch argument seed")
    ap.add_argument("--rtf", help="launch argument rtf (real-time factor)")
    ap.add_argument("--record", action=argparse.BooleanOptionalAction, default=None,
                    help="record all topics to $(arg run_dir)/run.mcap")
    ap.add_argument("--driver", choices=DRIVERS, help="sim: start the simulator bridge; "
                    "external: a real arm driver provides its topics")
    ap.add_argument("--run-dir", help="launch argument run_dir (default runs/<UTC time>)")
    ap.add_argument("--domain-id", type=int, default=None,
                    help="ROS_DOMAIN_ID for every node (default: $ROS_DOMAIN_ID, else a "
                    "per-user id 102..201)")
    ap.add_argument("--discovery-range", default=None,
                    help="ROS_AUTOMATIC_DISCOVERY_RANGE (default LOCALHOST; SUBNET to spread "
                    "nodes over hosts)")
    ap.add_argument("--sigint-timeout", type=float, default=5.0)
    ap.add_argument("--sigterm-timeout", type=float, default=3.0)
    ap.add_argument("--color", action=argparse.BooleanOptionalAction, default=None,
                    help="colour the [name] prefixes (default: when stdout is a terminal)")
    ap.add_argument("--log-dir", default="",
                    help="also write each node's output to LOG_DIR/<name>.log (and the "
                    "launcher's to launcher.log)")
    ap.add_argument("--dry-run", action="store_true",
                    help="print each node's command line and environment, start nothing")
    return ap


def parse_assignments(items, what: str) -> dict:
    out = {}
    for item in items:
        if ":=" not in item:
            raise LaunchError(f"{what} {item!r} must look like name:=value")
        k, v = item.split(":=", 1)
        out[k.strip()] = v
    return out


def main(argv=None) -> int:
    a = build_parser().parse_intermixed_args(argv)
    try:
        largs = parse_assignments(a.launch_args, "launch argument")
        for k in ("task", "scenario", "seed", "rtf", "driver", "record"):
            if getattr(a, k) is not None:
                largs[k] = getattr(a, k)
        if a.run_dir is not None:
            largs["run_dir"] = a.run_dir
        povr: dict[str, dict] = {}
        for k, v in parse_assignments(a.param, "parameter override").items():
            if "." not in k:
                raise LaunchError(f"parameter override {k!r} must name its node: NODE.PARAM:=VALUE")
            node, param = k.split(".", 1)
            povr.setdefault(node, {})[param] = v
        desc = load_description(a.description, largs, povr)
        cfg = LauncherConfig(
            domain_id=a.domain_id if a.domain_id is not None else default_domain_id(),
            discovery_range=a.discovery_range or os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE")
            or "LOCALHOST",
            sigint_timeout_s=a.sigint_timeout, sigterm_timeout_s=a.sigterm_timeout,
            color=sys.stdout.isatty() if a.color is None else a.color, log_dir=a.log_dir)
    except LaunchError as e:
        print(f"{ERROR_PREFIX}{e}", file=sys.stderr)
        return 2
    launcher = Launcher(desc, cfg)
    if a.dry_run:
        for spec in desc.nodes:
            env = launcher.env(spec)
            shown = ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "FASTRTPS_DEFAULT_PROFILES_FILE")
            dds = " ".join(f"{k}={env[k]}" for k in shown if k in env)
            print(f"[{spec.name}] {dds} " + shlex.join(spec.argv()))
        return 0
    return launcher.run()


if __name__ == "__main__":
    sys.exit(main())
