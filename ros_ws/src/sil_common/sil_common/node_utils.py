"""ROS helpers every node shell uses: parameters from a config dataclass, /diagnostics, and the
standard main (init, spin, clean shutdown).

A node shell is then::

    class MyNode(Node):
        def __init__(self):
            super().__init__("my_node")
            self.cfg = declare_params_from_dataclass(self, MyConfig)   # exits 2 on bad config
            self.diag = Diagnostics(self, expected_rate_hz=20.0, max_input_age_s=0.5)

    def main(args=None):
        sys.exit(run_node(MyNode, args))

Message <-> numpy converters are ROS-free and live in ``sil_common.msg_convert``.
"""
from __future__ import annotations

import dataclasses
import faulthandler
import os
import re
import signal
import sys
import time
import typing

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.callback_groups import CallbackGroup
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.exceptions import ParameterException, ParameterUninitializedException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.parameter import Parameter

from sil_common.contract import TOPICS
from sil_common.msg_convert import message_class, stamp_to_ns
from sil_common.rate_stats import RateMeter
from sil_common.ros_qos import to_qos_profile


class NodeConfigError(Exception):
    """The node's parameters do not make a valid config; already logged, the node exits 2."""


# ---------------------------------------------------------------------------------------------
# Parameters from a frozen config dataclass
# ---------------------------------------------------------------------------------------------

_SCALAR = {bool: Parameter.Type.BOOL, int: Parameter.Type.INTEGER,
           float: Parameter.Type.DOUBLE, str: Parameter.Type.STRING}
_ARRAY = {bool: Parameter.Type.BOOL_ARRAY, int: Parameter.Type.INTEGER_ARRAY,
          float: Parameter.Type.DOUBLE_ARRAY, str: Parameter.Type.STRING_ARRAY}


def _param_type(cls, name: str, hint):
    """(Parameter.Type, element type, is_array) for a field's type hint."""
    if hint in _SCALAR:
        return _SCALAR[hint], hint, False
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (tuple, list) and args and args[0] in _ARRAY and (
            origin is list or len(args) == 1 or (len(args) == 2 and args[1] is Ellipsis)
            or all(a is args[0] for a in args)):
        return _ARRAY[args[0]], args[0], True
    raise TypeError(f"{cls.__name__}.{name}: type {hint!r} cannot be a ROS parameter "
                    f"(use bool, int, float, str or tuple[X, ...] of those, or a nested dataclass)")


def _fail(node, msg: str):
    node.get_logger().error(msg)
    raise NodeConfigError(msg)


READ_AT_START = "read at start; restart the node with the new value"


def declare_params_from_dataclass(node, config_cls, prefix: str = ""):
    """Declare one ROS parameter per field of ``config_cls`` (defaults from the dataclass;
    nested dataclasses become ``outer.inner`` names) and return the built frozen config.

    Parameter values of the wrong type (rclpy is strict: ``-p rate:=2`` for a float fails) and
    the config's own ``__post_init__`` validation errors are logged and raise NodeConfigError,
    which ``run_node`` turns into exit code 2.

    The config is built once and frozen, so a later ``set_parameters`` to another value would
    be reported as a success that changes nothing: it is refused with the reason (setting the
    value it already has is accepted). So is an empty parameter name, which rclpy's
    undeclared-name check lets through (it tests the names' truth, and "" is false) and would
    then declare.
    """
    declared: dict[str, Parameter] = {}
    cfg = _declare(node, config_cls, prefix, declared)
    node.add_on_set_parameters_callback(lambda params: _refuse_changes(params, declared))
    return cfg


def _refuse_changes(params, declared: dict) -> SetParametersResult:
    for p in params:
        if not p.name:
            return SetParametersResult(successful=False,
                                       reason="a parameter name must not be empty")
        was = declared.get(p.name)
        if was is not None and not (p.type_ == was.type_ and _same_value(p.value, was.value)):
            return SetParametersResult(successful=False, reason=f"{p.name} is {READ_AT_START}")
    return SetParametersResult(successful=True)


def _same_value(a, b) -> bool:
    if isinstance(a, (list, tuple)) or hasattr(a, "tolist"):
        return list(a) == list(b)     # arrays come back as array.array or list
    return a == b                     # NaN is never the same: refused


def _default(f):
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return dataclasses.MISSING


