"""MkDocs hook: the CLI reference (docs/cli.md) generated from tiltcal's argparse parser.

Each ``<!-- cli: COMMAND -->`` line of a page becomes that command's ``--help`` (``<!-- cli: -->`` the
top-level one), so the reference cannot drift from the parser.
"""

import re

from tiltcal.cli.parser import HelpFormatter, build_parser

MARKER = re.compile(r"^<!-- cli: ?([\w -]*) -->$", re.M)


def _help(parser, path: list[str]) -> str:
    for name in path:
        sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
        parser = sub.choices[name]
    parser.formatter_class = lambda prog: HelpFormatter(prog, width=100)  # the same page on any terminal
    return parser.format_help()


def on_page_markdown(markdown: str, page, config, files) -> str:  # noqa: ARG001 (MkDocs' hook signature)
    if not MARKER.search(markdown):
        return markdown
    parser = build_parser()
    return MARKER.sub(lambda m: "```text\n" + _help(parser, m.group(1).split()).rstrip() + "\n```", markdown)
