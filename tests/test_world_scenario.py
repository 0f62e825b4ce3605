"""Scenarios as data (validation, files, sampler) and goal predicates on constructed states."""
import json

import numpy as np
import pybullet as p
import pytest

from sil_common import contract, task_model
from sim_bridge import assets, goals
from sim_bridge.scenario import from_dict, load, sample_scenario
from sim_bridge.world import World


def manip(**kw):
    d = {"task": "ABCDEF", "door": "open", "objects": {
        "cup": {"region": "front", "x": 0.40, "y": -0.2}, "ball": {"region": "front", "x": 0.42,
                                                                    "y": 0.05}}}
    d.update(kw)
    return d


@pytest.mark.parametrize("change, message", [
    ({"task": "XYZ"}, "unknown task 'XYZ'"),
    ({"objects": {"cup": {"region": "front"}, "mug": {"region": "front"}}}, "unknown object 'mug'"),
    ({"objects": {"cup": {"region": "front"}}}, "lacks objects \\['ball'\\]"),
    ({"objects": {"cup": {"region": "front", "x": 0.9, "y": 0.0}, "ball": {"region": "front"}}},
     "outside region 'front'"),
    ({"objects": {"cup": {"region": "attic"}, "ball": {"region": "front"}}}, "region 'attic'"),
    ({"objects": {"cup": {"region": "front", "x": 0.40, "y": 0.0},
                  "ball": {"region": "front", "x": 0.42, "y": 0.02}}}, "'cup' and 'ball' overlap"),
    ({"task": "C", "objects": {"cup": {"region": "inside"}, "ball": {"region": "front"}}},
     "task C does not allow cup in region 'inside'"),
    ({"task": "ABC", "door": "closed", "objects": {"cup": {"region": "inside", "x": 0.68, "y": -0.15},
                                                   "ball": {"region": "inside", "x": 0.68, "y": 0.02}}},
     "starts with the door open"),
    ({"door": "ajar"}, "door 'ajar'"),
    ({"events": [{"at": 1.0, "move": "ball"}]}, "needs 'to'"),
    ({"events": [{"at": 1.0, "on_action": "C", "door": "open"}]}, "exactly one trigger"),
    ({"colour": "red"}, "unknown keys \\['colour'\\]"),
    ({"events": [{"at": 1.0, "when_out": ["cup"], "door": "open"}]}, "needs an 'on_action'"),
    ({"events": [{"on_action": "*", "when_out": "cup", "door": "open"}]}, "names only cup"),
    ({"events": [{"on_action": "Q", "door": "open"}]}, "not a symbol or"),
])
def test_bad_scenarios_are_rejected_with_clear_messages(change, message):
    with pytest.raises(ValueError, match=message):
        from_dict(manip(**change))


def test_scenario_files_round_trip_and_bad_files_are_clear(tmp_path):
    sc = from_dict(manip(events=[{"on_action": "C", "move": "ball",
                                  "to": {"region": "inside", "x": 0.68, "y": 0.0}},
                                 {"at": 2.5, "door": "closed"}]))
    f = tmp_path / "s.json"
    f.write_text(json.dumps(sc.to_dict()))
    assert load(f) == sc
    y = tmp_path / "s.yaml"
    y.write_text("task: C\nseed: 4\nobjects:\n  cup: {region: front}\n  ball: {region: front}\n")
    a, b = load(y), load(y)
    assert a == b and a.objects["cup"].region == "front"     # sampled from the seed
    (tmp_path / "bad.yaml").write_text("task: [C\n")
    with pytest.raises(ValueError, match="not valid yaml"):
        load(tmp_path / "bad.yaml")
    with pytest.raises(ValueError, match="does not exist"):
        load(tmp_path / "missing.json")


@pytest.mark.parametrize("task", contract.ALL_TASKS)
def test_sampler_draws_valid_scenes_whose_goal_does_not_hold(task):
    rng = np.random.default_rng(7)
    regions, doors = set(), set()
    for _ in range(40):
        sc = sample_scenario(task, rng)
        assert from_dict(sc.to_dict()) is not None        # passes validation again
        state = task_model.state_from_scenario(sc.to_dict())
        assert not task_model.goal_reached(task, state)
        assert task_model.valid_orders(task, state)
        regions |= {pl.region for pl in sc.objects.values()}
        doors.add(sc.door)
    expect = {"C": {"front"}, "ABC": {"inside"}, "ABCD": {"inside"},
              "ABCDEF": {"front", "inside"}, "BLOCKS": {"table"}}[task]
    assert regions == expect
    assert doors == ({"open", "closed"} if task == "ABCDEF" else {"open"})


@pytest.fixture(scope="module")
def world():
    w = World()
    yield w
    w.close()


def put(world, name, pos, yaw=0.0):
    body, _ = world._target(name)
    p.resetBasePositionAndOrientation(body, pos, p.getQuaternionFromEuler((0, 0, yaw)),
                                      physicsClientId=world.cid)


