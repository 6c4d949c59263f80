"""The stack syntax (control.stack): the paper's stack, weights, optional
parentheses, errors that name the position."""

import pytest

from icub_teleop.control.stack import StackTerm, format_stack, parse_stack
from icub_teleop.errors import StackSyntaxError

PAPER = "(lFoot + rFoot + head) / (com + base + torso + lArm + rArm)"
NAMES = ["lFoot", "rFoot", "head", "com", "base", "torso", "lArm", "rArm"]


def test_parse_the_papers_stack():
    levels = parse_stack(PAPER, NAMES)
    assert [[t.name for t in lev] for lev in levels] == [
        ["lFoot", "rFoot", "head"], ["com", "base", "torso", "lArm", "rArm"]]
    assert all(t.weight == 1.0 for lev in levels for t in lev)
    assert parse_stack(format_stack(levels), NAMES) == levels


def test_parse_weights_and_optional_parentheses():
    levels = parse_stack("lFoot + rFoot / 0.5*com + 2e-1 * base / (torso)", NAMES)
    assert levels == [[StackTerm("lFoot"), StackTerm("rFoot")],
                      [StackTerm("com", 0.5), StackTerm("base", 0.2)],
                      [StackTerm("torso")]]
    assert format_stack(levels) == "(lFoot + rFoot) / (0.5*com + 0.2*base) / (torso)"


@pytest.mark.parametrize("expr, message, position", [
    ("(lFoot + rFoot + hed) / (com)", "unknown task 'hed'", 17),
    ("(lFoot + rFoot", "expected '+' or ')', found end of expression", 14),
    ("lFoot ++ rFoot", "expected a task name, found '+'", 7),
    ("lFoot / / com", "expected a task name, found '/'", 8),
    ("0.5 com", "expected '*' after a weight, found 'com'", 4),
    ("0*com", "weight must be > 0", 0),
    ("lFoot com", "expected '+', '/' or end of expression, found 'com'", 6),
    ("lFoot + $com", "unexpected character '$'", 8),
    ("   ", "empty stack", 0),
    ("lFoot / (com + lFoot)", "task 'lFoot' appears twice", 15),
    ("(lFoot) (com)", "expected '+', '/' or end of expression, found '('", 8),
])
def test_parser_errors_name_the_position(expr, message, position):
    with pytest.raises(StackSyntaxError) as info:
        parse_stack(expr, NAMES)
    text = str(info.value)
    assert message in text
    assert f"at position {position}" in text
    # the caret line points at the position
    assert text.splitlines()[-1] == "    " + " " * position + "^"
