"""The controller core driving the PyBullet world at 20 Hz: approach the ball, grasp it
physically, carry it over the cup and drop it in. Object poses come from the world's ground
truth here (the perception stand-in for this test); the controller's grasp state comes only
from the finger joints."""
import numpy as np
import pytest

from dsp_primitives.controller import Controller, ObjectObs, Status
from dsp_primitives.library import all_ds_names, places_from_layout
from sil_common import contract

World = pytest.importorskip("sim_bridge.world").World
from sim_bridge import goals  # noqa: E402
from sim_bridge.scenario import Placement, Scenario  # noqa: E402

STEPS = int(contract.PHYSICS_HZ / contract.CONTROL_HZ)


class LinearDS:
    def __init__(self, k=2.5, vmax=0.3):
        self.k, self.vmax = k, vmax

    def velocity(self, x):
        return -self.k * np.asarray(x)

    def step(self, x, dt):
        dx = np.asarray(x) * (np.exp(-self.k * dt) - 1.0)
        n = np.linalg.norm(dx)
        return x + (dx if n <= self.vmax * dt else dx * self.vmax * dt / n)


@pytest.fixture(scope="module")
def world():
    w = World()
    yield w
    w.close()


def execute(world, ctrl, symbol, max_s=25.0):
    ctrl.start(symbol)
    t0 = world.sim_time
    log = []
    while world.sim_time - t0 < max_s:
        now = world.sim_time
        objs = {n: ObjectObs(*world.object_pose(n), now, True) for n in world.object_names()}
        out = ctrl.step(now, world.joint_positions(), objs, joint_stamp=now)
        if out.q_target is not None:
            world.set_arm_joint_targets(out.q_target)
        if out.gripper is not None:
            world.set_gripper(out.gripper)
        log.append((out.phase, world.grasped_object()))
        if out.status not in (Status.RUNNING, Status.HOLD):
            return out, log
        world.step(STEPS)
    raise AssertionError(f"{symbol} still running after {max_s} s")


def test_primitives_grasp_the_ball_and_drop_it_into_the_cup(world):
    scenario = Scenario(task="C", objects={"cup": Placement("front", 0.42, -0.15),
                                           "ball": Placement("front", 0.42, 0.08)})
    world.reset(scenario)
    ctrl = Controller({n: LinearDS() for n in all_ds_names()}, places_from_layout())
    out, _ = execute(world, ctrl, "H")
    assert out.status is Status.DONE, out.message
    out, log = execute(world, ctrl, "C")
    assert out.status is Status.DONE, out.message
    # the world saw a physical grasp of the ball during the carry
    assert ("carry", "ball") in log
    world.step(120)
    assert goals.ball_in_cup(world)
    out, _ = execute(world, ctrl, "#")
    assert out.status is Status.DONE
