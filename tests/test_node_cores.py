"""The rules the node shells apply, in their ROS-free cores: the sim bridge's pacing and lockstep,
the controller loop's hold, next-action polling and state de-duplication, the action queue's
once-per-action ends, and the stamp order that tells a new episode (used by perception,
embedding and predictor)."""
import pytest

from dsp_primitives.control_loop import Changed, Hold, NextActionPolling, stale_input
from sil_common import contract
from sil_common.msg_convert import EpisodeStamps
from sim_bridge.pacing import GO, TIMED_OUT, WAIT, Lockstep, Pacer, pace_period_s
from symbol_predictor.action_queue import ActionEnds

S = 1_000_000_000


class FakeWall:
    def __init__(self, t: float = 100.0):
        self.t = t

    def __call__(self) -> float:
        return self.t


class FakeSim:
    """A world that steps ``unit_s`` per step and counts the steps."""

    def __init__(self, unit_s: float):
        self.unit_s, self.t, self.steps = unit_s, 0.0, 0

    def step(self):
        self.t += self.unit_s
        self.steps += 1


# -- pacing -------------------------------------------------------------------------------------

def test_pace_period_is_one_clock_period_at_the_rtf_within_bounds():
    assert pace_period_s(12, 240.0, 1.0) == pytest.approx(0.05)
    assert pace_period_s(12, 240.0, 4.0) == pytest.approx(0.0125)
    assert pace_period_s(12, 240.0, 100.0) == pytest.approx(1e-3)     # floor
    assert pace_period_s(12, 240.0, 0.01) == pytest.approx(0.1)       # ceiling


def test_pacer_follows_rtf_times_wall_time():
    wall, sim = FakeWall(), FakeSim(4 / 240)
    pacer = Pacer(2.0, sim.unit_s, wall)
    wall.t += 0.025                      # 0.05 s of sim due at rtf 2: three units of 1/60 s
    assert not pacer.advance(lambda: sim.t, sim.step, lambda: False)
    assert sim.steps == 3
    assert pacer.advance(lambda: sim.t, sim.step, lambda: False) is False
    assert sim.steps == 3                # nothing more is due without wall time passing
    wall.t += 1.0
    pacer.advance(lambda: sim.t, sim.step, lambda: False)
    assert sim.steps == 3 + 6            # at most 0.1 s of sim per wake
    assert pacer.achieved_rtf(sim.t) == pytest.approx(sim.t / 1.025)


def test_pacer_rebases_a_run_that_fell_behind_instead_of_rushing():
    wall, sim = FakeWall(), FakeSim(0.05)
    pacer = Pacer(1.0, sim.unit_s, wall)
    wall.t += 5.0                        # the machine stalled for 5 s
    pacer.advance(lambda: sim.t, sim.step, lambda: False)
    assert sim.steps == 2                # 0.1 s, not 5 s, of sim time
    wall.t += 0.05
    pacer.advance(lambda: sim.t, sim.step, lambda: False)
    assert sim.steps == 3                # paced from the rebase: one unit per 0.05 s


def test_pacer_stops_when_lockstep_waits_and_restarts_measuring():
    wall, sim = FakeWall(), FakeSim(0.05)
    pacer = Pacer(1.0, sim.unit_s, wall)
    wall.t += 0.1
    calls = iter([False, True])
    assert pacer.advance(lambda: sim.t, sim.step, lambda: next(calls)) is True
    assert sim.steps == 1
    assert pacer.achieved_rtf(sim.t) is None          # within the first wall second
    pacer.restart(0.0)
    wall.t += 2.0
    assert pacer.achieved_rtf(1.0) == pytest.approx(0.5)


