"""Action queue push rules (paper section 5.2 and the debounce variant)."""
import pytest

from symbol_predictor.action_queue import ActionQueue, QueueConfig


def feed(q, symbols):
    return [q.offer(s) for s in symbols]


def test_paper_rule_pushes_on_change_only():
    q = ActionQueue()
    feed(q, "__IIIIEEEJJ")
    assert q.pending == ("I", "E", "J")


def test_popping_does_not_requeue_the_running_action():
    q = ActionQueue()
    feed(q, "GG")
    assert q.pop() == "G"
    feed(q, "GGG")
    assert q.pop() is None
    feed(q, "A")
    assert q.pop() == "A"


def test_no_action_is_never_queued_but_counts_as_change():
    q = ActionQueue()
    feed(q, "H_H")
    assert q.pending == ("H", "H")


def test_debounce_drops_single_frame_flicker():
    q = ActionQueue(QueueConfig(rule="debounce", min_repeats=2))
    feed(q, "GGHGGAA")
    assert q.pending == ("G", "A")


def test_force_bypasses_rule_and_overflow_is_counted():
    q = ActionQueue(QueueConfig(max_length=2))
    feed(q, "ABC")
    assert q.pending == ("B", "C") and q.dropped == 1
    q.force("C")
    assert q.pending == ("C", "B", "C")           # a forced symbol runs next ...
    feed(q, "ABA")
    assert q.pop() == "C" and q.dropped == 4       # ... whatever is pushed after it


@pytest.mark.parametrize("kwargs, match", [({"rule": "vote"}, "rule"),
                                           ({"min_repeats": 0}, "min_repeats"),
                                           ({"max_length": 0}, "max_length")])
def test_bad_config_is_a_clear_error(kwargs, match):
    with pytest.raises(ValueError, match=match):
        QueueConfig(**kwargs)


def test_unknown_symbol_is_rejected():
    with pytest.raises(ValueError, match="unknown symbol"):
        ActionQueue().offer("Z")


def test_a_failed_primitive_lets_the_same_prediction_queue_again():
    q = ActionQueue(QueueConfig(recover_home=False))
    assert q.offer("H") and q.pop() == "H"
    assert not q.offer("H")                       # the paper's rule: no change, no push
    assert q.primitive_failed() and q.retries == 1
    assert q.offer("H") and q.pending == ("H",)   # retried on the next prediction
    assert not q.offer("H")                       # ... once
    strict = ActionQueue(QueueConfig(retry_failed=False))
    assert strict.offer("H") and strict.pop() == "H"
    assert not strict.primitive_failed() and not strict.offer("H")


def test_a_failure_is_retried_from_home_and_only_so_often():
    q = ActionQueue(QueueConfig(max_length=1, max_retries=2))
    assert q.offer("H") and q.pop() == "H"
    q.offer("B")                                   # pending while H runs
    assert q.primitive_failed("H") and q.pending == ("#",) and q.recoveries == 1
    assert q.offer("H") and q.pending == ("#", "H")   # the next prediction waits behind home
    assert q.pop() == "#" and q.pop() == "H"
    assert q.primitive_failed("H")                 # the second failure in a row
    q.pop()
    assert q.offer("H") and q.pop() == "H"
    assert not q.primitive_failed("H") and q.gave_up == ["H"] and q.pending == ()
    assert not q.offer("H")                        # no retry: waits for a change
    q.primitive_done("H")                          # a success ends the streak
    assert q.primitive_failed("H") and q.pending == ("#",)
    q.pop()
    assert q.primitive_failed("#") and q.pending == ()     # no home after a failed home ...
    assert q.primitive_failed("A") and q.pending == ()     # ... nor after a failed action


def test_the_newest_change_replaces_what_waits():
    q = ActionQueue(QueueConfig(max_length=1))
    feed(q, "GAHB")
    assert q.pending == ("B",) and q.dropped == 3


def test_the_retry_cap_holds_when_failures_alternate():
    # a trapped arm: H stalls, the recovery home stalls, H again ... (H#H#H#H, main ABC-003)
    q = ActionQueue(QueueConfig(max_retries=2))
    assert q.primitive_failed("H") and q.primitive_failed("#") and q.primitive_failed("H")
    assert q.primitive_failed("#")                       # `#` has a count of its own
    assert not q.primitive_failed("H") and q.gave_up == ["H"]


def test_an_action_done_drops_its_copies_predicted_while_it_ran():
    # ABCDEF-001 of a Table 2 run: H C H C while C ran left C pending, and C ran twice
    q = ActionQueue(QueueConfig(max_length=1))
    assert q.offer("C") and q.pop() == "C"
    feed(q, "HC")                                  # pending C while C runs
    assert q.pending == ("C",)
    q.primitive_done("C")
    assert q.pending == () and q.pop() is None
    feed(q, "G")                                   # a different action is kept ...
    q.primitive_done("C")
    assert q.pending == ("G",)
    q.force("C")                                   # ... and so is a forced one
    q.primitive_done("C")
    assert q.pending == ("C", "G")
    off = ActionQueue(QueueConfig(max_length=1, drop_done_pending=False))
    assert off.offer("C") and off.pop() == "C"
    feed(off, "HC")
    off.primitive_done("C")
    assert off.pending == ("C",)                   # the old rule: C runs a second time


