"""Argument types and output-location helpers shared by the ``dopcbf`` commands.

Argparse reports the types' errors as usage errors."""

from __future__ import annotations

import argparse
import math

# output locations: checked before the work, removed when the command fails
from dopcbf_gym.io import prepare_out, prepare_out_file, removed_on_error


def int_at_least(minimum: int):
    """An argparse type: an integer ``>= minimum``."""

    def parse(text: str) -> int:
        try:
            n = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer >= {minimum}, got {text!r}") from None
        if n < minimum:
            raise argparse.ArgumentTypeError(f"expected an integer >= {minimum}, got {text!r}")
        return n

    return parse


#: the compile cache's part of the trust note (every command that runs the kernel loads the cache)
_CACHE_TRUST = (
    "The compile cache ($DOPCBF_CACHE_DIR, default ~/.cache/dopcbf_gym) holds pickles too, loaded by "
    "every run: it is created private to the user (mode 0o700), and its checksums detect damage, not tampering."
)


def add_trust_note(parser: argparse.ArgumentParser, files: str, verb: str) -> None:
    """Put, above the help's ``docs:`` line, what loading a run's ``files`` means (``verb``: what the command does)."""
    import textwrap

    text = (
        f"trust: {files} are pickles, and loading a pickle runs code stored in it: {verb} only runs you made or trust."
    )
    note = textwrap.fill(f"{text} {_CACHE_TRUST}", width=88)
    parser.epilog = f"{note}\n\n{parser.epilog}" if parser.epilog else note


positive_int = int_at_least(1)
nonnegative_int = int_at_least(0)


def positive_float(text: str) -> float:
    """An argparse type: a finite number ``> 0``."""
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}") from None
    if not (math.isfinite(x) and x > 0):
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}")
    return x


def nonnegative_float(text: str) -> float:
    """An argparse type: a finite number ``>= 0``."""
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}") from None
    if not (math.isfinite(x) and x >= 0):
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}")
    return x


__all__ = [
    "int_at_least",
    "nonnegative_float",
    "nonnegative_int",
    "positive_float",
    "positive_int",
    "prepare_out",
    "prepare_out_file",
    "removed_on_error",
]
