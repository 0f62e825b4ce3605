"""What the scripts that run a launched graph as a job share (scripts/run_episode.py,
scripts/record.py): the launcher started as a child with its output in a log, a small rclpy
monitor node that follows the run's progress topics, the wait for sim time, the watch loop, and
the launcher's causes when it ends early."""
from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def graph_env(domain: int) -> dict:
    """The launcher's environment for ROS domain ``domain``. This process's monitor node joins
    the graph the way the launched nodes do (loopback only for LOCALHOST); the launcher itself
    gets the discovery range as the user gave it."""
    from sil_tools.launcher import discovery_env
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain),
               ROS_AUTOMATIC_DISCOVERY_RANGE=os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE",
                                                            "LOCALHOST"))
    os.environ.update(env, **discovery_env(env["ROS_AUTOMATIC_DISCOVERY_RANGE"], env))
    return env


def start_graph(launch_file: str, args: list[str], env: dict, log_path: Path):
    """``scripts/launch.py launch_file args...`` in its own session, its output into
    ``log_path``; the Popen."""
    cmd = [sys.executable, str(REPO / "scripts" / "launch.py"), str(REPO / launch_file), *args]
    with open(log_path, "w") as log:
        return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env, cwd=REPO,
                                start_new_session=True)


def launch_causes(log: Path) -> list[str]:
    """The error lines the launcher wrote into ``log`` (none when it holds none)."""
    from sil_tools.launcher import launch_errors
    return launch_errors(log.read_text(errors="replace")) if log.is_file() else []


def failure(what: str, log: Path) -> str:
    """``what``, then the causes the launcher named in ``log``, then where the log is."""
    return "\n".join([what, *(f"  {e}" for e in launch_causes(log)), f"see {log}"])


def wait_for_clock(mon, launcher, log_path: Path, t0: float, timeout: float) -> None:
    """Spin ``mon`` until sim time runs (the graph is starting: model loading); RuntimeError
    with the launcher's causes when it ends first or ``timeout`` wall seconds pass."""
    while mon.sim_time() <= 0.0:
        mon.spin(0.5)
        if launcher.poll() is not None:
            raise RuntimeError(failure(f"the graph did not start: the launcher ended (code "
                                       f"{launcher.returncode})", log_path))
        if time.monotonic() - t0 > timeout:
            raise RuntimeError(failure(f"no /clock after {timeout} s", log_path))


def watch(mon, launcher, time_limit: float, step, spin_s=0.5) -> str:
    """Spin ``mon`` until ``step(sim_time)`` returns a reason to stop, sim time reaches
    ``time_limit`` or the launcher ends; the reason. ``spin_s``: seconds, or a callable
    returning them, spun between steps."""
    while True:
        mon.spin(spin_s() if callable(spin_s) else spin_s)
        t = mon.sim_time()
        why = step(t)
        if why:
            return why
        if t >= time_limit:
            return "time limit"
        if launcher.poll() is not None:
            return f"the launcher ended (code {launcher.returncode})"


class Monitor:
    """A small rclpy node that follows the run's progress topics."""

    def __init__(self, name: str = "run_episode"):
        import rclpy
        from rclpy.parameter import Parameter

        from sil_common.node_utils import contract_publisher, contract_subscription
        rclpy.init(args=[])
        self.rclpy = rclpy
        self.node = rclpy.create_node(name, parameter_overrides=[
            Parameter("use_sim_time", Parameter.Type.BOOL, True)])
        self.goal, self.pred, self.queue, self.ctrl = {}, "-", {}, {}
        self.force = contract_publisher(self.node, "queue_force")
        contract_subscription(self.node, "sim_goal_status", self._json_into("goal"))
        contract_subscription(self.node, "symbol", lambda m: setattr(self, "pred", m.data))
        contract_subscription(self.node, "queue_state", self._json_into("queue"))
        contract_subscription(self.node, "controller_state", self._json_into("ctrl"))

    def _json_into(self, attr: str):
        """A callback that keeps the last well-formed JSON object of a topic; a bad message is
        logged and dropped, so a stray publisher cannot end the run's monitor."""
        from sil_common.msg_convert import MessageError, decode_json

        def take(msg) -> None:
            try:
                value = decode_json(msg.data, attr)
            except MessageError as e:
                self.node.get_logger().warning(f"dropped: {e}", throttle_duration_sec=5.0)
                return
            if isinstance(value, dict):
                setattr(self, attr, value)
        return take

    def spin(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.rclpy.spin_once(self.node, timeout_sec=0.05)

    def sim_time(self) -> float:
        return self.node.get_clock().now().nanoseconds * 1e-9

    def line(self) -> str:
        c = self.ctrl
        return (f"pred {self.pred} | queue [{' '.join(self.queue.get('pending', []))}] | exec "
                f"{c.get('symbol') or '-'} {c.get('phase') or ''} {c.get('status', '')}")

    def close(self) -> None:
        self.node.destroy_node()
        self.rclpy.try_shutdown()
