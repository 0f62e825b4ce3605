"""The one contract module: symbol tables, tasks, topic names, QoS, frame ids.

Everything that two parts of the system must agree on lives here and nowhere else
(as lerobot keeps its ``constants.py``). It is plain Python: no rclpy import, so cores and
their tests can use it; ``sil_common.ros_qos`` turns the QoS descriptions into rclpy profiles.

Symbol tables follow the paper's Table 4 (docs/design.md). The blocks table in the paper
numbers its symbols 0,1,3,3,4,5, a typo: we use 0..5.
"""
from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType

# ----------------------------------------------------------------------------------------------
# Symbols
# ----------------------------------------------------------------------------------------------

#: Manipulation symbols; the index is the paper's action integer.
MANIP_SYMBOLS: tuple[str, ...] = ("A", "B", "C", "D", "E", "F", "G", "H", "I", "J", "_", "#")
MANIP_MEANING = MappingProxyType({
    "A": "move cup",
    "B": "move ball",
    "C": "move ball into cup",
    "D": "move ball and cup",
    "E": "open door",
    "F": "close door",
    "G": "approach cup",
    "H": "approach ball",
    "I": "approach to open",
    "J": "approach to close",
    "_": "no action",
    "#": "terminal / done",
})

#: Block-stacking symbols (instance symbols, one per block colour); index 0..5.
BLOCK_SYMBOLS: tuple[str, ...] = ("B", "R", "Y", "G", "P", "_")
BLOCK_MEANING = MappingProxyType({
    "B": "move blue",
    "R": "move red",
    "Y": "move yellow",
    "G": "move green",
    "P": "move pink",
    "_": "no action",
})
BLOCK_COLOURS = MappingProxyType({"B": "blue", "R": "red", "Y": "yellow", "G": "green", "P": "pink"})

NO_ACTION = "_"
TERMINAL = "#"

#: The approach symbol that precedes each manipulation action in a demonstration: the arm
#: reaches the object (or the door handle) under the approach symbol, then the action's own
#: symbol covers grasp, carry and release.
APPROACH_OF = MappingProxyType({
    "A": "G",  # move cup: approach cup
    "B": "H",  # move ball: approach ball
    "C": "H",  # move ball into cup: approach ball
    "D": "G",  # move ball and cup: approach cup
    "E": "I",  # open door: approach to open
    "F": "J",  # close door: approach to close
})
ACTIONS: tuple[str, ...] = ("A", "B", "C", "D", "E", "F")
APPROACHES: tuple[str, ...] = ("G", "H", "I", "J")


@dataclass(frozen=True)
class SymbolTable:
    """An ordered symbol alphabet with lookups both ways."""

    name: str
    symbols: tuple[str, ...]

    def __post_init__(self) -> None:
        if len(set(self.symbols)) != len(self.symbols):
            raise ValueError(f"symbol table {self.name!r} has duplicate symbols: {self.symbols}")

    def __len__(self) -> int:
        return len(self.symbols)

    def index(self, symbol: str) -> int:
        try:
            return self.symbols.index(symbol)
        except ValueError:
            raise ValueError(
                f"unknown symbol {symbol!r} for table {self.name!r}; expected one of "
                f"{''.join(self.symbols)}") from None

    def symbol(self, index: int) -> str:
        if not 0 <= int(index) < len(self.symbols):
            raise ValueError(f"symbol index {index} out of range for table {self.name!r} "
                             f"(0..{len(self.symbols) - 1})")
        return self.symbols[int(index)]

    def encode(self, symbols: str | list[str]) -> list[int]:
        return [self.index(s) for s in symbols]

    def decode(self, indices) -> str:
        return "".join(self.symbol(i) for i in indices)


MANIP_TABLE = SymbolTable("manipulation", MANIP_SYMBOLS)
BLOCK_TABLE = SymbolTable("blocks", BLOCK_SYMBOLS)

# ----------------------------------------------------------------------------------------------
# Tasks
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TaskSpec:
    """A task: its symbol table, the actions it may use, and what it starts from.

    ``initial`` names the allowed initial scene families (see sim_bridge.scenario):
    ``outside`` = object in front of the cabinet, ``inside`` = in the cabinet.
    """

    name: str
    table: SymbolTable
    actions: tuple[str, ...]
    description: str
    goal: str


TASKS = MappingProxyType({
    "C": TaskSpec(
        "C", MANIP_TABLE, ("C",),
        "cup and ball stand in front of the cabinet; put the ball into the cup",
        "ball in cup"),
    "ABC": TaskSpec(
        "ABC", MANIP_TABLE, ("A", "B", "C"),
        "door open, cup and ball inside; move both out (either first), then ball into cup",
        "ball in cup, cup outside the cabinet"),
    "ABCD": TaskSpec(
        "ABCD", MANIP_TABLE, ("A", "B", "C", "D"),
        "as ABC, then move the cup with the ball back into the cabinet",
        "ball in cup, cup in cabinet"),
    "ABCDEF": TaskSpec(
        "ABCDEF", MANIP_TABLE, ("A", "B", "C", "D", "E", "F"),
        "as ABCD with the door to open first and to close last; initial scenes vary "
        "(door open or closed, each object inside or outside); the plan skips what is done",
        "ball in cup, cup in cabinet, door closed"),
    "BLOCKS": TaskSpec(
        "BLOCKS", BLOCK_TABLE, ("B", "R", "Y", "G", "P"),
        "five blocks placed at random on the table; build two stacks and one single block",
        "yellow under green, red under pink, blue alone"),
})
MANIP_TASKS: tuple[str, ...] = ("C", "ABC", "ABCD", "ABCDEF")
ALL_TASKS: tuple[str, ...] = MANIP_TASKS + ("BLOCKS",)

