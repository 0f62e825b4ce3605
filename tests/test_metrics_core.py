"""Metrics against hand-worked examples, including the paper's compact examples (Table 4)."""
import math
import random

import pytest

from symbol_predictor import metrics as m


def test_paper_compact_examples():
    assert m.compact("EEEEBBBAAACCCCDDDFF____") == "EBACDF_"
    assert m.compact("__YYY___BB_GGG__RRR_PP___") == "_Y_B_G_R_P_"
    assert m.compact("") == "" and m.compact("A") == "A"


def test_segments():
    assert m.segments("AAB__") == [("A", 0, 2), ("B", 2, 3), ("_", 3, 5)]


def _lev_reference(a, b):
    d = list(range(len(b) + 1))
    for i, ca in enumerate(a, 1):
        prev, d[0] = d[0], i
        for j, cb in enumerate(b, 1):
            prev, d[j] = d[j], min(d[j] + 1, d[j - 1] + 1, prev + (ca != cb))
    return d[-1]


def test_levenshtein_hand_and_random():
    assert m.levenshtein("kitten", "sitting") == 3
    assert m.levenshtein("", "abc") == 3 and m.levenshtein("abc", "") == 3
    assert m.levenshtein("EBCADF_", "EBACDF_") == 2
    rng = random.Random(0)
    for _ in range(200):
        a = "".join(rng.choice("AB_") for _ in range(rng.randint(0, 12)))
        b = "".join(rng.choice("AB_") for _ in range(rng.randint(0, 12)))
        assert m.levenshtein(a, b) == _lev_reference(a, b)
        assert m.levenshtein(list(a), list(b)) == _lev_reference(a, b)


def test_symbol_error_pools_frames_over_sequences():
    assert m.symbol_error(["AAAB", "CC"], ["AABB", "CC"]) == pytest.approx(1 / 6)


def test_structure_error_one_stray_frame_counts():
    true = ["EEBBAACCDDFF__", "GGGCCC"]
    pred = ["EEBBAACCDDFF__", "GGCGCC"]           # one stray frame in the second
    assert m.structure_error(pred, true) == 0.5


def test_edit_distance_on_paper_examples():
    # Manipulation: A and C swapped in the compact form -> 2 edits / 7 symbols.
    true = "EEEEBBBAAACCCCDDDFF____"
    pred = "EEEEBBBCCCAAAADDDFF____"
    assert m.compact(pred) == "EBCADF_"
    assert m.edit_distance([pred], [true]) == pytest.approx(2 / 7)
    # Blocks: G and R swapped -> 2 edits / 11 symbols; averaged with a perfect sequence.
    tb = "__YYY___BB_GGG__RRR_PP___"
    pb = "__YYY___BB_RRR__GGG_PP___"
    assert m.edit_distance([pb, tb], [tb, tb]) == pytest.approx((2 / 11 + 0) / 2)
    # Raw-frame variant: 6 substituted frames of 25.
    assert m.edit_distance([pb], [tb], raw=True) == pytest.approx(6 / 25)


def test_edit_score_ignores_background_by_default():
    true, pred = "AAAABBBB__", "AAABABBBB_"
    assert m.edit_score([pred], [true]) == pytest.approx(1 - 2 / 4)
    assert m.edit_score(["____"], ["____"]) == 1.0
    # With `_` counted as a class, the trailing `_` segment is matched too: 1 - 2 / 5.
    assert m.edit_score([pred], [true], background=()) == pytest.approx(1 - 2 / 5)


def test_f1_at_thresholds():
    true, pred = "AAAABBBB__", "AAABBBBBB_"     # IoU(A) = 3/4, IoU(B) = 4/6
    assert m.f1_at([pred], [true], 0.5) == pytest.approx(1.0)
    assert m.f1_at([pred], [true], 0.7) == pytest.approx(0.5)    # tp 1, fp 1, fn 1
    assert m.f1_at([pred], [true], 0.8) == 0.0
    # A duplicate predicted segment can match a true segment only once.
    assert m.f1_at(["AA_AA"], ["AAAAA"], 0.1) == pytest.approx(2 * 0.5 * 1 / 1.5)
    with pytest.raises(ValueError, match="threshold"):
        m.f1_at([pred], [true], 0.0)


def test_over_segmentation():
    assert m.over_segmentation(["ABAB", "CC"], ["AABB", "CC"]) == pytest.approx(5 / 3)


def test_switch_delay():
    true = "AAAABBBBBB"
    assert m.switch_delay(["AAAAAABBBB"], [true]) == (2.0, 0.0)
    assert m.switch_delay(["AAAABABBBB"], [true]) == (2.0, 0.0)     # flicker is not a switch
    assert m.switch_delay(["AABBBBBBBB"], [true]) == (-2.0, 0.0)    # anticipated
    d, miss = m.switch_delay(["AAAAAAAAAA"], [true])
    assert math.isnan(d) and miss == 1.0


def test_evaluate_perfect_and_bad_input():
    seqs = ["__GGGCCC##", "EEBBAA"]
    r = m.evaluate(seqs, seqs)
    assert r["symbol_error"] == r["structure_error"] == r["edit_distance"] == 0.0
    assert r["f1@50"] == r["edit_score"] == r["over_segmentation"] == 1.0
    assert r["switch_delay"] == 0.0
    with pytest.raises(ValueError, match="differ in length"):
        m.symbol_error(["AB"], ["ABC"])
    with pytest.raises(ValueError, match="lists of sequences"):
        m.structure_error("AB", "AB")
    with pytest.raises(ValueError, match="equally many"):
        m.edit_distance(["AB"], [])


def test_first_action_error_splits_the_structure_error():
    true = "__GGGHH__#"
    preds = ["__HHGHH__#",      # starts with the other action: first-action and structure error
             "__GGGHHG_#",      # right start, a stray segment later: structure error only
             "____GHH__#",      # late but right: no error of either kind
             "_________#"]      # no action at all: the first foreground symbol is '#'
    trues = [true] * 4
    assert m.first_action_error(preds, trues) == 0.5
    assert m.structure_error(preds, trues) == 0.75
    assert m.first_action_error(["____"], ["____"]) == 0.0     # neither has an action
    assert m.evaluate(preds, trues)["first_action_error"] == 0.5
