"""A shipped LEARNED primitive executed in the PyBullet world by the controller grasps the ball
(the linear stand-in's version of this is tests/test_controller_world.py)."""
from pathlib import Path

from dsp_primitives.controller import Controller, ControllerConfig, Status
from dsp_primitives.library import load_primitives, places_from_layout
from sim_bridge import assets
from sim_bridge.offline.bench_controller import run_symbol
from sim_bridge.scenario import Placement, Scenario
from sim_bridge.world import World

MODELS = Path(__file__).resolve().parents[1] / "models" / "primitives"


def test_learned_primitives_grasp_the_ball_in_the_world():
    cfg = ControllerConfig(home_q=assets.HOME_Q, cabinet_front_x=assets.CAB_FRONT)
    ctrl = Controller(load_primitives(MODELS), places_from_layout(), cfg)
    with World() as world:
        world.reset(Scenario(task="C", objects={"cup": Placement("front", 0.42, -0.15),
                                                "ball": Placement("front", 0.42, 0.08)}))
        out, _ = run_symbol(world, ctrl, "H")
        assert out.status is Status.DONE, out.message
        out, log = run_symbol(world, ctrl, "B")
        assert ("lift", "ball") in [(ph, held) for ph, held, _ in log], out.message
