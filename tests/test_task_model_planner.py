"""Symbolic task model: valid orders, variety where the paper has it, uniform sampling, skipping."""
import itertools
from collections import Counter

import numpy as np
import pytest

from sil_common import contract
from sil_common.task_model import (BlockState, ManipState, actions_of, apply, goal_reached,
                                   is_plausible, plan, valid_orders)

INSIDE_OPEN = ManipState(door="open", cup="inside", ball="inside")
INSIDE_CLOSED = ManipState(door="closed", cup="inside", ball="inside")
OUTSIDE_OPEN = ManipState(door="open", cup="outside", ball="outside")


def _all_manip_states():
    for door, cup, ball in itertools.product(("open", "closed"), ("inside", "outside"),
                                             ("inside", "outside", "in_cup")):
        yield ManipState(door, cup, ball)


def _executes(task, state, order):
    for a in order:
        assert a in contract.task_spec(task).actions
        state = apply(a, state)
        assert state is not None, f"{a} not applicable in {order}"
    return state


def test_paper_orders():
    assert valid_orders("C", OUTSIDE_OPEN) == [["C"]]
    assert valid_orders("ABC", INSIDE_OPEN) == [["A", "B", "C"], ["B", "A", "C"]]
    assert valid_orders("ABCD", INSIDE_OPEN) == [list("ABCD"), list("BACD")]
    assert valid_orders("ABCDEF", INSIDE_CLOSED) == [list("EABCDF"), list("EBACDF")]


def test_every_order_is_valid_minimal_and_reaches_the_goal():
    for task in contract.MANIP_TASKS:
        for s in _all_manip_states():
            try:
                orders = valid_orders(task, s)
            except ValueError:
                continue
            lengths = {len(o) for o in orders}
            assert len(lengths) == 1
            for o in orders:
                assert goal_reached(task, _executes(task, s, o))
                assert len(set(o)) == len(o), "minimal orders never repeat an action"
            if task == "ABCDEF" and orders[0]:
                # F closes last; the door opens before anything crosses the cabinet front.
                for o in orders:
                    if "F" in o:
                        assert o[-1] == "F"


def test_precedence_violations_are_rejected():
    assert apply("A", INSIDE_CLOSED) is None           # door closed: nothing leaves
    assert apply("C", INSIDE_OPEN) is None             # C needs both objects outside
    assert apply("D", OUTSIDE_OPEN) is None            # D needs C first
    assert not is_plausible("ABCDEF", INSIDE_CLOSED, list("ABCDEF"))
    assert not is_plausible("ABC", INSIDE_OPEN, list("ACB"))
    assert is_plausible("ABCDEF", INSIDE_CLOSED, list("EBACDF"))
    assert is_plausible("ABCDEF", INSIDE_CLOSED, list("EBAC"), complete=False)
    assert not is_plausible("ABCDEF", INSIDE_CLOSED, list("EBAC"))
    assert not is_plausible("C", OUTSIDE_OPEN, ["A"])  # not an action of task C


def test_skips_what_the_scene_already_satisfies():
    assert valid_orders("ABCDEF", ManipState("open", "inside", "inside")) == \
        [list("ABCDF"), list("BACDF")]
    assert valid_orders("ABCDEF", ManipState("closed", "outside", "in_cup")) == [list("EDF")]
    assert valid_orders("ABCDEF", ManipState("open", "inside", "in_cup")) == [["F"]]
    assert valid_orders("ABCDEF", ManipState("closed", "inside", "in_cup")) == [[]]
    assert valid_orders("ABC", ManipState("open", "inside", "outside")) == [["A", "C"]]
    # Closed door, both outside: C does not cross the cabinet front, so it may precede E.
    assert valid_orders("ABCDEF", ManipState("closed", "outside", "outside")) == \
        [list("CEDF"), list("ECDF")]


def test_blocks_orders_are_the_precedence_permutations():
    orders = valid_orders("BLOCKS", BlockState())
    expected = [list(p) for p in itertools.permutations("BRYGP")
                if p.index("Y") < p.index("G") and p.index("R") < p.index("P")]
    assert sorted(map("".join, orders)) == sorted(map("".join, expected))
    assert len(orders) == 30
    assert valid_orders("BLOCKS", BlockState(frozenset("YR"))) == \
        [list(p) for p in sorted(itertools.permutations("BGP"))]
    with pytest.raises(ValueError, match="base"):
        BlockState(frozenset("G"))


@pytest.mark.parametrize("task,state", [("ABC", INSIDE_OPEN), ("ABCDEF", INSIDE_CLOSED),
                                        ("BLOCKS", BlockState())])
def test_plan_samples_uniformly(task, state):
    orders = ["".join(o) for o in valid_orders(task, state)]
    n = 200 * len(orders)
    rng = np.random.default_rng(0)
    counts = Counter("".join(plan(task, state, rng)) for _ in range(n))
    assert set(counts) == set(orders)
    expected = n / len(orders)
    chi2 = sum((counts[o] - expected) ** 2 / expected for o in orders)
    # df = k-1 <= 29; the 0.999 quantile of chi2(29) is 58.3, of chi2(1) 10.8.
    assert chi2 < (58.3 if len(orders) > 2 else 10.8), counts


def test_actions_of_depends_on_the_alphabet():
    assert actions_of("ABC", "__GGGAAAHHBB_HCC#") == ["A", "B", "C"]
    assert actions_of("BLOCKS", "__YYY__GG_B_B") == ["Y", "G", "B", "B"]


def test_bad_input_is_a_clear_error():
    with pytest.raises(ValueError, match="ManipState.door"):
        ManipState(door="ajar")
    with pytest.raises(ValueError, match="no action order"):
        valid_orders("ABC", INSIDE_CLOSED)
    with pytest.raises(ValueError, match="needs a BlockState"):
        valid_orders("BLOCKS", INSIDE_OPEN)
    with pytest.raises(ValueError, match="unknown task"):
        plan("XYZ", INSIDE_OPEN, np.random.default_rng(0))
    with pytest.raises(ValueError, match="Generator"):
        plan("ABC", INSIDE_OPEN, 3)
    with pytest.raises(ValueError, match="not an action symbol"):
        is_plausible("ABC", INSIDE_OPEN, ["G"])
    with pytest.raises(ValueError, match="unknown keys"):
        ManipState.from_dict({"door": "open", "drawer": "x"})


def test_state_from_scenario_dict():
    from sil_common.task_model import state_from_scenario
    sc = {"task": "ABCDEF", "door": "closed",
          "objects": {"cup": {"region": "front", "x": 0.5, "y": 0.1},
                      "ball": {"region": "inside", "x": 0.6, "y": 0.0}}}
    assert state_from_scenario(sc) == ManipState("closed", "outside", "inside")
    assert state_from_scenario({"task": "BLOCKS", "objects": {}}) == BlockState()
    with pytest.raises(ValueError, match="state_from_scenario"):
        state_from_scenario({"task": "ABC", "objects": {"cup": {"region": "shelf"}}})
