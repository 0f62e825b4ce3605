"""The contract module against the paper's Table 4 (docs/design.md)."""
import pytest

from sil_common import contract as c


def test_manipulation_symbols_match_paper_table4():
    assert c.MANIP_TABLE.decode(range(12)) == "ABCDEFGHIJ_#"
    assert c.MANIP_TABLE.index("_") == 10 and c.MANIP_TABLE.index("#") == 11


def test_block_symbols_numbered_0_to_5():
    assert c.BLOCK_TABLE.encode("BRYGP_") == [0, 1, 2, 3, 4, 5]


def test_unknown_symbol_and_task_are_clear_errors():
    with pytest.raises(ValueError, match="unknown symbol 'Z'"):
        c.MANIP_TABLE.index("Z")
    with pytest.raises(ValueError, match="unknown task 'XYZ'"):
        c.task_spec("XYZ")


def test_every_action_has_an_approach():
    assert set(c.APPROACH_OF) == set(c.ACTIONS)
    assert set(c.APPROACH_OF.values()) == set(c.APPROACHES)
