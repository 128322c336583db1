"""argparse types the commands share (every layer's parser may use them)."""

from __future__ import annotations

import argparse
import re

# a name that becomes a path component (run directories, sweep and group names, Optuna studies): letters, digits,
# '_', '-', '.', not starting with '.' (no "..", no hidden files), checked with fullmatch ("x\n" is no name)
SAFE_NAME = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9_.-]{0,127}")


def safe_name(value) -> str | None:
    """``value`` if it is a SAFE_NAME, else None (the caller says which field, in its own words)."""
    return value if isinstance(value, str) and SAFE_NAME.fullmatch(value) else None


def positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {v}")
    return v


def integer(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None


def seed_type(text: str) -> int:
    """argparse type of every --seed: numpy and Optuna take seeds in [0, 2**32)."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if not 0 <= v < 2**32:
        raise argparse.ArgumentTypeError(f"a seed must lie in [0, 2**32), got {v}")
    return v