def test_lockstep_waits_for_the_next_tick_then_times_out():
    wall = FakeWall()
    ls = Lockstep(True, S // 20, 0.25, wall)
    assert ls.check(0) == GO                          # before the controller's first tick
    assert ls.announced(0) is False
    assert ls.check(S // 40) == GO                    # half a period on: not due yet
    assert ls.check(S // 20) == WAIT
    assert ls.waits == 1 and ls.waiting
    assert ls.announced(S // 20) is True              # the awaited tick: step on now
    assert ls.check(S // 20) == GO and not ls.waiting
    assert ls.check(2 * S // 20) == WAIT
    wall.t += 0.3
    assert ls.check(2 * S // 20) == TIMED_OUT         # a dead controller does not stop the world
    assert ls.tick_ns == 2 * S // 20 and ls.waits == 2
    ls.reset()
    assert ls.check(5 * S) == GO and ls.tick_ns == -1


def test_lockstep_off_never_waits():
    ls = Lockstep(False, S // 20, 0.25, FakeWall())
    ls.announced(0)
    assert ls.check(10 * S) == GO and ls.waits == 0


# -- the controller loop ------------------------------------------------------------------------

def test_stale_input_names_the_first_bad_input():
    now = 10 * S
    fresh = {"joint state": now, "object poses": now - S // 2}
    assert stale_input(fresh, now, 1.0) is None
    assert stale_input({**fresh, "object poses": None}, now, 1.0) == "no object poses yet"
    assert stale_input({**fresh, "joint state": now - 2 * S}, now, 1.0) == \
        "joint state is 2.00 s old > 1.0 s"
    ahead = now + int((contract.STAMP_FUTURE_TOLERANCE_S + 0.1) * S)
    assert stale_input({**fresh, "joint state": ahead}, now, 1.0) == \
        "joint state stamped in the future (clock reset?)"


def test_hold_tells_each_change_once():
    hold = Hold()
    assert hold.update("no joint state yet") == "hold"
    assert hold.update("no joint state yet") is None
    assert hold.update(None) == "resume"
    assert hold.update(None) is None
    fresh_start = Hold()
    assert fresh_start.update(None) == "control"
    assert fresh_start.holding is False


def test_next_action_polling_period_restart_and_timeout():
    wall = FakeWall()
    poll = NextActionPolling(0.25, 2.0, wall)
    assert poll.due(0.0)
    poll.asked(0.0, "call-1")
    assert not poll.due(1.0)                          # one call outstanding at most
    assert poll.overdue() is None
    poll.answered(started=False)                      # nothing queued
    assert not poll.due(0.2) and poll.due(0.25)       # asked again a period later
    poll.asked(0.25, "call-2")
    poll.answered(started=True)                       # an action started: ask right after it
    assert poll.due(0.26)
    poll.asked(0.3, "call-3")
    wall.t += 1.9
    assert poll.overdue() is None
    wall.t += 0.2
    assert poll.overdue() == "call-3"                 # given up: the queue may have died
    assert poll.pending is None and poll.due(0.55)


def test_changed_passes_each_new_state_once():
    changed = Changed()
    assert changed(("C", None, "idle", 0))
    assert not changed(("C", None, "idle", 0))
    assert changed(("C", "reach", "running", 1))
    assert changed(("C", None, "idle", 0))            # back to an earlier state is a change


# -- the action queue ---------------------------------------------------------------------------

def test_action_ends_are_told_once_per_action():
    ends = ActionEnds()
    assert ends.ended("H", "running", 1) is None
    assert ends.ended("H", "done", 1) == "done"
    assert ends.ended("H", "done", 1) is None         # the same state again
    assert ends.ended("H", "done", 2) == "done"       # H run again: it ended again
    assert ends.ended("C", "failed_no_progress", 3) == "failed"
    assert ends.ended("C", "failed_no_progress", 3) is None
    assert ends.ended("C", "failed_grasp_missed", 3) is None   # the same action's failure
    assert ends.ended("C", "done", 3) == "done"


# -- stamps -------------------------------------------------------------------------------------

def test_episode_stamps_tell_next_repeat_and_new_episode():
    st = EpisodeStamps()
    assert not st.went_back(0) and not st.repeated(0)
    assert st.update(5 * S) is False
    assert st.repeated(5 * S) and not st.went_back(5 * S)
    assert st.went_back(S)                            # checks do not accept ...
    assert st.last_ns == 5 * S
    assert st.update(S) is True                       # ... update does: a new episode
    assert st.update(2 * S) is False
