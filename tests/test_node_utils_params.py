"""Parameters from config dataclasses, diagnostics, QoS mapping, and the standard main's exit
codes. In-process nodes use their own rclpy Context on a private domain."""
import signal
import subprocess
import sys
import time
from dataclasses import dataclass

import numpy as np
import pytest
import rclpy
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy

from sensor_msgs.msg import Image

from ros_fixtures.graph import FIXTURES, REPO, ros_env, unique_domain_id
from sil_common.msg_convert import array_to_image
from sil_common.contract import QOS_LATCHED, QOS_SENSOR
from sil_common.node_utils import (OK, WARN, Diagnostics, NodeConfigError, contract_publisher,
                                   contract_subscription, declare_params_from_dataclass)
from sil_common.ros_qos import compatible_subscription_qos, describe_qos, to_qos_profile, topic_qos


@dataclass(frozen=True)
class Inner:
    gain: float = 1.5


@dataclass(frozen=True)
class Cfg:
    rate: float = 2          # an int default on a float field must still declare a double
    name: str = "x"
    flag: bool = False
    joints: tuple[str, ...] = ()
    weights: tuple[float, ...] = (1.0, 2.0)
    inner: Inner = Inner()

    def __post_init__(self):
        if self.rate <= 0:
            raise ValueError(f"rate must be > 0, got {self.rate}")


@pytest.fixture
def make_node(request):
    made = []

    def make(*params):
        ctx = rclpy.Context()
        args = ["x", "--ros-args"] + [a for p in params for a in ("-p", p)]
        rclpy.init(context=ctx, args=args, domain_id=unique_domain_id(request.node.name))
        node = Node("cfg_test", context=ctx, enable_rosout=False)
        made.append((node, ctx))
        return node

    yield make
    for node, ctx in made:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


def test_defaults_overrides_arrays_and_nested(make_node):
    cfg = declare_params_from_dataclass(make_node(), Cfg)
    assert cfg == Cfg(rate=2.0) and isinstance(cfg.rate, float)
    node = make_node("rate:=4.5", "name:=abc", "flag:=true", "joints:=[a,b]",
                     "weights:=[3.0]", "inner.gain:=0.25")
    cfg = declare_params_from_dataclass(node, Cfg)
    assert cfg == Cfg(4.5, "abc", True, ("a", "b"), (3.0,), Inner(0.25))
    assert node.get_parameter("inner.gain").value == 0.25


def test_a_nested_default_instance_gives_its_own_defaults(make_node):
    @dataclass(frozen=True)
    class Outer:
        quiet: Inner = Inner(0.0)      # not the class's 1.5
    node = make_node()
    assert declare_params_from_dataclass(node, Outer) == Outer(Inner(0.0))
    assert node.get_parameter("quiet.gain").value == 0.0
    assert declare_params_from_dataclass(make_node("quiet.gain:=2.5"), Outer) == Outer(Inner(2.5))


def test_predictor_parameters_nest_the_flicker_and_mask_configs(make_node):
    from symbol_predictor.masking import MaskConfig
    from symbol_predictor.postprocess import FlickerConfig
    from symbol_predictor.symbol_predictor_node import PredictorNodeConfig
    node = make_node()
    cfg = declare_params_from_dataclass(node, PredictorNodeConfig)
    assert cfg.flicker == FlickerConfig(min_len=0) and not cfg.flicker.enabled
    assert cfg.mask == MaskConfig()
    assert node.get_parameter("flicker.min_len").value == 0
    assert node.get_parameter("mask.idle_no_action_s").value == MaskConfig().idle_no_action_s
    cfg = declare_params_from_dataclass(make_node(
        "flicker.min_len:=1", "flicker.feed_decoder:=true", "flicker.start_threshold:=0.98",
        "mask.mask_all_done:=true", "mask.idle_no_action_s:=0.0"), PredictorNodeConfig)
    assert cfg.flicker == FlickerConfig(0.5, 1, True, start_threshold=0.98)
    assert cfg.mask == MaskConfig(mask_all_done=True, idle_no_action_s=0.0)
    with pytest.raises(NodeConfigError, match="FlickerConfig.return_window"):
        declare_params_from_dataclass(make_node("flicker.return_window:=-2"), PredictorNodeConfig)


def test_wrong_type_and_invalid_value_raise_config_error(make_node):
    with pytest.raises(NodeConfigError, match=r"parameter 'rate'.*decimal point: 2.0"):
        declare_params_from_dataclass(make_node("rate:=3"), Cfg)
    with pytest.raises(NodeConfigError, match=r"invalid Cfg from parameters: rate must be > 0, "
                                              r"got -1.0"):
        declare_params_from_dataclass(make_node("rate:=-1.0"), Cfg)

    @dataclass(frozen=True)
    class Bad:
        x: dict = None
    with pytest.raises(TypeError, match="cannot be a ROS parameter"):
        declare_params_from_dataclass(make_node(), Bad)


def test_diagnostics_levels(make_node):
    node = make_node()
    diag = Diagnostics(node, expected_rate_hz=10.0, max_input_age_s=0.5)
    st = diag.status()
    assert st.level == bytes([WARN])
    assert "no input yet" in st.message and "rate 0.00 Hz" in st.message
    now = node.get_clock().now().nanoseconds
    diag.input(now)
    for i in range(5):  # 10 Hz worth of ticks, stamped by hand through the meter
        diag._rate.tick(now * 1e-9 - 0.4 + 0.1 * i)
    assert diag.latency_from(now - 20_000_000) == pytest.approx(0.02, abs=0.01)
    st = diag.status()
    values = {kv.key: kv.value for kv in st.values}
    assert st.level == bytes([OK]), st.message
    assert float(values["rate_hz"]) == pytest.approx(10.0, rel=1e-3)
    assert 15.0 < float(values["latency_median_ms"]) < 40.0
    diag.set_status(2, "camera unplugged")
    st = diag.status()
    assert st.level == bytes([2]) and st.message.startswith("camera unplugged")
    with pytest.raises(ValueError, match="diagnostic level"):
        diag.set_status(7)


