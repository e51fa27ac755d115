"""The ``mocapbench`` command. Every module in this package adds one or more subcommands
through ``register(subparsers)``; a subcommand sets ``func`` to the function it runs."""

from __future__ import annotations

import argparse
import ctypes
import importlib
import pkgutil
import sys
import warnings
from typing import List, Optional

from mocapbench import __version__
from mocapbench.errors import MocapbenchError


def build_parser(command: Optional[str] = None) -> argparse.ArgumentParser:
    """The command's parser. With ``command`` the name of a module here (which registers the
    subcommand of that name), only that module is imported: a command does not pay for the
    others' imports (scipy.stats, LSL, the leaderboard); otherwise, as for ``--help`` or a
    misspelt command, every subcommand."""
    parser = argparse.ArgumentParser(
        prog="mocapbench",
        description="Benchmark motion-capture denoisers on shared data, noise and metrics.",
    )
    parser.add_argument("--version", action="version", version=f"mocapbench {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    names = sorted(i.name for i in pkgutil.iter_modules(__path__) if not i.name.startswith("_"))
    for name in [command] if command in names else names:
        importlib.import_module(f"{__name__}.{name}").register(sub)
    return parser


def _one_line_warning(command: str):
    """A ``warnings.showwarning`` that prints ``mocapbench CMD: warning: TEXT`` on one line,
    without the source line a raw Python warning shows."""
    def show(message, category, filename, lineno, file=None, line=None):
        text = " ".join(str(message).split())
        print(f"mocapbench {command}: warning: {text}", file=sys.stderr if file is None else file)
    return show


#: glibc's ``mallopt`` parameters (malloc.h) and the values :func:`_keep_freed_memory` sets.
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
_TRIM_BYTES, _MMAP_BYTES = 1 << 30, 1 << 25


def _keep_freed_memory() -> bool:
    """Let glibc's malloc keep freed memory for reuse: by default a block of more than a few
    megabytes (a long capture's every array) is mapped from the system for each allocation,
    faulted in page by page and unmapped when freed, and the top of the heap is returned as
    soon as it is free; a command allocates hundreds of such arrays. Fixed thresholds (32 MB
    for a block of its own mapping, 1 GB of free heap before any is returned) keep most of
    them in the heap (``bench/test_bench_profile.py::test_denoise_capture`` times the
    command). A process's own setting; elsewhere than glibc nothing changes. True where set."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):  # not glibc (musl has no mallopt)
        return False
    return bool(mallopt(_M_MMAP_THRESHOLD, _MMAP_BYTES)) and bool(mallopt(_M_TRIM_THRESHOLD, _TRIM_BYTES))


def main(argv: Optional[List[str]] = None) -> int:
    _keep_freed_memory()
    given = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(given[0] if given and not given[0].startswith("-") else None)
    args = parser.parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)  # to record how a result was made
    try:
        with warnings.catch_warnings():  # restores the hook when a test calls main()
            warnings.showwarning = _one_line_warning(args.command)
            return int(args.func(args) or 0)
    except MocapbenchError as exc:
        print(f"mocapbench {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # output piped into `head` and the like
        sys.stderr.close()
        return 0
    except KeyboardInterrupt:
        print(f"mocapbench {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
