"""The ``advslam`` command: a thin layer over the package.

Each subsystem registers its subcommands from its own ``cli`` module (``register(subparsers)``), which
imports heavy dependencies (torch, Open3D) only inside the handlers, so ``advslam --help`` stays fast.
The package's own errors and operating-system errors (a read-only or full disk, a path that is a file) end
in one line on stderr and exit status 2; anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import argparse
import errno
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
    "advslam.study.cli",
    "advslam.batch.cli",
    "advslam.report.cli",
]


#: What to do about an operating-system error, by errno; the default covers the rest.
_OS_ERROR_HINTS = {
    errno.EROFS: "the file system is read-only: choose a writable --out/--to directory, or set ADVSLAM_CACHE "
                 "to a writable cache directory",
    errno.EACCES: "permission denied: choose a writable --out/--to directory (or ADVSLAM_CACHE), or fix the "
                  "permissions",
    errno.EPERM: "operation not permitted: choose a writable --out/--to directory (or ADVSLAM_CACHE)",
    errno.ENOSPC: "no space left on the device: free space or choose another --out/--to directory "
                  "(or ADVSLAM_CACHE); finished work is kept",
    errno.EDQUOT: "disk quota exceeded: free space or choose another --out/--to directory (or ADVSLAM_CACHE)",
    errno.ENOTDIR: "a component of the path is a file, not a directory: name a directory",
    errno.EEXIST: "the path exists and is not a directory: name a directory or remove the file",
    errno.EISDIR: "the path is a directory where a file was expected: name a file",
    errno.ENOENT: "no such file or directory: check the path",
}


def os_error_line(exc: OSError) -> str:
    """One line for an operating-system error: the path(s) involved, what happened and what to do."""
    paths = " -> ".join(str(p) for p in (exc.filename, exc.filename2) if p is not None)
    what = exc.strerror or str(exc) or type(exc).__name__
    if not paths:  # e.g. a socket error: no path to name
        return f"{type(exc).__name__}: {what}"
    return f"{paths}: {what} ({_OS_ERROR_HINTS.get(exc.errno, 'check the path and its permissions')})"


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
    except OSError as exc:
        print(f"advslam {args.command}: error: {os_error_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"advslam {args.command}: interrupted; finished work is kept, run again to resume",
              file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
