"""The ros2cli stand-in: inspect any running graph (honours ROS_DOMAIN_ID / --domain-id).

    python -m sil_tools.topic_tool list [-t]
    python -m sil_tools.topic_tool info TOPIC
    python -m sil_tools.topic_tool echo TOPIC [--once | -n N] [--max-array 16]
    python -m sil_tools.topic_tool hz TOPIC [--window 100] [--duration S] [--json]
    python -m sil_tools.topic_tool nodes

The tool's own node is hidden (its name starts with '_'), like ros2cli's daemon-less mode.
`hz` subscribes with raw=True, so large messages are never deserialised. docs/topic_tool.md.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import yaml

from sil_tools.launcher import LaunchError, default_domain_id, discovery_env, parse_domain_id
from sil_common.msg_convert import MessageError, message_class, readable
from sil_common.rate_stats import RateMeter


class ToolError(RuntimeError):
    """A user-facing failure (unknown topic, bad type string); printed without a traceback."""


class Graph:
    """A hidden node on the chosen domain, for graph queries and subscriptions."""

    def __init__(self, domain_id: int | None = None):
        import rclpy
        from rclpy.node import Node
        self._rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=default_domain_id() if domain_id is None
                   else domain_id)
        self.node = Node(f"_sil_topic_{os.getpid()}", context=self.context,
                         start_parameter_services=False, enable_rosout=False)
        from rclpy.executors import SingleThreadedExecutor
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def close(self) -> None:
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.context)

    def spin(self, seconds: float, until=None) -> bool:
        """Spin for up to ``seconds``; return True as soon as ``until()`` holds."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            if until is not None and until():
                return True
            self.executor.spin_once(timeout_sec=min(0.05, max(0.0, end - time.monotonic())))
        return until is not None and until()

    def settle(self, max_s: float, min_s: float = 1.0, quiet_s: float = 0.8, probe=None) -> None:
        """Let discovery run: at least ``min_s``, then until the graph (or ``probe()``) has not
        changed for ``quiet_s``, at most ``max_s``."""
        t0 = time.monotonic()
        state, since = None, t0
        while time.monotonic() - t0 < max_s:
            self.spin(0.1)
            now_state = probe() if probe else (sorted(self.topics().items()), self.nodes())
            if now_state != state:
                state, since = now_state, time.monotonic()
            elif (time.monotonic() - t0 >= min_s and time.monotonic() - since >= quiet_s
                  and self.nodes()):  # an empty graph is more likely undiscovered than empty
                return

    def topics(self) -> dict[str, list[str]]:
        return dict(self.node.get_topic_names_and_types())

    def nodes(self) -> list[str]:
        names = self.node.get_node_names_and_namespaces()
        return sorted((ns.rstrip("/") + "/" + n) for n, ns in names if not n.startswith("_"))

    def wait_topic(self, topic: str, timeout: float) -> str:
        """The topic's type once it has a publisher, or ToolError after ``timeout``."""
        def ready():
            return topic in self.topics() and self.node.get_publishers_info_by_topic(topic)
        if not self.spin(timeout, ready):
            known = sorted(self.topics())
            raise ToolError(f"no publisher on {topic} after {timeout:g} s; topics: "
                            f"{', '.join(known) or '(none)'}")
        types = self.topics()[topic]
        if len(types) != 1:
            raise ToolError(f"{topic} has several types {types}; cannot pick one")
        return types[0]

    def subscribe(self, topic: str, type_name: str, callback, raw: bool = False):
        from sil_common.ros_qos import compatible_subscription_qos
        qos = compatible_subscription_qos(
            p.qos_profile for p in self.node.get_publishers_info_by_topic(topic))
        return self.node.create_subscription(message_class(type_name), topic, callback, qos,
                                             raw=raw)


def _endpoint_lines(infos) -> list[str]:
    from sil_common.ros_qos import describe_qos
    return [f"    {i.node_namespace.rstrip('/')}/{i.node_name}  [{i.topic_type}]  QoS: "
            f"{describe_qos(i.qos_profile)}" for i in infos]


def cmd_list(g: Graph, a) -> int:
    g.settle(a.wait)
    for name, types in sorted(g.topics().items()):
        print(f"{name} [{', '.join(types)}]" if a.show_types else name)
    return 0


def cmd_nodes(g: Graph, a) -> int:
    g.settle(a.wait)
    for n in g.nodes():
        print(n)
    return 0


def cmd_info(g: Graph, a) -> int:
    def endpoints():
        # Endpoints are discovered before their nodes' names (_NODE_NAME_UNKNOWN_ until then),
        # so the answer waits for the names to settle too.
        return a.topic in g.topics(), sorted(
            (i.endpoint_type.name, i.node_namespace, i.node_name)
            for i in g.node.get_publishers_info_by_topic(a.topic)
            + g.node.get_subscriptions_info_by_topic(a.topic))
    g.settle(a.wait, probe=endpoints)
    topics = g.topics()
    if a.topic not in topics:
        raise ToolError(f"unknown topic {a.topic}; topics: {', '.join(sorted(topics)) or '(none)'}")
    pubs = g.node.get_publishers_info_by_topic(a.topic)
    subs = g.node.get_subscriptions_info_by_topic(a.topic)
    print(f"Topic: {a.topic}")
    print(f"Type: {', '.join(topics[a.topic])}")
    print(f"Publisher count: {len(pubs)}")
    print("\n".join(_endpoint_lines(pubs)))
    print(f"Subscription count: {len(subs)}")
    print("\n".join(_endpoint_lines(subs)))
    return 0


