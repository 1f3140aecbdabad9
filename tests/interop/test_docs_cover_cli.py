"""docs/cli.md and README.md describe every command and every option of the parser."""

from __future__ import annotations

import argparse
from pathlib import Path

from bagnold.cli import build_parser

ROOT = Path(__file__).resolve().parents[2]


def commands_and_options() -> dict[str, list[str]]:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return {name: [opt for action in command._actions for opt in action.option_strings
                   if opt.startswith("--") and opt != "--help"]
            for name, command in sub.choices.items()}


def missing_from(text: str, wanted: dict[str, list[str]]) -> list[str]:
    """Commands without a ``## `bagnold NAME` `` section, and options not named in theirs."""
    missing = []
    for name, options in wanted.items():
        heading = f"## `bagnold {name}`"
        if heading not in text:
            missing.append(name)
            continue
        section = text.split(heading, 1)[1].split("\n## ", 1)[0]
        missing += [f"{name} {opt}" for opt in options if f"`{opt}" not in section]
    return missing


def test_cli_page_documents_every_command_and_option() -> None:
    assert missing_from((ROOT / "docs" / "cli.md").read_text(), commands_and_options()) == []


def test_readme_has_an_example_of_every_command() -> None:
    readme = (ROOT / "README.md").read_text()
    assert [name for name in commands_and_options() if f"bagnold {name}" not in readme] == []


def test_coverage_check_can_fail() -> None:
    text = "## `bagnold run`\n`--out` only\n## `bagnold other`\n`--steps`\n"
    assert missing_from(text, {"run": ["--out", "--steps"], "gone": []}) == ["run --steps",
                                                                            "gone"]
