"""The closed-loop masking rules (symbol_predictor.masking) on hand-made controller traces."""
import pytest

from sil_common import contract
from symbol_predictor.masking import MaskConfig, SymbolMasker

M, BL = contract.MANIP_TABLE, contract.BLOCK_TABLE
OFF = dict(mask_completed=False, mask_through_approach=False, approach_grammar=False,
           approach_first=False, no_done_after_recovery=False, mask_dead_approach=False)


def run(masker, trace):
    """trace: (symbol, status) controller reports, each one a frame; the masks after each."""
    out = []
    for t, (sym, status) in enumerate(trace):
        masker.on_controller(sym, status)
        out.append(set(masker.table.symbol(i) for i in masker.mask(0.1 * t)))
    return out


def masker(table=M, **kw):
    return SymbolMasker(MaskConfig(**{**OFF, **kw}), table)


def test_no_rule_masks_nothing():
    got = run(masker(), [("H", "running"), ("H", "done"), ("B", "running"), ("B", "done")])
    assert got == [set()] * 4


def test_mask_completed_masks_the_action_done_until_another_starts():
    got = run(masker(mask_completed=True),
              [("B", "running"), ("B", "done"), ("B", "done"), ("H", "running"), ("#", "done")])
    assert got == [set(), {"B"}, {"B"}, set(), set()]     # `#` done is never masked by it


def test_mask_through_approach_keeps_the_last_action_masked_while_an_approach_runs():
    trace = [("B", "done"), ("H", "running"), ("H", "done"), ("C", "running"), ("C", "done")]
    got = run(masker(mask_completed=True, mask_through_approach=True), trace)
    assert got == [{"B"}, {"B"}, {"H", "B"}, {"B"}, {"C"}]
    # ... and not without mask_completed (it extends that rule)
    assert run(masker(mask_through_approach=True), trace) == [set()] * 5


def test_mask_all_done_keeps_every_block_placed():
    got = run(masker(BL, mask_all_done=True),
              [("Y", "running"), ("Y", "done"), ("G", "running"), ("G", "done")])
    assert got == [set(), {"Y"}, {"Y"}, {"Y", "G"}]


def test_approach_grammar_allows_only_the_approach_and_its_actions():
    m = masker(approach_grammar=True)
    m.on_published("H")
    got = run(m, [("H", "running"), ("H", "done"), ("C", "running")])
    m.on_published("I")                         # published while C runs: I is the model's
    got += run(m, [("I", "running")])
    assert got[0] == got[1] == set(M.symbols) - {"H", "B", "C"}
    assert got[2] == set()                      # an action started: the grammar lets go
    assert got[3] == set(M.symbols) - {"I", "E"}


def test_approach_grammar_lets_a_forced_approach_be_followed_by_anything():
    # Fig. 11: J forced into the queue of an ABC episode; the model never published it, so
    # it must not be held to F (which closed the door on the ball it still had to fetch)
    m = masker(approach_grammar=True, approach_first=True)
    for s in "GGAA":
        m.on_published(s)
    got = run(m, [("G", "running"), ("A", "running"), ("A", "done"), ("J", "running"),
                  ("J", "done")])
    assert got[0] == set(M.symbols) - {"G", "A", "D"}     # the model's own G: grammar on
    assert got[3] == got[4] == set("ABCDE")               # forced J: only approach_first
    # ... and an approach published two primitives back still counts as the model's own
    m = masker(approach_grammar=True)
    m.on_published("H")
    got = run(m, [("B", "running"), ("H", "running")])
    assert got[1] == set(M.symbols) - {"H", "B", "C"}
    m.on_published("J")
    got = run(m, [("C", "running"), ("#", "running"), ("J", "running")])
    assert got[2] == set()                                # J published 3 starts back: not own
    with pytest.raises(ValueError, match="unknown symbol"):
        m.on_published("Z")


def test_approach_grammar_does_not_apply_to_blocks_where_g_is_a_block():
    assert run(masker(BL, approach_grammar=True), [("G", "running"), ("G", "done")]) == [
        set(), set()]


def test_no_done_after_recovery_masks_terminal_after_a_recovery_home_only():
    m = masker(no_done_after_recovery=True)
    got = run(m, [("G", "running"), ("G", "failed_no_progress"), ("#", "running"),
                  ("#", "running"), ("#", "done"), ("#", "done"), ("G", "running"),
                  ("G", "done"), ("A", "running")])
    # masked until the G that failed is done (the work it was for is not finished before)
    assert got == [set()] * 2 + [{"#"}] * 5 + [set(), set()]
    # D blocked by a shut door, home, then I E: still not done (door-shut scene 1002)
    got = run(masker(no_done_after_recovery=True),
              [("D", "running"), ("D", "failed_no_progress"), ("#", "running"), ("#", "done"),
               ("I", "running"), ("I", "done"), ("E", "running"), ("E", "done"),
               ("G", "running"), ("G", "done"), ("D", "running"), ("D", "done")])
    assert got == [set()] * 2 + [{"#"}] * 9 + [set()]
    # a `#` the model chose after a success is the end of the task: NOT masked
    got = run(masker(no_done_after_recovery=True),
              [("F", "running"), ("F", "done"), ("#", "running"), ("#", "done")])
    assert got == [set()] * 4