def _declare(node, config_cls, prefix: str, declared: dict, base=None):
    """``base``: an instance whose values are the defaults (a nested field's default may
    differ from its class's own, e.g. a filter that is off in this node)."""
    if not dataclasses.is_dataclass(config_cls):
        raise TypeError(f"{config_cls!r} is not a dataclass")
    hints = typing.get_type_hints(config_cls)
    values = {}
    for f in dataclasses.fields(config_cls):
        if not f.init:
            continue
        name, hint = prefix + f.name, hints[f.name]
        default = getattr(base, f.name) if base is not None else _default(f)
        if dataclasses.is_dataclass(hint):
            values[f.name] = _declare(node, hint, name + ".", declared,
                                      None if default is dataclasses.MISSING else default)
            continue
        if default is dataclasses.MISSING:
            raise TypeError(f"{config_cls.__name__}.{f.name} has no default; every config "
                            f"field needs one to be a ROS parameter")
        # `X | None`: a typed parameter, left unset (None) unless given.
        args = typing.get_args(hint)
        optional = type(None) in args and len(args) == 2
        if optional:
            hint = next(a for a in args if a is not type(None))
        ptype, elem, is_array = _param_type(config_cls, f.name, hint)
        if default is None and optional:
            pass
        elif is_array:
            default = [elem(v) for v in default]
        else:
            default = elem(default)  # a float field with default 2 must still declare a double
        try:
            # An empty list cannot carry its element type (nor None any), so declare it
            # typed-but-unset.
            unset = default is None or (is_array and not default)
            node.declare_parameter(name, ptype if unset else default, ParameterDescriptor(
                description=READ_AT_START))
            try:
                declared[name] = node.get_parameter(name)
                value = declared[name].value
            except ParameterUninitializedException:
                declared[name] = Parameter(name)    # unset: any value given later is a change
                value = default
        except ParameterException as e:
            hint_txt = " (a float parameter needs a decimal point: 2.0, not 2)" \
                if ptype in (Parameter.Type.DOUBLE, Parameter.Type.DOUBLE_ARRAY) else ""
            _fail(node, f"parameter {name!r}: {e}{hint_txt}")
        values[f.name] = tuple(value) if is_array and value is not None else value
    try:
        return config_cls(**values)
    except (ValueError, TypeError) as e:
        _fail(node, f"invalid {config_cls.__name__} from parameters: {e}")


# ---------------------------------------------------------------------------------------------
# Contract topics: name, type and QoS from contract.TOPICS, in one place
# ---------------------------------------------------------------------------------------------

def _contract_topic(key: str):
    try:
        t = TOPICS[key]
    except KeyError:
        raise ValueError(f"unknown contract topic {key!r}; expected one of "
                         f"{', '.join(TOPICS)}") from None
    return t, message_class(t.type), to_qos_profile(t.qos)


# rclpy gives every publisher and subscription two QoS event handlers by default, and the
# single-threaded executor rebuilds its wait set from every entity on every wake: in these
# nodes that was a third of the CPU per message received. Publishers get none; subscriptions
# keep the one that says why nothing arrives (a driver offering incompatible QoS).
def _incompatible_qos_warning(node, topic: str):
    def warn(event):
        node.get_logger().warning(
            f"a publisher on {topic} offers incompatible QoS ({event.last_policy_kind}): no "
            f"messages will be received from it")
    return SubscriptionEventCallbacks(incompatible_qos=warn, use_default_callbacks=False)


def contract_publisher(node, key: str):
    """A publisher for contract topic ``key`` (e.g. "joint_states") with its type and QoS."""
    t, cls, qos = _contract_topic(key)
    return node.create_publisher(cls, t.name, qos, event_callbacks=PublisherEventCallbacks(
        use_default_callbacks=False))


def contract_subscription(node, key: str, callback, raw: bool = False, callback_group=None):
    """A subscription to contract topic ``key`` with its type and QoS."""
    t, cls, qos = _contract_topic(key)
    return node.create_subscription(cls, t.name, callback, qos, raw=raw,
                                    callback_group=callback_group,
                                    event_callbacks=_incompatible_qos_warning(node, t.name))


