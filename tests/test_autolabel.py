"""recordings.autolabel on hand-made episodes: tool paths built from min-jerk legs at the camera
rate, the gripper closing and opening, and object poses that stay put, travel with the tool while
held, or go unseen. The labels must follow the demonstrator's rules (approach, action through the
retreat, ``#`` only when the goal holds; BLOCKS letters while a block moves), survive perception
gaps, and a relabel through the CLI must keep the frames a person labelled. No ROS."""
import json

import numpy as np
import pytest

from recordings import autolabel as A
from sil_common import contract
from sil_common import labels as L
from sil_common import scene_layout as S

DT = 1.0 / contract.CAMERA_HZ
OPEN = contract.GRIPPER_MAX_WIDTH


class Episode:
    """A tool path, gripper width and object positions built leg by leg; ``mark`` names frames."""

    def __init__(self, start, objects: dict):
        self.P = [np.asarray(start, float)]
        self.w = [OPEN]
        self.obj = {n: [np.asarray(p, float)] for n, p in objects.items()}
        self.held: tuple[str, np.ndarray] | None = None
        self.hidden: set[str] = set()
        self.marks: dict[str, int] = {}

    def _push(self, p, w):
        self.P.append(np.asarray(p, float))
        self.w.append(w)
        for n, track in self.obj.items():
            if self.held and self.held[0] == n:
                track.append(self.P[-1] + self.held[1])
            else:
                track.append(track[-1].copy())

    def mark(self, name):
        self.marks[name] = len(self.P)          # the next frame pushed
        return self

    def still(self, n):
        for _ in range(n):
            self._push(self.P[-1], self.w[-1])
        return self

    def move(self, goal, n):
        a, b = self.P[-1], np.asarray(goal, float)
        for i in range(1, n + 1):
            s = i / n
            self._push(a + (b - a) * (10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5), self.w[-1])
        return self

    def speeds(self, direction, speeds):
        """One frame per speed (m/s) along ``direction``: a teleoperated, uneven move."""
        d = np.asarray(direction, float) / np.linalg.norm(direction)
        for v in speeds:
            self._push(self.P[-1] + d * v * DT, self.w[-1])
        return self

    def grip(self, width, n=2, obj=None):
        w0 = self.w[-1]
        if obj is None and self.held is not None:
            self.held = None
        for i in range(1, n + 1):
            self._push(self.P[-1], w0 + (width - w0) * i / n)
        if obj is not None:
            self.held = (obj, self.obj[obj][-1] - self.P[-1])
        return self

    def arrays(self, hide=None):
        """stamps, tool (T, 3), width (T,), poses {name: (T, 7)} with ``hide`` frames NaN."""
        T = len(self.P)
        poses = {}
        for n, track in self.obj.items():
            pos = np.array(track)
            arr = np.hstack([pos, np.tile([0, 0, 0, 1.0], (T, 1))])
            for frames in (hide or {}).get(n, []):
                arr[frames] = np.nan
            poses[n] = arr
        return np.arange(T) * DT + 3.0, np.array(self.P), np.array(self.w), poses


HOME = (0.31, 0.0, 0.48)
IN_CUP = np.array([0.0, 0.0, S.CUP_WALL + S.BALL_RADIUS])   # a ball resting in the cup


def pick_and_place(ep: Episode, name, grasp, place, closed, inside_out=False, up=0.06,
                   drop_to=None):
    """Approach above ``grasp``, descend, close, lift, carry to ``place``, open (the object
    falls to ``drop_to`` when given), retreat."""
    grasp, place = np.asarray(grasp, float), np.asarray(place, float)
    if ep.P[-1][0] > S.CAB_FRONT - 0.03:       # leave the cabinet first
        ep.move((S.CAB_FRONT - 0.10, ep.P[-1][1], ep.P[-1][2]), 5)
    ep.move(grasp + (0, 0, 0.06), 14).still(2)
    ep.mark(f"{name}_descent").move(grasp, 8).still(2)
    ep.mark(f"{name}_close").grip(closed, obj=name).still(2)
    ep.move(grasp + (0, 0, 0.04), 4).move(place, 14).still(2)
    ep.mark(f"{name}_open").grip(OPEN)
    if drop_to is not None:
        ep.obj[name][-1] = np.asarray(drop_to, float)
    ep.still(3)
    ep.move(ep.P[-1] + (0, 0, up), 5)
    if inside_out:
        ep.move((S.CAB_FRONT - 0.10, ep.P[-1][1], ep.P[-1][2]), 5)
    ep.mark(f"{name}_retreated").still(2)
    return ep


