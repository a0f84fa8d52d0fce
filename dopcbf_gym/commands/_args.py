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


__all__ = ["int_at_least", "nonnegative_float", "nonnegative_int", "positive_float", "positive_int", "prepare_out",
           "prepare_out_file", "removed_on_error"]  # fmt: skip
