"""argparse types and option groups the subcommands share: values are checked before any work starts."""

from __future__ import annotations

import argparse


def non_negative(text: str) -> int:
    """argparse type: a whole number >= 0."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"{value} is negative; give a whole number >= 0")
    return value


def positive(text: str) -> int:
    """argparse type: a whole number >= 1."""
    value = non_negative(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} must be >= 1")
    return value


def add_frame_range(p: argparse.ArgumentParser) -> None:
    p.add_argument("--max-frames", type=positive, default=None, help="frames to run (default: all)")
    p.add_argument("--start", type=non_negative, default=0, help="first frame (default 0)")