def c_episode():
    ball, cup = (0.45, -0.12, S.BALL_RADIUS), (0.45, 0.10, 0.0)
    ep = Episode(HOME, {"ball": ball, "cup": cup}).still(10).mark("moving")
    above_cup = np.array(cup) + (0, 0, S.CUP_HEIGHT + S.BALL_RADIUS + 0.03)
    pick_and_place(ep, "ball", ball, above_cup, 2 * S.BALL_RADIUS, drop_to=IN_CUP + cup)
    ep.move(HOME, 15).still(10)
    return ep


def expected_c(ep: Episode) -> list[str]:
    m, T = ep.marks, len(ep.P)
    return (["_"] * m["moving"] + ["H"] * (m["ball_descent"] - m["moving"])
            + ["C"] * (m["ball_retreated"] - m["ball_descent"])
            + ["#"] * (T - m["ball_retreated"]))


def compact(symbols) -> str:
    return "".join(s for i, s in enumerate(symbols) if i == 0 or symbols[i - 1] != s)


def assert_labels(got, expected, slack=1):
    """Same run structure; every disagreeing frame within ``slack`` frames of a boundary."""
    assert len(got) == len(expected)
    assert compact(got) == compact(expected), (compact(got), compact(expected))
    cuts = [i for i in range(1, len(expected)) if expected[i] != expected[i - 1]]
    bad = [i for i, (a, b) in enumerate(zip(got, expected)) if a != b
           and not any(c - slack <= i < c + slack for c in cuts)]
    assert not bad, f"frames {bad} disagree away from any boundary"


def label(task, ep, hide=None, **kw):
    t, P, w, poses = ep.arrays(hide)
    return A.label_tool_path(task, t, P, w, poses, **kw)


# -- manipulation --------------------------------------------------------------------------------


def test_c_episode_gets_approach_action_and_terminal():
    ep = c_episode()
    got = label("C", ep)
    assert_labels(got, expected_c(ep))
    assert compact(got) == "_HC#"


