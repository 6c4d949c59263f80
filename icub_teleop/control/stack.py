"""The stack of tasks, written as in the paper: `/` strict (hard) priority
between levels, highest first; `+` tasks adding up in one level with their
weights (soft priority); `w*name` scales a task's weight (w > 0);
parentheses around a level are optional:

    (lFoot + rFoot + head) / (com + 0.5*base + torso + lArm + rArm)

`parse_stack` gives the levels as lists of StackTerm; `format_stack` writes
them back (parse_stack(format_stack(levels)) == levels).
"""

import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Optional

import numpy as np

from ..errors import StackSyntaxError

__all__ = ["StackSyntaxError", "StackTerm", "format_stack", "parse_stack"]


@dataclass(frozen=True)
class StackTerm:
    """One task of a level: its name and the factor on its own weight."""

    name: str
    weight: float = 1.0  # multiplies the task's own weight


_TOKEN = re.compile(r"\s*(?:(?P<num>(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)"
                    r"|(?P<name>[A-Za-z_][A-Za-z0-9_]*)|(?P<op>[()+/*])|(?P<bad>\S))")


def _error(expr: str, pos: int, msg: str) -> StackSyntaxError:
    caret = " " * pos + "^"
    return StackSyntaxError(f"stack {expr!r}: {msg} at position {pos}\n    {expr}\n    {caret}")


def parse_stack(expr: str, known: Optional[Sequence[str]] = None) -> list[list[StackTerm]]:
    """Parse `(lFoot + rFoot + head) / (com + 0.5*base)` into levels of terms.

    `/` separates levels (first = highest priority), `+` adds tasks to a level,
    `w*name` scales a task's weight (w > 0). Parentheses around a level are
    optional. Raises StackSyntaxError naming the position for bad syntax, an
    unknown task (when `known` is given) or a task used twice."""
    tokens: list[tuple[str, str, int]] = []
    pos = 0
    while pos < len(expr):
        m = _TOKEN.match(expr, pos)
        if m is None:  # only trailing whitespace left
            break
        kind = m.lastgroup
        start = m.start(kind)
        if kind == "bad":
            raise _error(expr, start, f"unexpected character {m.group(kind)!r}")
        tokens.append((kind, m.group(kind), start))
        pos = m.end()
    tokens.append(("end", "", len(expr)))
    i = 0

    def peek() -> tuple[str, str, int]:
        return tokens[i]

    def take(kind: str, value: Optional[str] = None, what: str = "") -> tuple[str, str, int]:
        nonlocal i
        t = tokens[i]
        if t[0] != kind or (value is not None and t[1] != value):
            found = "end of expression" if t[0] == "end" else repr(t[1])
            raise _error(expr, t[2], f"expected {what or repr(value)}, found {found}")
        i += 1
        return t

    def term() -> StackTerm:
        t = peek()
        weight = 1.0
        if t[0] == "num":
            take("num")
            weight = float(t[1])
            if not (np.isfinite(weight) and weight > 0.0):
                raise _error(expr, t[2], f"weight must be > 0, got {t[1]}")
            take("op", "*", "'*' after a weight")
        name = take("name", what="a task name")
        if known is not None and name[1] not in known:
            raise _error(expr, name[2],
                         f"unknown task {name[1]!r} (known: {', '.join(sorted(known))})")
        return StackTerm(name[1], weight)

    def level() -> list[tuple[StackTerm, int]]:
        paren = peek()[0] == "op" and peek()[1] == "("
        if paren:
            take("op", "(")
        terms = [(term(), tokens[i - 1][2])]
        while peek()[0] == "op" and peek()[1] == "+":
            take("op", "+")
            terms.append((term(), tokens[i - 1][2]))
        if paren:
            take("op", ")", "'+' or ')'")
        return terms

    if peek()[0] == "end":
        raise _error(expr, 0, "empty stack")
    levels = [level()]
    while peek()[0] == "op" and peek()[1] == "/":
        take("op", "/")
        levels.append(level())
    t = peek()
    if t[0] != "end":
        raise _error(expr, t[2], f"expected '+', '/' or end of expression, found {t[1]!r}")
    seen: set[str] = set()
    for lev in levels:
        for st, p in lev:
            if st.name in seen:
                raise _error(expr, p, f"task {st.name!r} appears twice")
            seen.add(st.name)
    return [[st for st, _ in lev] for lev in levels]


def format_stack(levels: Sequence[Sequence[StackTerm]]) -> str:
    """The stack expression of `levels`, every level in parentheses."""
    def t(s: StackTerm) -> str:
        return s.name if s.weight == 1.0 else f"{s.weight:g}*{s.name}"
    return " / ".join("(" + " + ".join(t(s) for s in lev) + ")" for lev in levels)