class _NeverWaited(CallbackGroup):
    """A callback group whose entities rclpy's single-threaded executor leaves out of its wait
    set: their messages wait in the subscription's queue until taken."""

    def can_execute(self, entity) -> bool:
        return False

    def beginning_execution(self, entity) -> bool:
        return False

    def ending_execution(self, entity) -> None:
        pass


class PolledSubscription:
    """A contract-topic subscription read with ``take()`` at the node's own tick instead of a
    callback per message, so its messages never wake the executor. For a fast input read by a
    slower loop (60 Hz joint states, 10 Hz poses, a 20 Hz controller): one executor wake costs
    ~0.3-1 ms of Python, far more than taking a message. The topic's QoS depth bounds what
    waits between two takes."""

    def __init__(self, node, key: str):
        self._delivered: list = []      # by an executor that ignores callback groups (events)
        self._log = ThrottledLog(node)
        self.sub = contract_subscription(node, key, self._delivered.append,
                                         callback_group=_NeverWaited())

    def take(self) -> list:
        """Every message received since the last take, oldest first."""
        out, self._delivered[:] = self._delivered[:], []
        sub = self.sub
        with sub.handle:
            while True:
                got = sub.handle.take_message(sub.msg_type, sub.raw)
                # A payload that does not decode is taken and dropped (nothing returned, the
                # reason left in the rcutils error state): go on with the next one.
                dropped = report_rmw_error(self._log)
                if got is not None:
                    out.append(got[0])
                elif not dropped:
                    return out


def _contract_service_type(key: str):
    from sil_common.contract import SERVICES
    try:
        sv = SERVICES[key]
    except KeyError:
        raise ValueError(f"unknown contract service {key!r}; expected one of "
                         f"{', '.join(SERVICES)}") from None
    pkg, _, name = sv.type.split("/")
    import importlib
    return sv, getattr(importlib.import_module(f"{pkg}.srv"), name)


def contract_service(node, key: str, callback):
    """A service server for contract service ``key`` (e.g. "next_action")."""
    sv, cls = _contract_service_type(key)
    return node.create_service(cls, sv.name, callback)


def contract_client(node, key: str):
    """A client of contract service ``key``; returns (client, request class)."""
    sv, cls = _contract_service_type(key)
    return node.create_client(cls, sv.name), cls.Request


class _RcutilsErrorState:
    """The thread-local rcutils error state, read and cleared through ctypes (rclpy offers no
    call for it). rmw_fastrtps takes a payload that does not decode, returns "nothing taken"
    and leaves the reason set; rclpy never clears it, so the next error in the thread prints
    rcutils' 7-line "This error state is being overwritten" block to stderr, unthrottled, one
    per bad message. Clearing it after each take, with a throttled warning of ours, ends that."""

    def __init__(self):
        self._lib = None
        try:
            import ctypes
            path = next((ln.split()[-1] for ln in open("/proc/self/maps")
                         if "/librcutils" in ln.rsplit(None, 1)[-1]), "librcutils.so")
            lib = ctypes.CDLL(path)

            class ErrorString(ctypes.Structure):   # rcutils_error_string_t
                _fields_ = [("str", ctypes.c_char * 1024)]

            lib.rcutils_error_is_set.restype = ctypes.c_bool
            lib.rcutils_get_error_string.restype = ErrorString
            lib.rcutils_reset_error.restype = None
            self._lib = lib
        except (OSError, AttributeError):
            pass        # no rcutils to reach: its blocks then stay as they are

    def take(self) -> str | None:
        """The error message left set, cleared; None when there is none."""
        lib = self._lib
        if lib is None or not lib.rcutils_error_is_set():
            return None
        text = lib.rcutils_get_error_string().str.decode(errors="replace")
        lib.rcutils_reset_error()
        return text


_RCUTILS_ERROR = _RcutilsErrorState()


def report_rmw_error(log: "ThrottledLog") -> bool:
    """Clear an error the middleware left set (see _RcutilsErrorState) with a throttled warning;
    True when there was one."""
    text = _RCUTILS_ERROR.take()
    if text is None:
        return False
    text = text.split(", at /")[0]      # the rmw source file and line tell a user nothing
    m = re.search(r"deserializing message of type (\S+?)\.?$", text)
    if m:
        typ = m.group(1).replace("::dds_::", "::").rstrip("_").replace("::", "/")
        log.warn(f"undecodable {typ}", f"dropped a message that does not decode as {typ} "
                 f"({text})")
    else:
        log.warn(text, f"the ROS middleware reported: {text}")
    return True


