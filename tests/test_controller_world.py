"""The controller core driving the PyBullet world at 20 Hz: approach the ball, grasp it
physically, carry it over the cup and drop it in. Object poses come from the world's ground
truth here (the perception stand-in for this test); the controller's grasp state comes only
from the finger joints."""
import pytest

from dsp_primitives.controller import Controller, LinearDS, Status
from dsp_primitives.library import all_ds_names, places_from_layout
from sim_bridge import assets, goals
from sim_bridge.offline.bench_controller import run_symbol
from sim_bridge.scenario import Placement, Scenario
from sim_bridge.world import World


@pytest.fixture(scope="module")
def world():
    w = World()
    yield w
    w.close()


def test_primitives_grasp_the_ball_and_drop_it_into_the_cup(world):
    scenario = Scenario(task="C", objects={"cup": Placement("front", 0.42, -0.15),
                                           "ball": Placement("front", 0.42, 0.08)})
    world.reset(scenario)
    ctrl = Controller({n: LinearDS() for n in all_ds_names()}, places_from_layout())
    out, _ = run_symbol(world, ctrl, "H")
    assert out.status is Status.DONE, out.message
    out, log = run_symbol(world, ctrl, "C")
    assert out.status is Status.DONE, out.message
    # the world saw a physical grasp of the ball during the carry
    assert ("carry", "ball") in [(ph, held) for ph, held, _ in log]
    world.step(120)
    assert goals.ball_in_cup(world)
    out, _ = run_symbol(world, ctrl, "#")
    assert out.status is Status.DONE


def test_door_opened_by_its_handle(world):
    scenario = Scenario(task="ABCDEF", door="closed",
                        objects={"cup": Placement("front", 0.42, -0.15),
                                 "ball": Placement("front", 0.42, 0.08)})
    world.reset(scenario)
    ctrl = Controller({n: LinearDS() for n in all_ds_names()}, places_from_layout())
    assert run_symbol(world, ctrl, "I")[0].status is Status.DONE
    out, log = run_symbol(world, ctrl, "E")
    assert out.status is Status.DONE, out.message
    assert ("slide", "handle") in [(ph, held) for ph, held, _ in log]
    assert world.door_position() > 0.9 * assets.DOOR_TRAVEL
