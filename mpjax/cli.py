"""The ``mpjax`` command.

Each area owns its sub-commands in its own module, which exposes
``register(subparsers)``: it adds its parsers and sets ``func`` (called with the parsed
namespace, returning an exit status or None). Modules import JAX lazily inside ``func``
so ``mpjax --help`` stays fast.

Errors: a :class:`~mpjax.errors.UserError` anywhere becomes one line
``mpjax: error: <message>`` on stderr and exit status 2 — never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from mpjax.errors import UserError

# (module, what it adds)
COMMAND_MODULES = (
    "mpjax.quickstart",  # mpjax quickstart
    "mpjax.pi.cli",  # mpjax pi train|eval|sweep
    "mpjax.sim.cli",  # mpjax data generate|show
    "mpjax.pc.cli",  # mpjax pc train|eval
    "mpjax.metrics.cli",  # mpjax metrics neighborhood
)


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one clear line, exit 2 (argparse's own convention)
        self.print_usage(sys.stderr)
        self.exit(2, f"mpjax: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="mpjax",
        description="Path integration, predictive coding and map metrics in JAX.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        status = args.func(args)
    except UserError as err:
        print(f"mpjax: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(
            "mpjax: interrupted (checkpoints written so far are intact)",
            file=sys.stderr,
        )
        return 130
    return int(status or 0)


if __name__ == "__main__":
    sys.exit(main())
