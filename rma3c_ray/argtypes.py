"""argparse types the commands share (every layer's parser may use them)."""

from __future__ import annotations

import argparse
import json
import re
import sys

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


def seed_list(text: str) -> list[int]:
    """argparse type of a comma-separated list of seeds (``0,2,4``): distinct, each a valid seed."""
    parts = [x.strip() for x in text.split(",")]
    if not text.strip() or any(not x for x in parts):
        raise argparse.ArgumentTypeError(f"expected comma-separated seeds such as 0,1,2, got {text!r}")
    seeds = [seed_type(x) for x in parts]
    if len(set(seeds)) != len(seeds):
        raise argparse.ArgumentTypeError(f"a seed is listed twice in {text!r}")
    return sorted(seeds)


def name_list(text: str) -> list[str]:
    """argparse type of a comma-separated list of distinct names (``paper,authors``)."""
    parts = [x.strip() for x in text.split(",")]
    if not text.strip() or any(not x for x in parts):
        raise argparse.ArgumentTypeError(f"expected comma-separated names such as a,b, got {text!r}")
    if len(set(parts)) != len(parts):
        raise argparse.ArgumentTypeError(f"a name is listed twice in {text!r}")
    return parts


# --json: the command's result alone on stdout (progress goes to stderr); cli.main sets where results go
_RESULTS = {"out": None}


def add_json_flag(p) -> None:
    p.add_argument("--json", action="store_true",
                   help="stdout holds only the final JSON result; progress and notes go to stderr")


def print_result(obj) -> None:
    """The command's final JSON result: on the real stdout even while ``--json`` sends progress to stderr."""
    print(json.dumps(obj, default=str), file=_RESULTS["out"] or sys.stdout, flush=True)