#: Block precedence (paper section 4): green needs yellow placed first, pink needs red;
#: blue any time.
BLOCK_PRECEDENCE = MappingProxyType({"G": ("Y",), "P": ("R",), "B": (), "Y": (), "R": ()})
#: Block stacks of the goal: (bottom, top) pairs, and the block that stands alone.
BLOCK_STACKS: tuple[tuple[str, str], ...] = (("Y", "G"), ("R", "P"))
BLOCK_ALONE = "B"


def task_spec(name: str) -> TaskSpec:
    try:
        return TASKS[name]
    except KeyError:
        raise ValueError(f"unknown task {name!r}; expected one of {', '.join(ALL_TASKS)}") from None


def symbol_table_for(task: str) -> SymbolTable:
    return task_spec(task).table


# ----------------------------------------------------------------------------------------------
# Robot, frames, rates
# ----------------------------------------------------------------------------------------------

BASE_FRAME = "panda_link0"          # robot base frame; every object pose is expressed in it
EE_FRAME = "panda_grasptarget"      # the tool point between the fingertips
CAMERA_FRAME = "camera_color_optical_frame"  # x right, y down, z forward (REP 103 optical)

#: The camera images' size (colour, depth and camera_info alike), checked on arrival
#: (``msg_convert.check_camera_message``). The embedding CNNs learnt from 128 x 128 frames of
#: the head camera (resized to their ``input_size`` the way they were in training) and
#: perception's pixel thresholds were tuned at it; another size would be resized silently
#: into a picture the CNN never saw (a 640 x 480 frame squashed square, a 1 x 1 frame blown
#: up). A camera of another resolution is resized (and its ``k`` scaled) before it publishes.
CAMERA_WIDTH = 128
CAMERA_HEIGHT = 128

ARM_JOINTS: tuple[str, ...] = tuple(f"panda_joint{i}" for i in range(1, 8))
FINGER_JOINTS: tuple[str, ...] = ("panda_finger_joint1", "panda_finger_joint2")
GRIPPER_MAX_WIDTH = 0.08            # metres between the fingers when fully open
#: Franka Emika Panda datasheet joint velocity limits (rad/s), panda_joint1..7: what the
#: controller's IK stays within and what an arm driver caps the joints at.
ARM_VELOCITY_LIMITS: tuple[float, ...] = (2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61)

PHYSICS_HZ = 240.0
CAMERA_HZ = 10.0
SYMBOL_HZ = 2.0
CONTROL_HZ = 20.0

#: How far a message's stamp may lie ahead of the receiving node's clock and still be used
#: (``msg_convert.check_stamp``). In simulation a joint state goes out just before the /clock
#: message of its tick and so leads a node's clock by up to one clock period (50 ms); another
#: period covers a /clock message lost (best effort), and two more the offset of a real driver
#: whose clock is synchronised by NTP / PTP. Beyond this a stamp is from the future: dropped.
STAMP_FUTURE_TOLERANCE_S = 0.2
#: The oldest a camera-derived message (a frame, its embedding, object poses, a stamped symbol)
#: or the predictor's joint state may be when it arrives. The deepest queue of the graph,
#: /embedding's 20 frames, holds 2 s of camera time, and the controller holds on poses older than
#: its ``max_input_age_s`` (1 s) anyway; a stamp older still is a bad stamp, not a slow graph,
#: and taken as the newest input it would reset the consumers' history (stamps going back mean a
#: world reset to them). The controller judges its own inputs against ``max_input_age_s``.
STAMP_MAX_AGE_S = 5.0

#: Objects perception reports and the controller targets.
MANIP_OBJECTS: tuple[str, ...] = ("cup", "ball", "handle")
BLOCK_OBJECTS: tuple[str, ...] = tuple(f"block_{c}" for c in BLOCK_COLOURS.values())

# ----------------------------------------------------------------------------------------------
# Topics and QoS (refined by the graph issue; docs/interfaces.md describes them)
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class QoS:
    """A QoS profile described without rclpy (see sil_common.ros_qos)."""

    reliability: str = "reliable"   # "reliable" | "best_effort"
    durability: str = "volatile"    # "volatile" | "transient_local"
    depth: int = 10

    def __post_init__(self) -> None:
        if self.reliability not in ("reliable", "best_effort"):
            raise ValueError(f"bad reliability {self.reliability!r}")
        if self.durability not in ("volatile", "transient_local"):
            raise ValueError(f"bad durability {self.durability!r}")
        if self.depth < 1:
            raise ValueError(f"QoS depth must be >= 1, got {self.depth}")