def test_an_action_failing_twice_is_retried_from_home():
    # the ball put back while H ran: B stalled beside the cabinet, in place, 4 times
    q = ActionQueue(QueueConfig(max_length=1))
    assert q.offer("B") and q.pop() == "B"
    assert q.primitive_failed("B") and q.pending == ()          # first: retried in place
    assert q.offer("B") and q.pop() == "B"
    assert q.primitive_failed("B") and q.pending == ("#",) and q.recoveries == 1   # then home
    q.primitive_done("B")                                       # a success resets the count
    assert q.pop() == "#" and q.primitive_failed("B") and q.pending == ()
    assert q.primitive_failed("#") and q.pending == ()          # never home after a failed home
    never = ActionQueue(QueueConfig(max_length=1, home_after_failures=0))
    assert never.primitive_failed("B") and never.primitive_failed("B") and never.pending == ()
    with pytest.raises(ValueError, match="home_after_failures"):
        QueueConfig(home_after_failures=-1)


def test_blocks_green_is_not_an_approach():
    from sil_common.contract import BLOCK_TABLE
    q = ActionQueue(QueueConfig(max_length=1), BLOCK_TABLE)
    assert q.primitive_failed("G") and q.pending == ()          # first failure: in place
    assert q.primitive_failed("G") and q.pending == ("#",)      # second: home, as any action


def test_an_idle_controller_gets_the_standing_prediction_again():
    # forced-J suite: H ran, the forced J ran, the model still said H, and the
    # paper's rule (queue a change only) left the robot idle for the rest of the episode
    q = ActionQueue(QueueConfig(max_length=1, requeue_standing=3))
    assert q.offer("H") and q.pop() == "H"
    q.controller_idle(False)                       # H runs
    q.force("J")
    assert feed(q, "HHHH") == [True, False, False, False]   # H differs from the forced J
    q.primitive_done("H")                          # ... and is dropped as H ends
    assert q.pop() == "J" and q.pending == ()
    assert feed(q, "HHHH") == [False] * 4          # J runs: standing predictions wait
    q.controller_idle(True)                        # J done, nothing pending, H still predicted
    assert feed(q, "HHH") == [False, False, True] and q.pending == ("H",) and q.requeued == 1
    assert feed(q, "HHH") == [False] * 3           # something pending: no more copies
    assert q.pop() == "H" and feed(q, "HHH") == [False, False, True] and q.requeued == 2
    q.pop()
    q.controller_idle(False)                       # a primitive starting resets the count
    q.controller_idle(True)
    assert feed(q, "HH") == [False, False]


def test_the_standing_prediction_rule_spares_home_and_given_up_symbols():
    q = ActionQueue(QueueConfig(max_length=1, requeue_standing=2, max_retries=0))
    q.controller_idle(True)
    assert q.offer("#") and q.pop() == "#"
    assert feed(q, "####") == [False] * 4          # an arm that is home stays there
    assert q.offer("D") and q.pop() == "D"
    assert not q.primitive_failed("D") and q.gave_up == ["D"]
    assert feed(q, "DDDD") == [False] * 4          # the retry cap holds
    off = ActionQueue(QueueConfig(requeue_standing=0))
    off.controller_idle(True)
    assert off.offer("H") and off.pop() == "H" and feed(off, "H" * 20) == [False] * 20
    with pytest.raises(ValueError, match="requeue_standing"):
        QueueConfig(requeue_standing=-1)



def run_trace(q, trace):
    """Replays ``(controller status, prediction)`` pairs, one per 2 Hz prediction, as the node
    does: the status first (it arrives between predictions), then the offer. Returns the
    indices of the predictions that queued again under ``requeue_standing``."""
    again = []
    for i, (status, symbol) in enumerate(trace):
        q.controller_status(status)
        before = q.requeued
        q.offer(symbol)
        if q.requeued > before:
            again.append(i)
    return again


@pytest.mark.parametrize("hold", ["hold_stale_input", "hold"])
def test_a_holding_controller_is_not_idle(hold):
    # the outside trace: H ran, the joint states stopped for 3 s (the node held the arm), the
    # model went on predicting H; the queue took the hold for idle and queued H again
    q = ActionQueue(QueueConfig(max_length=1, requeue_standing=6))
    assert q.offer("H") and q.pop() == "H"
    trace = ([("running", "H")] * 2 + [(hold, "H")] * 14 + [("running", "H")] * 3
             + [("done", "H")] * 5)
    assert run_trace(q, trace) == [] and q.pending == ()
    # idle for real: the sixth standing prediction in a row queues H again, once
    assert run_trace(q, [("done", "H")]) == [0] and q.pending == ("H",) and q.requeued == 1


def test_a_hold_while_idle_restarts_the_standing_count():
    q = ActionQueue(QueueConfig(max_length=1, requeue_standing=4))
    assert q.offer("H") and q.pop() == "H"
    trace = ([("idle", "H")] * 3 + [("hold_stale_input", "H")] * 6 + [("idle", "H")] * 4)
    # 3 idle offers, then the hold (not counted, count reset), then 4 idle offers: the 4th
    assert run_trace(q, trace) == [12]
    assert q.pending == ("H",)
