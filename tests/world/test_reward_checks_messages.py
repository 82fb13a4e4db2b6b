"""What the static checks of generated reward code say (study/world/rewards/checks.py): each
refusal names its line and what was refused, exactly, and several refusals come in line order.
The design loop shows these messages to the LLM as its feedback, so their wording and their
line numbers are part of the behaviour (the spelling tests beside this one cover what is
refused; these, what is said)."""

from __future__ import annotations

import ast

import pytest

from study.world.rewards.checks import CheckError, _where, check_source

BODY = "def reward(state):\n    return state['energy_j']\n"


@pytest.mark.parametrize("source, message", [
    ("from numpy import *\n" + BODY,
     "line 1: 'from numpy import *' (import the names you use)"),
    ("from numpy import ctypeslib\n" + BODY, "line 1: import of the attribute 'ctypeslib'"),
    ("from numpy import _core\n" + BODY, "line 1: import of '_core' (no names beginning with '_')"),
    ("import numpy as _np\n" + BODY, "line 1: alias '_np' (no names beginning with '_')"),
    ("import os\n" + BODY, "line 1: import of 'os' (only math and numpy may be imported)"),
    ("from . import numpy\n" + BODY,  # a relative import names no module
     "line 1: import from None (only math and numpy may be imported)"),
    ("import numpy as np\n\nx = np.__class__\n" + BODY,
     "line 3: access to the attribute '__class__' (no underscore or dunder attributes)"),
    ("import numpy as np\n\nx = np.ctypeslib\n" + BODY, "line 3: use of the attribute 'ctypeslib'"),
    ("\n\ndef _helper():\n    return 1\n" + BODY,
     "line 3: definition of '_helper' (no names beginning with '_')"),
    ("\n\n\ndef reward(_state):\n    return 0\n",
     "line 4: parameter '_state' (no names beginning with '_')"),
    ("\ndef reward(state):\n    global total\n    return 0\n", "line 3: Global is not allowed"),
    ("\n\nname = 'a__b'\n" + BODY, "line 3: a string containing '__'"),
])
def test_each_refusal_names_its_line_and_what_it_refused(source, message):
    with pytest.raises(CheckError) as refused:
        check_source(source)
    assert str(refused.value) == message


def test_refusals_come_in_line_order_then_in_the_order_they_are_met():
    """The checks walk the tree breadth first: a nested refusal on line 3 is met after a
    top-level one on line 6, and is said first. Two on one line keep the walk's order (the
    assignment's target before its value), not their text's."""
    source = ("def reward(state):\n"
              "    if state:\n"
              "        _a = state.__class__\n"
              "    return 0\n"
              "\n"
              "_b = 1\n")
    with pytest.raises(CheckError) as refused:
        check_source(source)
    assert str(refused.value) == (
        "line 3: use of '_a' (no names beginning with '_'); "
        "line 3: access to the attribute '__class__' (no underscore or dunder attributes); "
        "line 6: use of '_b' (no names beginning with '_')")


@pytest.mark.parametrize("count, suffix", [(5, ""), (6, "; ...")])
def test_at_most_five_refusals_are_said_and_more_are_marked(count, suffix):
    source = "".join(f"_v{i} = {i}\n" for i in range(count)) + BODY
    with pytest.raises(CheckError) as refused:
        check_source(source)
    said = [f"line {i + 1}: use of '_v{i}' (no names beginning with '_')" for i in range(5)]
    assert str(refused.value) == "; ".join(said) + suffix


def test_a_source_without_a_reward_or_with_two_parameters_is_told_so():
    with pytest.raises(CheckError) as missing:
        check_source("def other(state):\n    return 0\n")
    assert str(missing.value) == "no top-level function 'def reward(state)'"
    with pytest.raises(CheckError) as two:
        check_source("def reward(state, more):\n    return 0\n")
    assert str(two.value) == "reward must take exactly one parameter: reward(state)"


def test_a_node_without_a_line_is_placed_at_line_question_mark():
    assert _where(ast.Load()) == "line ?"
    assert _where(ast.parse("x = 1").body[0]) == "line 1"