QOS_SENSOR = QoS("best_effort", "volatile", 5)     # camera streams (REP 2003 sensor data)
QOS_RELIABLE = QoS("reliable", "volatile", 10)     # commands, joint states, symbols
QOS_LATCHED = QoS("reliable", "transient_local", 1)  # state that late joiners need


@dataclass(frozen=True)
class Topic:
    name: str
    type: str       # ROS interface name, e.g. "sensor_msgs/msg/Image"
    qos: QoS
    rate_hz: float | None = None


TOPICS = MappingProxyType({
    "clock": Topic("/clock", "rosgraph_msgs/msg/Clock", QoS("best_effort", "volatile", 1)),
    "joint_states": Topic("/joint_states", "sensor_msgs/msg/JointState", QOS_RELIABLE, 60.0),
    "joint_trajectory": Topic("/arm_controller/joint_trajectory",
                              "trajectory_msgs/msg/JointTrajectory", QOS_RELIABLE, CONTROL_HZ),
    "gripper_command": Topic("/gripper_controller/command", "std_msgs/msg/Float64",
                             QOS_RELIABLE),
    "color_image": Topic("/camera/color/image_raw", "sensor_msgs/msg/Image", QOS_SENSOR,
                         CAMERA_HZ),
    "color_info": Topic("/camera/color/camera_info", "sensor_msgs/msg/CameraInfo", QOS_SENSOR,
                        CAMERA_HZ),
    "depth_image": Topic("/camera/depth/image_raw", "sensor_msgs/msg/Image", QOS_SENSOR,
                         CAMERA_HZ),
    "diagnostics": Topic("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", QOS_RELIABLE,
                         1.0),
    # The node graph (docs/interfaces.md describes every one of these).
    "object_poses": Topic("/perception/object_poses", "geometry_msgs/msg/PoseArray",
                          QOS_RELIABLE, CAMERA_HZ),
    "embedding": Topic("/embedding", "sensor_msgs/msg/Image", QoS("reliable", "volatile", 20),
                       CAMERA_HZ),
    "symbol": Topic("/symbol_predictor/symbol", "std_msgs/msg/String", QOS_RELIABLE, SYMBOL_HZ),
    "symbol_stamped": Topic("/symbol_predictor/symbol_stamped", "std_msgs/msg/Header",
                            QOS_RELIABLE, SYMBOL_HZ),
    "queue_state": Topic("/action_queue/state", "std_msgs/msg/String", QOS_LATCHED),
    "queue_force": Topic("/action_queue/force", "std_msgs/msg/String", QOS_RELIABLE),
    "controller_state": Topic("/dsp_controller/state", "std_msgs/msg/String", QOS_LATCHED),
    # stamp = the tick's time, every tick; the simulator's lockstep waits for it (sim only)
    "controller_tick": Topic("/dsp_controller/tick", "std_msgs/msg/Header", QOS_RELIABLE,
                             CONTROL_HZ),
    "sim_goal_status": Topic("/sim/goal_status", "std_msgs/msg/String", QOS_LATCHED, 1.0),
    # Teleoperation (docs/your_robot.md): what an operator's device publishes. The twist is the
    # tool point's velocity in BASE_FRAME (m/s, rad/s), as SpaceMouse and joystick drivers
    # publish it; the gripper command is True = close, False = open.
    "teleop_twist": Topic("/teleop/twist", "geometry_msgs/msg/Twist", QOS_RELIABLE),
    "teleop_gripper": Topic("/teleop/gripper", "std_msgs/msg/Bool", QOS_RELIABLE),
    "teleop_state": Topic("/teleop/state", "std_msgs/msg/String", QOS_LATCHED),
})

#: Limits on the JSON carried by std_msgs/String topics (``controller_state``, ``queue_state``,
#: ``sim_goal_status``), checked before decoding (``msg_convert.decode_json``). The graph's own
#: payloads are about 1 KB and at most 4 levels deep; Python's decoder recurses once per level
#: and dies with RecursionError near 1000, which one message must not be able to reach.
JSON_MAX_CHARS = 65536
JSON_MAX_DEPTH = 16

#: Objects in the order of the poses in ``object_poses`` (a PoseArray); a not-visible object's
#: pose is all NaN. The order never changes, so no names travel with the poses.
PERCEIVED_OBJECTS: tuple[str, ...] = MANIP_OBJECTS + BLOCK_OBJECTS


@dataclass(frozen=True)
class Service:
    name: str
    type: str       # ROS interface name, e.g. "std_srvs/srv/Trigger"


SERVICES = MappingProxyType({
    # success + message=symbol; success false + message "" when nothing is queued
    "next_action": Service("/action_queue/next", "std_srvs/srv/Trigger"),
    "queue_clear": Service("/action_queue/clear", "std_srvs/srv/Trigger"),
    "sim_reset": Service("/sim/reset", "std_srvs/srv/Trigger"),      # sim-only
})
