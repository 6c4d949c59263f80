"""The user documentation against the code it describes.

- README.md's command-line synopsis (the fenced block between
  `<!-- cli-synopsis -->` and `<!-- /cli-synopsis -->`) against the parser of
  `icub-teleop` (`icub_teleop.app.cli.make_parser()`): every subcommand, every
  option and every positional argument appears, each option with a value
  placeholder exactly when it takes a value and in brackets exactly when it is
  optional, and nothing appears that argparse does not know.
- README.md stays a page (at most 250 lines) and names every scenario of
  `diagrams/`.
- Every relative link and image in README.md, CONTRIBUTING.md and docs/*.md
  points at a file or folder of the repository.
"""

import argparse
import re
from pathlib import Path

import pytest

from icub_teleop.app.cli import make_parser

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
BEGIN, END = "<!-- cli-synopsis -->", "<!-- /cli-synopsis -->"
HELP = {"-h", "--help"}
# A value placeholder: SCENARIO, S, RUN_DIR, FILE.mvnx, {a,b}.
PLACEHOLDER = re.compile(r"^(?:[A-Z][A-Z0-9_]*(?:\.[a-z]+)?|\{[^}]*\})$")
TOKEN = re.compile(r"\[|\]|\||[^\s\[\]|]+")


def synopsis(text: str) -> str:
    """The fenced code block between the synopsis markers."""
    assert text.count(BEGIN) == 1 and text.count(END) == 1, \
        f"README.md must hold exactly one {BEGIN} ... {END} pair"
    inner = text.split(BEGIN, 1)[1].split(END, 1)[0].strip()
    assert inner.startswith("```") and inner.endswith("```"), \
        "the synopsis must be one fenced code block between the markers"
    return inner.split("\n", 1)[1].rsplit("```", 1)[0]


def commands(block: str) -> list[list[str]]:
    """The block's commands as token lists (program name dropped). A command
    starts on a line beginning with `icub-teleop`; indented lines continue it."""
    out: list[list[str]] = []
    for line in block.splitlines():
        if not line.strip():
            continue
        if line.startswith("icub-teleop"):
            out.append(TOKEN.findall(line)[1:])
        else:
            assert line[:1].isspace() and out, f"synopsis line outside a command: {line!r}"
            out[-1].extend(TOKEN.findall(line))
    return out


class Usage:
    """What one command line of the synopsis says: options with whether they are
    bracketed and their value placeholder (None for a flag), and the bare
    placeholders (positional arguments) with whether they are bracketed."""

    def __init__(self, tokens: list[str]):
        self.options: dict[str, tuple[bool, str | None]] = {}
        self.positionals: dict[str, bool] = {}
        self.unknown: list[str] = []
        depth, k = 0, 0
        while k < len(tokens):
            tok = tokens[k]
            if tok == "[":
                depth += 1
            elif tok == "]":
                depth -= 1
                assert depth >= 0, f"unbalanced ']' in {' '.join(tokens)}"
            elif tok in ("|", "..."):
                pass
            elif tok.startswith("-"):
                value = None
                if k + 1 < len(tokens) and PLACEHOLDER.match(tokens[k + 1]):
                    value = tokens[k + 1]
                    k += 1
                assert tok not in self.options, f"{tok} written twice"
                self.options[tok] = (depth > 0, value)
            elif PLACEHOLDER.match(tok):
                self.positionals[tok] = depth > 0
            else:
                self.unknown.append(tok)
            k += 1
        assert depth == 0, f"unbalanced '[' in {' '.join(tokens)}"


def positional_names(action: argparse.Action) -> set[str]:
    """How the synopsis may name a positional: its metavar, or its dest in
    capitals (singular too when it takes several values)."""
    names = {action.metavar} if isinstance(action.metavar, str) else set()
    names.add(action.dest.upper())
    if action.nargs in ("*", "+"):
        names |= {n[:-1] for n in names if n.endswith("S")}
    return names


def check_usage(name: str, parser: argparse.ArgumentParser, usage: Usage) -> list[str]:
    """Every disagreement between `usage` and `parser`, one sentence each."""
    problems = [f"{name}: {tok!r} is neither an option nor a placeholder"
                for tok in usage.unknown]
    written = set(usage.options)
    known: set[str] = set()
    seen_positionals: set[str] = set()
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            continue
        strings = set(action.option_strings)
        if not strings:                                   # a positional argument
            names = positional_names(action) & set(usage.positionals)
            if not names:
                problems.append(f"{name}: positional {action.dest!r} missing "
                                f"(write one of {sorted(positional_names(action))})")
                continue
            optional = action.nargs in ("?", "*")
            for n in names:
                seen_positionals.add(n)
                if usage.positionals[n] != optional:
                    problems.append(f"{name}: {n} must be "
                                    f"{'in' if optional else 'out of'} brackets")
            continue
        known |= strings
        if strings <= HELP:
            continue
        shown = sorted(strings & written)
        if not shown:
            problems.append(f"{name}: option {'/'.join(sorted(strings))} missing")
            continue
        takes_value = action.nargs != 0
        for opt in shown:
            bracketed, value = usage.options[opt]
            if takes_value and value is None:
                problems.append(f"{name}: {opt} takes a value: write a placeholder after it")
            if not takes_value and value is not None:
                problems.append(f"{name}: {opt} is a flag, but {value} follows it")
            if bracketed == bool(action.required):
                problems.append(f"{name}: {opt} must be "
                                f"{'out of' if action.required else 'in'} brackets")
    for opt in sorted(written - known):
        problems.append(f"{name}: {opt} is not an option argparse knows")
    for n in sorted(set(usage.positionals) - seen_positionals):
        problems.append(f"{name}: placeholder {n} is no positional argparse knows")
    return problems


def subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}


def test_readme_synopsis_is_the_parsers():
    parser = make_parser()
    subs = subparsers(parser)
    assert subs, "make_parser() has no subcommands"
    by_command: dict[str, list[list[str]]] = {}
    top_level: list[str] = []
    problems = []
    for tokens in commands(synopsis(README.read_text(encoding="utf-8"))):
        assert tokens, "an empty `icub-teleop` line"
        head = tokens[0]
        if head.startswith("-") or head == "[":
            top_level.extend(tokens)
        elif head in subs:
            by_command.setdefault(head, []).append(tokens[1:])
        else:
            problems.append(f"`icub-teleop {head}` is no subcommand argparse knows")
    for name, sub in subs.items():
        if name not in by_command:
            problems.append(f"subcommand {name!r} missing from the synopsis")
            continue
        for tokens in by_command[name]:
            problems += check_usage(name, sub, Usage(tokens))
    # The program's own options (--version, ...), on lines of their own: each
    # appears, nothing unknown. Whether one is bracketed is not checked, since
    # each such line is a complete command of its own.
    own = {s for a in parser._actions for s in a.option_strings}
    written = {t for t in top_level if t.startswith("-")}
    problems += [f"program option {o} missing" for o in sorted(own - HELP - written)]
    problems += [f"program option {o} is not one argparse knows" for o in sorted(written - own)]
    assert not problems, "README synopsis vs make_parser():\n  " + "\n  ".join(problems)


def test_synopsis_checker_catches_what_it_must():
    """The checker itself: an option left out, one argparse does not know, a
    flag written with a value, a value option without one, a required option
    bracketed and a positional missing are each reported."""
    p = argparse.ArgumentParser(prog="x")
    p.add_argument("src")
    p.add_argument("--out", required=True)
    p.add_argument("--loop", action="store_true")
    p.add_argument("--speed", type=float)
    good = "SRC --out DIR [--loop] [--speed X]"
    assert check_usage("x", p, Usage(TOKEN.findall(good))) == []
    cases = {
        "SRC --out DIR [--loop]": "option --speed missing",
        "SRC --out DIR [--loop] [--speed X] [--fast]": "--fast is not an option",
        "SRC --out DIR [--loop N] [--speed X]": "--loop is a flag",
        "SRC --out DIR [--loop] [--speed]": "--speed takes a value",
        "SRC [--out DIR] [--loop] [--speed X]": "--out must be out of brackets",
        "--out DIR [--loop] [--speed X]": "positional 'src' missing",
        "SRC OTHER --out DIR [--loop] [--speed X]": "placeholder OTHER",
    }
    for text, expected in cases.items():
        problems = check_usage("x", p, Usage(TOKEN.findall(text)))
        assert any(expected in m for m in problems), (text, problems)


def test_readme_is_a_page():
    n = len(README.read_text(encoding="utf-8").splitlines())
    assert n <= 250, f"README.md has {n} lines; the rest belongs in docs/"


def test_readme_names_every_scenario():
    text = README.read_text(encoding="utf-8")
    scenarios = sorted(p.stem for p in (ROOT / "diagrams").glob("*.yaml"))
    assert scenarios
    missing = [s for s in scenarios if f"`{s}`" not in text]
    assert not missing, f"scenarios of diagrams/ not in README.md: {missing}"


LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")


def doc_files() -> list[Path]:
    return [README, ROOT / "CONTRIBUTING.md", *sorted((ROOT / "docs").glob("*.md"))]


@pytest.mark.parametrize("doc", doc_files(), ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_resolve_inside_the_repository(doc):
    text = doc.read_text(encoding="utf-8")
    text = re.sub(r"```.*?```", "", text, flags=re.S)          # code blocks are not links
    broken = []
    for target in LINK.findall(text):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target) or target.startswith("#"):
            continue                                           # URL, mailto:, anchor
        path = (doc.parent / target.split("#", 1)[0]).resolve()
        if not path.is_relative_to(ROOT) or not path.exists():
            broken.append(target)
    assert not broken, f"{doc.relative_to(ROOT)}: links that resolve to no file of the repository: {broken}"