def test_manipulation_goal_predicates_on_constructed_states(world):
    world.reset(from_dict(manip(door="closed")))
    assert not goals.ball_in_cup(world) and goals.door_closed(world)
    assert not goals.goal_reached("C", world)
    put(world, "cup", (0.68, -0.1, 0.0))
    put(world, "ball", (0.68, -0.1, assets.CUP_WALL + assets.BALL_RADIUS + 0.001))
    world.step(60)
    assert goals.ball_in_cup(world) and goals.cup_in_cabinet(world)
    assert goals.object_inside_cabinet(world, "ball")
    assert goals.goal_reached("ABCDEF", world) and goals.goal_reached("ABCD", world)
    assert not goals.goal_reached("ABC", world)          # ABC wants the cup outside
    world.reset(from_dict(manip(door="open")))
    put(world, "cup", (0.68, -0.1, 0.0))
    put(world, "ball", (0.68, -0.1, assets.CUP_WALL + assets.BALL_RADIUS + 0.001))
    world.step(10)
    assert goals.goal_reached("ABCD", world) and not goals.goal_reached("ABCDEF", world)
    put(world, "ball", (0.68, 0.0, assets.BALL_RADIUS))  # beside the cup: not in it
    world.step(10)
    assert not goals.ball_in_cup(world)


def test_block_goal_predicates_on_constructed_states(world):
    world.reset(sample_scenario("BLOCKS", np.random.default_rng(3)))
    assert not goals.goal_reached("BLOCKS", world)
    h = assets.BLOCK_HEIGHT
    spots = {"yellow": (0.45, -0.2, h / 2), "green": (0.45, -0.2, 1.5 * h + 0.001),
             "red": (0.45, 0.15, h / 2), "pink": (0.45, 0.15, 1.5 * h + 0.001),
             "blue": (0.6, 0.0, h / 2)}
    for c, pos in spots.items():
        put(world, f"block_{c}", pos)
    world.step(60)
    assert goals.stacked(world, "Y", "G") and goals.stacked(world, "R", "P")
    assert goals.alone(world, "B") and goals.goal_reached("BLOCKS", world)
    put(world, "block_blue", (0.45, -0.2, 2.5 * h + 0.002))  # blue on the yellow stack
    world.step(60)
    assert not goals.alone(world, "B") and not goals.goal_reached("BLOCKS", world)
    put(world, "block_green", (0.6, 0.0, h / 2))            # green off yellow
    world.step(30)
    assert not goals.stacked(world, "Y", "G")


def test_events_fire_at_their_time_and_at_their_action(world):
    sc = from_dict(manip(events=[{"at": 0.2, "door": "closed"},
                                 {"on_action": "C", "move": "ball",
                                  "to": {"region": "inside", "x": 0.68, "y": 0.0}}]))
    world.reset(sc)
    world.step(24)
    assert world.door_position() > assets.DOOR_TRAVEL - 0.01     # not yet
    world.step(36)
    assert goals.door_closed(world)
    world.notify_action_started("A")
    assert not goals.object_inside_cabinet(world, "ball")
    world.notify_action_started("C")
    world.step(5)
    assert goals.object_inside_cabinet(world, "ball")


def test_a_full_open_command_releases_even_with_the_fingers_jammed_open(world, monkeypatch):
    released = []
    monkeypatch.setattr(world, "_release", lambda: released.append(1))
    monkeypatch.setattr(world, "gripper_width", lambda: contract.GRIPPER_MAX_WIDTH - 0.0005)
    monkeypatch.setattr(world, "_grasp", ("block_pink", 0))
    world.set_gripper(contract.GRIPPER_MAX_WIDTH - 0.001)      # slightly wider, not open: held
    assert released == []
    world.set_gripper(contract.GRIPPER_MAX_WIDTH)              # open: let go
    assert released == [1]


def test_a_when_out_event_waits_for_the_objects_to_be_out_of_the_cabinet(world):
    # the door-shut perturbation: any action start fires it, but only once cup and ball are out
    sc = from_dict(manip(door="open", objects={"cup": {"region": "inside", "x": 0.68, "y": -0.15},
                                               "ball": {"region": "inside", "x": 0.68, "y": 0.02}},
                         events=[{"on_action": "*", "when_out": ["cup", "ball"],
                                  "door": "closed"}]))
    world.reset(sc)
    world.notify_action_started("H")
    world.step(30)
    assert not goals.door_closed(world) and world.fired_events == []
    put(world, "cup", (0.45, -0.1, assets.REST_Z["cup"]))
    world.notify_action_started("C")                      # the ball is still inside
    world.step(30)
    assert not goals.door_closed(world)
    put(world, "ball", (0.45, 0.1, assets.REST_Z["ball"]))
    world.notify_action_started("G")
    world.step(30)
    assert goals.door_closed(world) and len(world.fired_events) == 1


def test_every_region_corner_and_the_handle_are_reachable_top_down():
    from dsp_primitives.kinematics import PandaKinematics
    from sim_bridge.demonstrator import top_rotation
    kin = PandaKinematics()
    R = top_rotation(np.pi / 2)
    for name, box in assets.REGIONS.items():
        for x in box.x:
            for y in box.y:
                assert kin.reachable((x, y, assets.BALL_RADIUS), R), (name, x, y)
    for q in (0.0, assets.DOOR_TRAVEL):
        y = assets.DOOR_Y_CLOSED + assets.HANDLE_DY + q
        assert kin.reachable((assets.HANDLE_GRASP_X, y, assets.HANDLE_Z), R), q