def test_c_episode_survives_perception_gaps():
    ep = c_episode()
    m = ep.marks
    rng = np.random.default_rng(3)
    T = len(ep.P)
    hide = {
        # the hand hides the ball on the way down and the cup now and then
        "ball": [slice(m["ball_descent"] - 6, m["ball_close"] + 3)],
        "cup": [rng.choice(T, T // 3, replace=False)],
    }
    clean = label("C", ep)
    assert label("C", ep, hide) == clean
    # every pose lost for a stretch of frames mid-carry (a perception restart)
    gap = slice(m["ball_close"] + 4, m["ball_open"] - 2)
    assert label("C", ep, {"ball": [gap], "cup": [gap]}) == clean


@pytest.mark.parametrize("arrival", ["creeping", "straight_down"])
def test_a_pause_too_short_to_be_still_still_starts_the_action(arrival):
    """Teleoperated at a faster-than-real-time factor the hand may never stop above the grasp
    point (it creeps down through the pause, or comes straight down from above in one
    column), and the descent's speed wavers (speeds as recorded). The action still starts at
    the pre-grasp height, not where the arm first moved."""
    ball, cup = np.array((0.45, -0.12, S.BALL_RADIUS)), np.array((0.45, 0.10, 0.0))
    ep = Episode(HOME, {"ball": ball, "cup": cup}).still(10).mark("moving")
    down = (0, 0, -1)
    if arrival == "creeping":   # the pause: above still_speed
        ep.move(ball + (0, 0, 0.07), 14).speeds(down, [0.021, 0.039, 0.023, 0.014])
    else:
        ep.move(ball + (0, 0, 0.25), 10).move(ball + (0, 0, 0.06 + 0.0023), 8) \
            .speeds(down, [0.023])
    descent = [0.054, 0.074, 0.070, 0.065, 0.075, 0.070, 0.065, 0.042, 0.045, 0.031, 0.009]
    ep.mark("ball_descent").speeds(down, descent).still(2)
    ep.mark("ball_close").grip(2 * S.BALL_RADIUS, obj="ball").still(2)
    above_cup = cup + (0, 0, S.CUP_HEIGHT + S.BALL_RADIUS + 0.03)
    ep.move(ep.P[-1] + (0, 0, 0.04), 4).move(above_cup, 14).still(2)
    ep.mark("ball_open").grip(OPEN)
    ep.obj["ball"][-1] = IN_CUP + cup
    ep.still(3).move(ep.P[-1] + (0, 0, 0.06), 5).mark("ball_retreated").still(2)
    ep.move(HOME, 15).still(10)
    assert_labels(label("C", ep), expected_c(ep))


def test_ball_never_seen_falls_back_to_the_gripper_width():
    ep = c_episode()
    T = len(ep.P)
    got = label("C", ep, {"ball": [slice(0, T)]})
    assert_labels(got, expected_c(ep))


def test_ball_that_misses_the_cup_is_no_goal():
    ball, cup = (0.45, -0.12, S.BALL_RADIUS), (0.45, 0.10, 0.0)
    ep = Episode(HOME, {"ball": ball, "cup": cup}).still(10)
    pick_and_place(ep, "ball", ball, (0.40, -0.25, S.BALL_RADIUS), 2 * S.BALL_RADIUS)
    ep.move(HOME, 15).still(10)
    got = label("C", ep)
    # still the task's only action, but the ball lies on the table: no '#'
    assert compact(got) == "_HC_"
    assert got[-1] == "_"


def test_abcd_episode_tells_a_from_d_and_b_from_c():
    cup0, ball0 = (0.68, 0.0, 0.0), (0.68, -0.16, S.BALL_RADIUS)
    cup1, ball1 = (0.42, 0.08, 0.0), (0.42, -0.12, S.BALL_RADIUS)
    ep = Episode(HOME, {"cup": cup0, "ball": ball0}).still(8)
    rim = (0, 0, S.CUP_HEIGHT - 0.02)
    pick_and_place(ep, "cup", np.add(cup0, rim), np.add(cup1, rim), S.CUP_OUTER)
    ep.still(3)
    pick_and_place(ep, "ball", ball0, ball1, 2 * S.BALL_RADIUS)
    # the ball drops into the cup: from here it travels with the cup, unseen behind the walls
    pick_and_place(ep, "ball", ball1, np.add(cup1, (0, 0, S.CUP_HEIGHT + S.BALL_RADIUS + 0.03)),
                   2 * S.BALL_RADIUS, drop_to=IN_CUP + cup1)
    after_c = len(ep.P)
    pick_and_place(ep, "cup", np.add(cup1, rim), np.add((0.69, -0.02, 0.0), rim), S.CUP_OUTER,
                   inside_out=True)
    ep.move(HOME, 15).still(8)
    T = len(ep.P)
    got = label("ABCD", ep, {"ball": [slice(after_c - 5, T)]})
    assert compact(got) == "_GAHBHCGD#"
    m = ep.marks
    assert got[m["cup_retreated"] + 1] == "#"   # after leaving the cabinet, not inside it
    assert got[m["cup_retreated"] - 4] == "D"
    # the same moves in task ABC: the cup ends inside, so the goal does not hold
    assert label("ABC", ep, {"ball": [slice(after_c - 5, T)]})[-1] == "_"


def test_door_opened_is_e_and_unfinished_task_ends_without_terminal():
    handle = (0.5 * sum(S.HANDLE_X), S.DOOR_Y_CLOSED + S.HANDLE_DY, S.HANDLE_Z)
    grasp = np.array([S.HANDLE_GRASP_X, handle[1], handle[2]])
    ep = Episode(HOME, {"handle": handle}).still(10)
    pick_and_place(ep, "handle", grasp, grasp + (0, S.DOOR_TRAVEL, 0), S.HANDLE_SIZE_YZ[0],
                   up=0.08)
    ep.move(HOME, 15).still(10)
    got = label("ABCDEF", ep)
    assert compact(got) == "_IE_"
    # closing it again is F
    ep2 = Episode(HOME, {"handle": np.add(handle, (0, S.DOOR_TRAVEL, 0))}).still(10)
    pick_and_place(ep2, "handle", grasp + (0, S.DOOR_TRAVEL, 0), grasp, S.HANDLE_SIZE_YZ[0],
                   up=0.08)
    ep2.move(HOME, 15).still(10)
    assert compact(label("ABCDEF", ep2)) == "_JF_"


def test_label_episode_from_joint_positions():
    """The full path: tool point by forward kinematics from joints made by inverse kinematics."""
    ep = c_episode()
    t, P, w, poses = ep.arrays()
    q = joints_for(P, w)
    got = A.label_episode("C", t, q, A.gripper_width(q), poses)
    assert_labels(got, expected_c(ep))


def test_bad_inputs_are_refused_with_a_named_field():
    ep = c_episode()
    t, P, w, poses = ep.arrays()
    q = np.zeros((len(t), 9))
    with pytest.raises(ValueError, match="unknown task"):
        A.label_episode("XYZ", t, q, w, poses)
    with pytest.raises(ValueError, match="joint_positions"):
        A.label_episode("C", t, q[:, :7], w, poses)
    with pytest.raises(ValueError, match="object_poses\\['ball'\\]"):
        A.label_tool_path("C", t, P, w, {"ball": poses["ball"][:5]})
    with pytest.raises(ValueError, match="stamps must increase"):
        A.label_episode("C", t[::-1], q, w, poses)


# -- blocks --------------------------------------------------------------------------------------


def test_blocks_letters_while_each_block_moves():
    h = S.BLOCK_HEIGHT
    y0, g0, b0 = (0.40, -0.20, h / 2), (0.55, 0.12, h / 2), (0.60, -0.10, h / 2)
    y1 = (0.45, 0.22, h / 2)
    ep = Episode(HOME, {"block_yellow": y0, "block_green": g0, "block_blue": b0}).still(10)
    top = (0, 0, h / 2 - 0.015)
    pick_and_place(ep, "block_yellow", np.add(y0, top), np.add(y1, top), S.BLOCK_UNIT, up=0.05)
    pick_and_place(ep, "block_green", np.add(g0, top), np.add(y1, (0, 0, h)) + top, S.BLOCK_UNIT,
                   up=0.05)
    ep.move(HOME, 15).still(5)
    T = len(ep.P)
    m = ep.marks
    # the yellow block is hidden under the hand and then under green
    got = label("BLOCKS", ep, {"block_yellow": [slice(m["block_yellow_close"] - 5, T)]})
    assert compact(got) == "_Y_G_"
    for name, letter in (("block_yellow", "Y"), ("block_green", "G")):
        assert got[m[f"{name}_close"]] == "_"          # the grasp itself is no motion yet
        assert got[m[f"{name}_close"] + 6] == letter   # lifting it
        assert got[m[f"{name}_open"] + 2] == letter    # letting go, before the hand rises
        assert got[m[f"{name}_retreated"]] == "_"


def test_a_block_first_seen_after_its_move_is_still_named():
    h = S.BLOCK_HEIGHT
    r0, p0, y0 = (0.40, -0.20, h / 2), (0.55, 0.15, h / 2), (0.62, -0.05, h / 2)
    ep = Episode(HOME, {"block_red": r0, "block_pink": p0, "block_yellow": y0}).still(10)
    top = (0, 0, h / 2 - 0.015)
    pick_and_place(ep, "block_pink", np.add(p0, top), np.add(r0, (0, 0, h)) + top, S.BLOCK_UNIT,
                   up=0.05)
    ep.move(HOME, 15).still(5)
    m = ep.marks
    # pink is hidden until it stands on red (red is then hidden under it); yellow in plain view
    got = label("BLOCKS", ep, {"block_pink": [slice(0, m["block_pink_open"] + 4)],
                               "block_red": [slice(m["block_pink_open"], len(ep.P))]})
    assert compact(got) == "_P_"


# -- recordings and the CLI ----------------------------------------------------------------------


def joints_for(P, w):
    """(T, 9) joints whose tool point follows ``P`` (top-down hand) and whose fingers give ``w``."""
    from dsp_primitives.kinematics import IKConfig, PandaKinematics
    kin = PandaKinematics()
    R = np.array([[0.0, 1, 0], [1, 0, 0], [0, 0, -1]])
    cfg = IKConfig(posture_gain=0.0)
    q = kin.solve_ik(P[0], R, config=cfg)[0]
    out = []
    for p in P:
        for _ in range(30):
            q = kin.diff_ik_step(q, p, R, 0.05, cfg)
        assert np.linalg.norm(kin.fk(q)[0] - p) < 2e-4
        out.append(q.copy())
    return np.hstack([np.array(out), np.stack([w / 2, w / 2], axis=1)])


def test_cli_relabel_keeps_a_persons_segment(tmp_path, capsys):
    synth = pytest.importorskip("recordings.synth")
    ep = c_episode()
    t, P, w, poses = ep.arrays()
    q = joints_for(P, w)
    T = len(t)
    all_poses = {n: np.full((T, 7), np.nan) for n in contract.PERCEIVED_OBJECTS}
    all_poses.update(poses)
    stamps = (t * 1e9).astype(np.int64)
    rgb = np.zeros((T, 8, 8, 3), np.uint8)
    path = synth.write_recording(tmp_path / "ep-0001.mcap", stamps, rgb, q,
                                 object_poses=all_poses, run_info={"task": "C"})
    # a person marked frames 20..29 as '_' and the labeller had labelled the rest before
    person = L.Segment(20, 30, "_", "person")
    old = L.Labels(path.name, "C", tuple(int(s) for s in stamps),
                   (L.Segment(0, 20, "H", "auto"), person, L.Segment(30, T, "H", "auto")))
    L.save(L.labels_path(path), old)
    assert A.main([str(tmp_path)]) == 0
    line = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert line["labelled"] == 1 and line["person_frames"] == 10 and not line["errors"]
    new = L.load(L.labels_path(path))
    syms, srcs = new.per_frame(), new.sources()
    assert syms[20:30] == ["_"] * 10 and srcs[20:30] == ["person"] * 10
    want = expected_c(ep)
    auto = [i for i in range(T) if not 20 <= i < 30]
    assert all(srcs[i] == "auto" for i in auto)
    assert_labels([want[i] if 20 <= i < 30 else syms[i] for i in range(T)], want)
    assert syms[-1] == "#" and new.task == "C"
    # labelling straight from the file agrees with the arrays
    assert A.label_recording(path).per_frame() == A.label_episode("C", t, q, A.gripper_width(q),
                                                                  all_poses)


def test_cli_refuses_a_bad_task_and_reports_unreadable_recordings(tmp_path, capsys):
    assert A.main([str(tmp_path), "--task", "NOPE"]) == 2
    (tmp_path / "broken.mcap").write_bytes(b"not an mcap")
    assert A.main([str(tmp_path), "--task", "C"]) == 1
    line = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert line["labelled"] == 0 and "broken.mcap" in line["errors"][0]
    assert not (tmp_path / "broken.labels.json").exists()
