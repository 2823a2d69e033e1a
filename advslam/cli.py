"""The ``advslam`` command: a thin layer over the package.

Each subsystem registers its subcommands from its own ``cli`` module (``register(subparsers)``), which
imports heavy dependencies (torch, Open3D) only inside the handlers, so ``advslam --help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from advslam.errors import AdvslamError

#: Modules that add subcommands, in help order.
_COMMAND_MODULES = [
    "advslam.data.cli",
    "advslam.eval.cli",
    "advslam.slam.cli",
    "advslam.detect.cli",
    "advslam.attacks.cli",
    "advslam.experiment_cli",
    "advslam.batch_cli",
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="advslam", description=__doc__.splitlines()[0])
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", required=True)
    for name in _COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args) or 0)
    except AdvslamError as exc:
        print(f"advslam {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"advslam {args.command}: interrupted; finished work is kept, run again to resume",
              file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