class ThrottledLog:
    """Warnings at most once per ``period_s`` (wall time) per key, with the count of repeats:
    a flood of bad messages must not flood the log."""

    def __init__(self, node, period_s: float = 2.0):
        import time
        self._node, self._period, self._time = node, period_s, time.monotonic
        self._last: dict[str, float] = {}
        self._count: dict[str, int] = {}

    def warn(self, key: str, text: str) -> bool:
        """Log ``text`` as a warning unless ``key`` was reported within the period; True when
        it was logged."""
        return self._emit(key, text, self._node.get_logger().warning)

    def error(self, key: str, text: str) -> bool:
        return self._emit(key, text, self._node.get_logger().error)

    def _emit(self, key: str, text: str, log) -> bool:
        now = self._time()
        self._count[key] = self._count.get(key, 0) + 1
        if now - self._last.get(key, -1e9) < self._period:
            return False
        n = self._count.pop(key)
        self._last[key] = now
        log(text + (f" (x{n} since last report)" if n > 1 else ""))
        return True


# ---------------------------------------------------------------------------------------------
# Diagnostics
# ---------------------------------------------------------------------------------------------

# DiagnosticStatus's constants are 1-byte bytes; plain ints order and compare naturally.
OK, WARN, ERROR, STALE = (int.from_bytes(c, "little") for c in (
    DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR, DiagnosticStatus.STALE))
_LEVEL_NAME = {OK: "OK", WARN: "WARN", ERROR: "ERROR", STALE: "STALE"}


class Diagnostics:
    """Publishes one DiagnosticStatus for the node on /diagnostics every ``period_s``.

    The node calls ``tick()`` once per cycle it completes (its rate), ``input(stamp)`` when an
    input arrives (its age), and ``latency_from(stamp)`` when it publishes a result derived from a
    stamped input. Times are on the node clock, so they follow /clock under use_sim_time.
    The level is WARN when the rate is below 80% of ``expected_rate_hz`` or the input is older
    than ``max_input_age_s``, raised further by ``set_status``.
    """

    def __init__(self, node, expected_rate_hz: float | None = None,
                 max_input_age_s: float | None = None, period_s: float = 1.0,
                 window: int = 50):
        if period_s <= 0:
            raise ValueError(f"period_s must be > 0, got {period_s}")
        self._node = node
        self.expected_rate_hz = expected_rate_hz
        self.max_input_age_s = max_input_age_s
        self._rate = RateMeter(window)
        self._latencies: list[float] = []
        self._window = window
        self._last_input_ns: int | None = None
        self._level, self._message = OK, ""
        self._values: dict[str, str] = {}
        self._pub = contract_publisher(node, "diagnostics")
        self._timer = node.create_timer(period_s, self.publish)

    def _now_ns(self) -> int:
        return self._node.get_clock().now().nanoseconds

    def tick(self) -> None:
        self._rate.tick(self._now_ns() * 1e-9)

    def input(self, stamp=None) -> None:
        """Note an input; ``stamp`` (builtin_interfaces/Time or ns) defaults to now."""
        self._last_input_ns = self._now_ns() if stamp is None else (
            stamp if isinstance(stamp, int) else stamp_to_ns(stamp))

    def latency_from(self, stamp) -> float:
        lat = (self._now_ns() - (stamp if isinstance(stamp, int) else stamp_to_ns(stamp))) * 1e-9
        self._latencies = (self._latencies + [lat])[-self._window:]
        return lat

    def input_age_s(self) -> float | None:
        if self._last_input_ns is None:
            return None
        return (self._now_ns() - self._last_input_ns) * 1e-9

    def set_status(self, level: int, message: str = "") -> None:
        if level not in _LEVEL_NAME:
            raise ValueError(f"diagnostic level must be one of {list(_LEVEL_NAME)}, got {level!r}")
        self._level, self._message = level, message

    def set_value(self, key: str, value) -> None:
        self._values[key] = str(value)

    def status(self) -> DiagnosticStatus:
        now_s = self._now_ns() * 1e-9
        rs = self._rate.stats(now_s, stale_after_s=max(2.0, 5.0 / (self.expected_rate_hz or 1)))
        rate = rs.rate_hz if rs else 0.0
        age = self.input_age_s()
        level, problems = OK, []
        if self.expected_rate_hz and rate < 0.8 * self.expected_rate_hz:
            level = WARN
            problems.append(f"rate {rate:.2f} Hz < expected {self.expected_rate_hz:.2f} Hz")
        if self.max_input_age_s is not None and (age is None or age > self.max_input_age_s):
            level = WARN
            problems.append("no input yet" if age is None else
                            f"input {age:.2f} s old > {self.max_input_age_s:.2f} s")
        if self._level > level:
            level = self._level
        if self._message:
            problems.insert(0, self._message)
        lat = sorted(self._latencies)
        values = {"rate_hz": f"{rate:.3f}",
                  "period_std_ms": f"{rs.period_std_s * 1e3:.3f}" if rs else "nan",
                  "input_age_s": "nan" if age is None else f"{age:.3f}",
                  "latency_median_ms": f"{lat[len(lat) // 2] * 1e3:.3f}" if lat else "nan",
                  "latency_max_ms": f"{lat[-1] * 1e3:.3f}" if lat else "nan",
                  "level": _LEVEL_NAME[level], **self._values}
        name = self._node.get_fully_qualified_name()
        return DiagnosticStatus(level=bytes([level]), name=name.lstrip("/"), hardware_id=name,
                                message="; ".join(problems) or "ok",
                                values=[KeyValue(key=k, value=v) for k, v in values.items()])

    def publish(self) -> None:
        arr = DiagnosticArray()
        arr.header.stamp = self._node.get_clock().now().to_msg()
        arr.status = [self.status()]
        self._pub.publish(arr)