def cmd_echo(g: Graph, a) -> int:
    type_name = g.wait_topic(a.topic, a.timeout)
    count = 1 if a.once else a.count
    seen = []

    def on_msg(msg):
        if count and len(seen) >= count:
            return
        seen.append(1)
        print(yaml.safe_dump(readable(msg, a.max_array), sort_keys=False,
                             default_flow_style=False, width=120).rstrip())
        print("---", flush=True)

    g.subscribe(a.topic, type_name, on_msg)
    got = g.spin(a.duration if a.duration else 1e9, lambda: bool(count) and len(seen) >= count)
    if count and not got:
        raise ToolError(f"{a.topic}: {len(seen)} of {count} messages within {a.duration:g} s")
    return 0


def cmd_hz(g: Graph, a) -> int:
    type_name = g.wait_topic(a.topic, a.timeout)
    meter, nbytes = RateMeter(a.window), [0]

    def on_raw(data: bytes):
        meter.tick(time.monotonic())
        nbytes[0] += len(data)

    g.subscribe(a.topic, type_name, on_raw, raw=True)
    # The publisher has to discover the new subscription too; time runs from the first message.
    if not g.spin(a.timeout, lambda: meter.count > 0):
        raise ToolError(f"{a.topic} has a publisher but no message came within {a.timeout:g} s")
    t0, last, stats = time.monotonic(), time.monotonic(), None
    while not a.duration or time.monotonic() - t0 < a.duration:
        g.spin(0.1)
        if time.monotonic() - last >= 1.0:
            last = time.monotonic()
            stats = meter.stats(last, stale_after_s=2.0)
            print(stats.line() if stats else f"no new messages on {a.topic}", flush=True)
    stats = meter.stats()
    elapsed = time.monotonic() - t0
    if a.json:
        print(json.dumps({
            "topic": a.topic, "type": type_name, "messages": meter.count,
            "rate_hz": stats.rate_hz if stats else 0.0,
            "period_std_ms": stats.period_std_s * 1e3 if stats else None,
            "period_min_ms": stats.period_min_s * 1e3 if stats else None,
            "period_max_ms": stats.period_max_s * 1e3 if stats else None,
            "bytes_per_s": nbytes[0] / elapsed if elapsed > 0 else 0.0}))
    return 0 if stats else 1


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="sil-topic", description="Inspect a running ROS 2 graph "
                                 "(the ros2cli stand-in; docs/topic_tool.md).")
    ap.add_argument("--domain-id", default=None,
                    help="ROS domain (default: $ROS_DOMAIN_ID, else the launcher's per-user id)")
    waiting = argparse.ArgumentParser(add_help=False)
    waiting.add_argument("--wait", type=float, default=4.0,
                         help="at most this many seconds of discovery before answering (it "
                         "answers once the graph has been quiet for 0.8 s)")
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("list", help="topics", parents=[waiting])
    p.add_argument("-t", "--show-types", action="store_true")
    p.set_defaults(fn=cmd_list)
    p = sub.add_parser("nodes", help="node names", parents=[waiting])
    p.set_defaults(fn=cmd_nodes)
    p = sub.add_parser("info", help="type, publishers and subscribers with QoS",
                       parents=[waiting])
    p.add_argument("topic")
    p.set_defaults(fn=cmd_info)
    p = sub.add_parser("echo", help="print messages, large arrays and images summarised")
    p.add_argument("topic")
    p.add_argument("--once", action="store_true")
    p.add_argument("-n", "--count", type=int, default=0, help="stop after N messages")
    p.add_argument("--max-array", type=int, default=16, help="summarise longer sequences")
    p.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for a publisher")
    p.add_argument("--duration", type=float, default=0.0, help="give up after S seconds")
    p.set_defaults(fn=cmd_echo)
    p = sub.add_parser("hz", help="rate and period jitter (raw, no deserialisation)")
    p.add_argument("topic")
    p.add_argument("--window", type=int, default=100)
    p.add_argument("--duration", type=float, default=0.0,
                   help="stop S seconds after the first message")
    p.add_argument("--timeout", type=float, default=10.0,
                   help="seconds to wait for a publisher, then for its first message")
    p.add_argument("--json", action="store_true", help="end with one JSON line of the figures")
    p.set_defaults(fn=cmd_hz)
    return ap


def main(argv=None) -> int:
    a = build_parser().parse_args(argv)
    for name in ("count", "max_array", "window"):
        if getattr(a, name, 1) < 0 or (name == "window" and getattr(a, name, 2) < 2):
            print(f"sil-topic: error: --{name.replace('_', '-')} out of range: "
                  f"{getattr(a, name)}", file=sys.stderr)
            return 2
    try:
        domain = None if a.domain_id is None else parse_domain_id(a.domain_id)
    except LaunchError as e:
        print(f"sil-topic: error: {e}", file=sys.stderr)
        return 2
    # The launcher's DDS setup (LOCALHOST when unset: the loopback profile), read by rcl and Fast
    # DDS when Graph creates this process's first participant, so it must come before.
    os.environ.update(discovery_env(os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE", "").strip()
                                    or "LOCALHOST"))
    g = None
    try:
        g = Graph(domain)
        return a.fn(g, a)
    except (ToolError, MessageError) as e:
        print(f"sil-topic: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 0
    finally:
        if g is not None:
            g.close()


if __name__ == "__main__":
    sys.exit(main())
