"""Helpers shared by subcommands: ``--param k=v`` parsing, validated counts and strict JSON output."""

from __future__ import annotations

import argparse
import ast
import json
import os
import re
import sys
from typing import Any, Callable, Dict, List, Optional

from mocapbench.config import DATA_ENV
from mocapbench.errors import MocapbenchError


def parse_value(text: str) -> Any:
    """'3' -> 3, '0.5' -> 0.5, 'true' -> True, '[1,2]' -> [1, 2], anything else a string."""
    lowered = text.strip().lower()
    if lowered in ("true", "false"):
        return lowered == "true"
    if lowered in ("none", "null"):
        return None
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        return text


def parse_params(items: Optional[List[str]]) -> Dict[str, Any]:
    out: Dict[str, Any] = {}
    for item in items or []:
        if "=" not in item:
            raise MocapbenchError(f"--param takes key=value, got {item!r}")
        key, value = item.split("=", 1)
        out[key.strip()] = parse_value(value)
    return out


def add_param_option(parser) -> None:
    parser.add_argument("--param", "-p", action="append", metavar="KEY=VALUE", default=[],
                        help="a method parameter (repeatable); in a chain, STAGE.KEY=VALUE")


def add_data_option(parser) -> None:
    parser.add_argument("--data-dir", default=None,
                        help="root of the real data sets (default: $MOCAPBENCH_DATA)")


def apply_data_option(args) -> None:
    """--data-dir overrides $MOCAPBENCH_DATA for this process and the workers it starts."""
    if getattr(args, "data_dir", None):
        os.environ[DATA_ENV] = os.path.abspath(os.path.expanduser(args.data_dir))


def print_json(obj: Any, out=None) -> None:
    """Print ``obj`` as strict JSON; a NaN or infinity (which JSON cannot carry) is an error,
    raised before anything is printed."""
    try:
        text = json.dumps(obj, indent=2, sort_keys=False, allow_nan=False)
    except ValueError as exc:
        raise MocapbenchError(f"the result holds a NaN or infinite number, which JSON cannot carry ({exc})") from None
    (out or sys.stdout).write(text + "\n")


# -- counts --------------------------------------------------------------------------
#: Upper bounds of the CLI's counts, each with the reason it exists.
MAX_SEEDS = 1000
WHY_SEEDS = "each seed is one more full pass over every test clip"
MAX_WORKERS = 1024
WHY_WORKERS = "more worker processes than any one machine or cluster here runs usefully"
MAX_ITERATIONS = 100_000_000
WHY_ITERATIONS = "a guard against a typo: that is months of training"
MAX_SEED = 2**63 - 1


def count(low: int = 1, high: Optional[int] = None, why: str = "") -> Callable[[str], int]:
    """An argparse ``type`` for an integer in [low, high]: ``--seeds`` takes
    ``count(1, MAX_SEEDS, "each seed is a full pass over the test split")``. The message
    of a bad value names the bound and, for the upper one, why it is there."""
    def parse(text: str) -> int:
        if not re.fullmatch(r"[+-]?[0-9]+", str(text).strip()):
            raise argparse.ArgumentTypeError(f"{text!r} is not a whole number")
        value = int(str(text).strip())
        if value < low:
            raise argparse.ArgumentTypeError(f"{value} is too small: at least {low}")
        if high is not None and value > high:
            raise argparse.ArgumentTypeError(f"{value} is too large: at most {high:,}" + (f" ({why})" if why else ""))
        return value

    parse.__name__ = "count"  # argparse names the type in its messages
    return parse


def seed_type() -> Callable[[str], int]:
    """A noise / initialisation seed: a whole number in [0, 2**63 - 1] (what numpy accepts)."""
    return count(0, MAX_SEED, "numpy seeds are non-negative 64-bit integers")