# ---------------------------------------------------------------------------------------------
# Standard main
# ---------------------------------------------------------------------------------------------

def make_executor(kind: str | None = None):
    """'single' (SingleThreadedExecutor) or 'events' (rclpy.experimental.EventsExecutor);
    default from $SIL_EXECUTOR, else 'single'. Measured with these wheels: EventsExecutor needs
    about half the CPU (a 50 Hz image talker: ~0.27 s vs ~0.5 s CPU per 10 s) and handles
    timers, subscriptions and sim time, but it is experimental and its spin() never returns (it
    holds the GIL, so not even SIGINT gets through); run_node therefore loops on spin_once."""
    kind = kind or os.environ.get("SIL_EXECUTOR", "single")
    if kind == "events":
        from rclpy.experimental import EventsExecutor
        return EventsExecutor()
    if kind == "single":
        return SingleThreadedExecutor()
    raise ValueError(f"executor must be 'events' or 'single', got {kind!r}")


class CallbackErrors:
    """Reports the exceptions that escape a node's callbacks (its own or rclpy's, e.g. the
    /clock callback of its time source on a stamp it cannot represent), so that the node logs
    them and goes on instead of dying: a node that is respawned loses its history, and a bad
    message on a latched topic would crash it again on every start. The first exception from a
    place is logged with its traceback, repeats at most once per ``period_s`` with their count;
    the total is the ``callback_errors`` value of the node's /diagnostics."""

    def __init__(self, node, period_s: float = 5.0):
        self._node = node
        self._log = ThrottledLog(node, period_s)
        self.log = ThrottledLog(node)       # the node's other throttled warnings
        self._seen: set[str] = set()
        self.count = 0

    def report(self, exc: BaseException) -> None:
        import traceback
        self.count += 1
        tb = traceback.extract_tb(exc.__traceback__)
        where = f"{tb[-1].filename}:{tb[-1].lineno}" if tb else "?"
        key = f"{type(exc).__name__} at {where}"
        head = f"a callback raised {type(exc).__name__}: {exc} ({where}); the node goes on"
        if key not in self._seen:
            self._seen.add(key)
            head += "\n" + "".join(traceback.format_exception(exc)).rstrip()
        self._log.error(key, head)
        diag = getattr(self._node, "diag", None)
        if isinstance(diag, Diagnostics):
            diag.set_value("callback_errors", self.count)


#: spin gives up after this many spin_once calls in a row raised within one second.
HOT_FAILURES = 1000