def test_qos_mapping():
    q = to_qos_profile(QOS_SENSOR)
    assert q.reliability == ReliabilityPolicy.BEST_EFFORT and q.depth == 5
    assert to_qos_profile(QOS_LATCHED).durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert describe_qos(topic_qos("joint_states")) == "reliable, volatile, keep_last(10)"
    with pytest.raises(ValueError, match="unknown contract topic 'nope'"):
        topic_qos("nope")
    mixed = compatible_subscription_qos([to_qos_profile(QOS_SENSOR), to_qos_profile(QOS_LATCHED)])
    assert mixed.reliability == ReliabilityPolicy.BEST_EFFORT
    assert compatible_subscription_qos([to_qos_profile(QOS_LATCHED)]).durability == \
        DurabilityPolicy.TRANSIENT_LOCAL


def test_contract_topic_helpers(make_node):
    node = make_node()
    pub = contract_publisher(node, "color_image")
    assert pub.topic_name == "/camera/color/image_raw" and pub.msg_type is Image
    sub = contract_subscription(node, "joint_states", lambda m: None)
    assert sub.topic_name == "/joint_states"
    assert sub.qos_profile.reliability == ReliabilityPolicy.RELIABLE
    with pytest.raises(ValueError, match="unknown contract topic 'camera'"):
        contract_publisher(node, "camera")


@pytest.mark.ros
@pytest.mark.parametrize("param,message", [
    ("rate_hz:=-1.0", "rate_hz must be in (0, 1000], got -1.0"),
    ("rate_hz:=2", "decimal point"),
])
def test_node_with_bad_config_exits_2_with_clear_log(request, param, message):
    d = unique_domain_id(request.node.name)
    r = subprocess.run([sys.executable, str(FIXTURES / "talker.py"), "--ros-args", "-p", param],
                       capture_output=True, text=True, timeout=60, env=ros_env(d), cwd=REPO)
    assert r.returncode == 2, r.stdout + r.stderr
    assert message in r.stderr and "Traceback" not in r.stderr


def test_core_modules_do_not_import_rclpy():
    code = ("import sys, sil_common.msg_convert, sil_tools.launcher, sil_tools.recorder, "
            "sil_common.rate_stats; print('rclpy' in sys.modules)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.stdout.strip() == "False", r.stderr


@pytest.mark.ros
@pytest.mark.parametrize("executor", ["single", "events"])
def test_node_drops_malformed_images_and_stops_cleanly_on_sigterm(request, executor):
    """The listener logs and drops bad images instead of dying; SIGTERM ends it with exit 0."""
    d = unique_domain_id(request.node.name)
    proc = subprocess.Popen([sys.executable, str(FIXTURES / "listener.py")],
                            env={**ros_env(d), "SIL_EXECUTOR": executor},
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=d)
    node = Node("bad_publisher", context=ctx, enable_rosout=False)
    try:
        pub = node.create_publisher(Image, "/demo/image", to_qos_profile(QOS_SENSOR))
        bad = array_to_image(np.zeros((4, 5, 3), np.uint8), "rgb8")
        bad.step = 7
        end = time.monotonic() + 30
        while time.monotonic() < end and pub.get_subscription_count() == 0:
            time.sleep(0.05)
        for _ in range(20):
            pub.publish(bad)
            time.sleep(0.05)
        time.sleep(0.5)
        assert proc.poll() is None  # still running after 20 malformed images
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        proc.send_signal(signal.SIGTERM)
        out = proc.communicate(timeout=30)[0]
    assert proc.returncode == 0 and "Traceback" not in out, out
    assert "dropped image: Image.step=7 is smaller than width*channels*bytes=5*3*1=15" in out


def test_set_parameters_refuses_changes_the_frozen_config_would_ignore(make_node):
    from rclpy.parameter import Parameter

    from symbol_predictor.symbol_predictor_node import PredictorNodeConfig
    node = make_node("rate:=4.5")
    cfg = declare_params_from_dataclass(node, Cfg)
    pred = make_node()
    declare_params_from_dataclass(pred, PredictorNodeConfig)
    refused = {"model_path": pred.set_parameters([Parameter("model_path", value="/etc/passwd")]),
               "task": pred.set_parameters([Parameter("task", value="NOPE")]),
               "rate": node.set_parameters([Parameter("rate", value=float("nan"))]),
               "inner.gain": node.set_parameters([Parameter("inner.gain", value=0.5)]),
               "weights": node.set_parameters([Parameter("weights", value=[1.0])])}
    for name, (r,) in refused.items():
        assert not r.successful and r.reason == \
            f"{name} is read at start; restart the node with the new value", (name, r)
    (r,) = node.set_parameters([Parameter("", value=1.0)])
    assert not r.successful and r.reason == "a parameter name must not be empty"
    assert not node.has_parameter("")
    # Its current value changes nothing, so it is accepted (a reloaded parameter file).
    results = node.set_parameters([Parameter("rate", value=4.5),
                                   Parameter("weights", value=[1.0, 2.0])])
    assert all(r.successful for r in results), results
    assert node.get_parameter("rate").value == 4.5 == cfg.rate
    assert pred.get_parameter("task").value == "C"
    # A parameter declared later (a second config on the same node) is not refused.
    @dataclass(frozen=True)
    class Later:
        extra: int = 3
    assert declare_params_from_dataclass(node, Later) == Later(3)