def test_a_failed_action_then_a_queued_home_counts_as_recovery_too():
    # ABCDEF-001: the second C failed while `#` was pending; `#` ran and the model said # for good
    got = run(masker(no_done_after_recovery=True),
              [("C", "running"), ("C", "failed_grasp_lost"), ("#", "running"), ("#", "done")])
    assert got[2:] == [{"#"}, {"#"}]


def test_idle_no_action_masks_no_action_at_rest_only():
    m = SymbolMasker(MaskConfig(mask_all_done=True, idle_no_action_s=2.0), BL)
    m.on_controller("Y", "running")
    assert m.mask(0.0) == [] and m.mask(5.0) == []             # busy: never
    m.on_controller("Y", "done")
    assert m.mask(6.0) == [BL.index("Y")]                      # at rest since 6.0 s
    assert m.mask(7.9) == [BL.index("Y")]
    assert m.mask(8.0) == sorted([BL.index("Y"), BL.index("_")])
    m.on_controller("G", "running")
    assert m.mask(8.5) == [BL.index("Y")]                      # a primitive runs again
    for s in "GBRP":                                           # every block placed ...
        m.on_controller(s, "done")
    assert BL.index("_") not in m.mask(20.0) and BL.index("_") not in m.mask(30.0)  # ... `_` free


def test_idle_no_action_stops_once_a_terminal_has_finished_the_task():
    m = SymbolMasker(MaskConfig(), M)
    no = M.index("_")
    m.on_controller("E", "running")
    m.on_controller("E", "done")
    assert no not in m.mask(10.0) and no in m.mask(12.0)       # 2 s at rest, work left
    m.on_controller("#", "running")
    m.on_controller("#", "done")                               # a `#` the model chose: done
    assert no not in m.mask(20.0) and no not in m.mask(40.0)
    m.on_controller("G", "running")                            # a person undid something
    m.on_controller("G", "done")
    assert no not in m.mask(50.0) and no in m.mask(52.0)
    # A `#` after a failure is a recovery, not the end: `_` stays masked at rest after it.
    m.on_controller("D", "running")
    m.on_controller("D", "failed_stalled")
    m.on_controller("#", "running")
    m.on_controller("#", "done")
    assert no not in m.mask(60.0) and no in m.mask(62.5)


def test_reset_forgets_the_episode():
    m = masker(BL, mask_all_done=True)
    run(m, [("Y", "done")])
    m.reset()
    assert m.mask(0.0) == []


def test_the_shipped_defaults():
    c = MaskConfig()
    assert (c.mask_completed, c.mask_through_approach, c.approach_grammar, c.approach_first,
            c.no_done_after_recovery, c.mask_all_done, c.idle_no_action_s,
            c.mask_dead_approach) == (True, True, True, True, True, False, 2.0, True)


def test_unknown_symbol_and_bad_config_raise():
    with pytest.raises(ValueError, match="unknown symbol"):
        masker().on_controller("Z", "running")
    with pytest.raises(ValueError, match="idle_no_action_s"):
        MaskConfig(idle_no_action_s=-1.0)
    with pytest.raises(ValueError, match="approach_grammar"):
        MaskConfig(approach_grammar="yes")


def test_mask_dead_approach_masks_an_approach_whose_actions_are_all_masked():
    m = masker(mask_completed=True, mask_through_approach=True, mask_dead_approach=True)
    got = run(m, [("I", "running"), ("I", "done"), ("E", "running"), ("E", "done"),
                  ("G", "running"), ("G", "done"), ("D", "running"), ("D", "done")])
    assert got[:3] == [set(), {"I"}, set()]
    assert got[3] == {"E", "I"}             # E done: I (whose only action is E) leads nowhere
    assert got[4] == {"E", "I"}             # ... while G runs too (E stays masked)
    assert got[5] == {"E", "G", "I"}        # G done (masked as done), I still dead
    assert got[7] == {"D"}                  # another action done: E and I free again
    # an approach with an action left (H after B: C) is not dead; and approach_first's
    # "nothing prepared" at home must not make every approach dead
    m = masker(mask_completed=True, mask_through_approach=True, mask_dead_approach=True,
               approach_first=True)
    got = run(m, [(None, "idle"), ("B", "done")])
    assert got[0] == set("ABCDEF") and got[1] == set("ABCDEF")


def test_approach_first_allows_an_action_only_after_its_own_approach():
    acts = set("ABCDEF")
    got = run(masker(approach_first=True),
              [(None, "idle"), ("J", "running"), ("J", "failed_bad_input"), ("#", "running"),
               ("#", "done"), ("J", "running"), ("J", "done"), ("F", "running"),
               ("F", "failed_no_progress"), ("F", "running"), ("F", "done")])
    assert got[0] == acts                        # nothing prepared at the start
    assert got[1] == got[2] == acts - {"F"}      # J runs (a failed J leaves F allowed: the
    assert got[3] == got[4] == acts              # ... queue sends the arm home), home: none
    assert got[5] == got[6] == acts - {"F"}
    assert got[7] == got[8] == got[9] == acts - {"F"}   # F runs, fails, is retried in place
    assert got[10] == acts                       # F done: the next action needs its approach
    # NOT masked in the normal sequence: H, then B or C
    assert run(masker(approach_first=True), [("H", "running"), ("H", "done")]) == [
        acts - {"B", "C"}] * 2
    # BLOCKS has no approaches: nothing masked
    assert run(masker(BL, approach_first=True), [("G", "done")]) == [set()]