def spin(exe, node, errors: CallbackErrors | None = None) -> None:
    """Run ``exe``'s callbacks until the context shuts down; an exception from a callback is
    reported (``CallbackErrors``) and the executor goes on. Shutdown (SIGINT, SIGTERM,
    ExternalShutdownException), KeyboardInterrupt and SystemExit still end it."""
    errors = errors or CallbackErrors(node)
    # The single-threaded executor's spin_once() without a timeout blocks in its own wait until
    # there is work, exactly like its spin(); a timeout would wake an idle node 10 times per
    # wall second, which at a low real-time factor is most of its CPU. EventsExecutor.spin()
    # of these wheels never returns, not even on SIGINT (measured), so it gets a timeout.
    timeout = None if isinstance(exe, SingleThreadedExecutor) else 0.1
    ctx = node.context
    failed_in_a_row, since = 0, 0.0
    while ctx.ok():
        try:
            exe.spin_once(timeout_sec=timeout)
            failed_in_a_row = 0
        except ExternalShutdownException:
            raise
        except Exception as e:  # noqa: BLE001 -- no callback may take the node down
            if not ctx.ok():
                raise    # a signal interrupted a take: run_node's clean stop
            # The executor itself failing (not a callback) fails again at once, forever: a
            # node spinning on that is better dead (exit 1, respawned) than hot and silent.
            now = time.monotonic()
            if failed_in_a_row == 0:
                since = now
            failed_in_a_row += 1
            if failed_in_a_row % HOT_FAILURES == 0:
                if now - since < 1.0:
                    raise
                since = now
            errors.report(e)
        report_rmw_error(errors.log)


def run_node(node_cls, args=None, executor: str | None = None, **node_kwargs) -> int:
    """Init rclpy, build ``node_cls(**node_kwargs)``, spin until SIGINT / SIGTERM / shutdown
    (``spin``: an exception from a callback is logged and the node goes on), clean up, and
    return the process exit code: 0 on a signal or a clean stop, 2 for a bad config
    (NodeConfigError), N for ``sys.exit(N)`` in a callback, 1 for any other error (logged with
    its traceback)."""
    # rclpy's own SIGINT handler shuts the context down (spin then raises
    # ExternalShutdownException) and then chains to the Python handler found at init. Python's
    # default raises KeyboardInterrupt at whatever bytecode runs next, even inside a __del__,
    # where it is printed as an ignored exception with a traceback (seen in CI). A no-op handler
    # installed first leaves the shutdown to rclpy alone.
    signal.signal(signal.SIGINT, lambda *_: None)
    # `kill -USR1 <pid>` prints every thread's stack: how a node that hangs is debugged.
    faulthandler.register(signal.SIGUSR1, all_threads=True)
    rclpy.init(args=sys.argv if args is None else args)
    node, code = None, 0
    prof = _start_profile()
    try:
        node = node_cls(**node_kwargs)
        exe = make_executor(executor)
        exe.add_node(node)
        spin(exe, node)
    except NodeConfigError:
        code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        code = 0
    except SystemExit as e:
        code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
    except Exception:  # noqa: BLE001 -- the one place a node's crash is reported
        if not rclpy.ok():
            # A signal shut the context down while the executor was taking a message: rclpy
            # then raises from inside spin_once (measured); that is a clean stop, not a crash.
            return _finish(node, 0, prof)
        import traceback
        text = traceback.format_exc()
        if node is not None:
            node.get_logger().fatal(f"node crashed:\n{text}")
        else:
            print(text, file=sys.stderr)
        code = 1
    return _finish(node, code, prof)


def _start_profile():
    """$SIL_PROFILE=DIR: cProfile the whole node, written to DIR/<node>.prof at exit (how the
    graph's CPU was found; `python -m pstats` reads it). Process CPU time, not wall time: on
    shared cores the wall clock mostly measures waiting for a core."""
    if not os.environ.get("SIL_PROFILE"):
        return None
    import cProfile
    import time
    prof = cProfile.Profile(time.process_time)
    prof.enable()
    return prof


def _finish(node, code: int, prof=None) -> int:
    if prof is not None:
        prof.disable()
        out = os.path.join(os.environ["SIL_PROFILE"],
                           f"{node.get_name() if node is not None else os.getpid()}.prof")
        os.makedirs(os.path.dirname(out), exist_ok=True)
        prof.dump_stats(out)
    if node is not None:
        try:
            node.destroy_node()
        except Exception:  # noqa: BLE001 -- shutting down anyway
            pass
    rclpy.try_shutdown()
    return code
