"""MkDocs hook: the pages that are made from the code at build time, so that they cannot drift.

- ``cli.md``: its marker ``<!-- generated: datagen-cli -->`` becomes the reference of every
  ``datagen`` command, read from the argparse parser that ``datagen`` itself runs
  (``gpnet_datagen.datagen.cli.build_parser``): usage, then one row per option with its
  choices, default and help.
- ``api.md``: its marker ``<!-- generated: api -->`` becomes one mkdocstrings entry per public
  name of ``gpnet_datagen`` (its ``__all__``), each under the module that defines it.
"""

from __future__ import annotations

import argparse
import os
from typing import Any

CLI_MARKER = "<!-- generated: datagen-cli -->"
API_MARKER = "<!-- generated: api -->"


def _cell(text: str) -> str:
    return " ".join(str(text).split()).replace("|", "\\|")


def _option_row(action: argparse.Action, prog: str) -> str:
    if action.option_strings:
        names = ", ".join(f"`{name}`" for name in action.option_strings)
    else:
        names = f"`{action.metavar or action.dest}`"
    if action.nargs == 0:
        value = ""
    elif action.choices is not None:
        value = " \\| ".join(f"`{choice}`" for choice in action.choices)
    else:
        value = f"`{action.metavar or action.dest.upper()}`"
    default = action.default
    if action.nargs == 0 or default is None or default is argparse.SUPPRESS:
        default_text = ""
    else:
        default_text = f"`{default}`"
    # the help's %-fields filled as argparse fills them for --help
    params = dict(vars(action), prog=prog)
    if action.choices is not None:
        params["choices"] = ", ".join(str(choice) for choice in action.choices)
    help_text = "" if action.help in (None, argparse.SUPPRESS) else action.help % params
    return f"| {names} | {value} | {default_text} | {_cell(help_text)} |"


def cli_reference() -> str:
    """Markdown for every subcommand of ``datagen``, from the parser ``datagen`` runs."""
    os.environ["COLUMNS"] = "96"  # argparse wraps usage to the terminal's width: fix it
    from gpnet_datagen.datagen.cli import build_parser

    parser = build_parser()
    (commands,) = (a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    helps = {choice.dest: choice.help for choice in commands._choices_actions}
    out = ["```text", parser.format_usage().strip(), "```", ""]
    for name, sub in commands.choices.items():
        out += [f"### datagen {name}", "", _cell(helps.get(name) or sub.description or ""), ""]
        out += ["```text", sub.format_usage().strip(), "```", ""]
        rows = [a for a in sub._actions if not isinstance(a, argparse._HelpAction)]
        if rows:
            out += ["| option | value | default | what it does |", "|---|---|---|---|"]
            out += [_option_row(action, sub.prog) for action in rows]
            out.append("")
    return "\n".join(out)


def api_reference() -> str:
    """One mkdocstrings entry per public name, in ``__all__``'s order."""
    import gpnet_datagen

    out = []
    for name in gpnet_datagen.__all__:
        if name.startswith("__"):
            continue
        module = gpnet_datagen._EXPORTS[name]
        out += [f"::: {module}.{name}", ""]
    return "\n".join(out)


def on_page_markdown(markdown: str, page: Any, **_: Any) -> str:
    if CLI_MARKER in markdown:
        markdown = markdown.replace(CLI_MARKER, cli_reference())
    if API_MARKER in markdown:
        markdown = markdown.replace(API_MARKER, api_reference())
    return markdown
