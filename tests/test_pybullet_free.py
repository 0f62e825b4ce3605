"""What runs in the graph needs no simulator: the controller, perception, embedding, predictor and
action-queue cores do their work in a process where PyBullet (and its pybullet_data) cannot be
imported, as on a machine driving a real arm. The only inputs from the simulator are a camera
frame rendered here beforehand and the path of the arm's URDF, which a real arm passes anyway."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

CHILD = r'''
import importlib.abc
import json
import sys

SIMULATOR = ("pybullet", "pybullet_data", "pybullet_envs", "pybullet_utils")


class NoSimulator(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in SIMULATOR:
            raise ImportError(f"{name}: no simulator on this machine")
        return None


sys.meta_path.insert(0, NoSimulator())
root, urdf, frame_file = sys.argv[1:4]
try:
    import pybullet  # noqa: F401
    raise SystemExit("pybullet is still importable: the test would prove nothing")
except ImportError:
    pass

import numpy as np

from dsp_primitives.controller import Controller, ControllerConfig, ObjectObs, Status
from dsp_primitives.kinematics import HOME_Q, PandaKinematics
from dsp_primitives.library import load_primitives, places_from_layout
from perception.detector import Detector
from sil_common import contract, scene_layout
from symbol_predictor.action_queue import ActionQueue, QueueConfig
from symbol_predictor.checkpoint import load_checkpoint
from symbol_predictor.streaming import FrameEmbedder, StreamingPredictor

out = {}
try:
    PandaKinematics()
except FileNotFoundError as e:
    out["default_urdf_error"] = str(e)

f = np.load(frame_file)
est = Detector().detect(f["rgb"], f["depth"], f["K"], f["T"], 1.0)
ball = est["ball"]
out["ball_visible"] = bool(ball.visible)
out["ball_error_m"] = float(np.linalg.norm(np.asarray(ball.pos) - f["ball"]))

cfg = ControllerConfig(urdf_path=urdf, home_q=scene_layout.HOME_Q,
                       cabinet_front_x=scene_layout.CAB_FRONT)
ctrl = Controller(load_primitives(f"{root}/models/primitives"), places_from_layout(), cfg,
                  contract.MANIP_TABLE.name)
ctrl.start("H")                                   # approach the ball perception saw
q9 = np.array(HOME_Q + (0.04, 0.04))
objects = {n: ObjectObs(np.asarray(e.pos), np.asarray(e.quat), 1.0, e.visible)
           for n, e in est.items()}
step = ctrl.step(1.0, q9, objects, 1.0)
out["controller_status"] = step.status.value
out["controller_running"] = step.status == Status.RUNNING
out["q_step"] = float(np.abs(np.asarray(step.q_target) - q9[:7]).max())

cnn, _ = load_checkpoint(f"{root}/models/embedding_manip.pt", "embedding")
emb = FrameEmbedder(cnn)(f["rgb"]).astype(np.float32)
out["embedding_dim"] = int(emb.shape[0])
out["embedding_finite"] = bool(np.all(np.isfinite(emb)))
model, _ = load_checkpoint(f"{root}/models/C/seq2seq_sl20.pt", ("seq2seq",))
sp = StreamingPredictor(model, 1)
table = contract.symbol_table_for("C")
for _ in range(3):
    index = int(sp.step(emb[None])[0])
out["predicted"] = table.symbol(index)
out["probs_sum"] = float(sp.probs[0].sum())

queue = ActionQueue(QueueConfig(), table)
out["queued"] = queue.offer("H")
out["popped"] = queue.pop()

out["simulator_modules"] = sorted(m for m in sys.modules
                                  if m.split(".")[0] in SIMULATOR + ("sim_bridge",))
print(json.dumps(out))
'''


def test_graph_cores_run_without_the_simulator(tmp_path):
    from dsp_primitives.kinematics import default_urdf_path
    from sim_bridge.scenario import from_dict
    from sim_bridge.world import World

    scene = {"task": "C", "door": "open", "objects": {
        "cup": {"region": "front", "x": 0.42, "y": -0.20, "yaw": 0.25},
        "ball": {"region": "front", "x": 0.40, "y": 0.05}}}
    with World() as w:
        w.reset(from_dict(scene))
        w.step(24)
        f = w.render()
        ball = np.asarray(w.object_pose("ball")[0])
    frame = tmp_path / "frame.npz"
    np.savez(frame, rgb=f.rgb, depth=f.depth, K=f.K, T=f.T_base_camera, ball=ball)

    r = subprocess.run([sys.executable, "-c", CHILD, str(ROOT), default_urdf_path(), str(frame)],
                       capture_output=True, text=True, cwd=ROOT, timeout=240)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-4000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["simulator_modules"] == []
    assert "urdf_path" in out["default_urdf_error"]     # no default arm without the simulator
    assert out["ball_visible"] and out["ball_error_m"] < 0.01
    assert out["controller_running"], out["controller_status"]
    assert 0 < out["q_step"] < 0.2                        # one 50 ms step toward the ball
    assert out["embedding_dim"] == 16 and out["embedding_finite"]
    assert out["predicted"] in "ABCDEFGHIJ_#" and abs(out["probs_sum"] - 1) < 1e-4
    assert out["queued"] is True and out["popped"] == "H"
