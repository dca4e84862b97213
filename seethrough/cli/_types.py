"""Argument types shared by the subcommands: a bad value is an argparse error naming the option."""

from __future__ import annotations

import argparse
import math


def seed(text: str) -> int:
    """A random seed: a whole number ≥ 0 (numpy's SeedSequence takes no negatives)."""
    digits = text.strip().lstrip("+").replace("_", "")
    value = int(digits) if digits.isdigit() else -1
    if value < 0:
        msg = f"expected a whole number >= 0, got {text!r}"
        raise argparse.ArgumentTypeError(msg)
    return value


def positive(text: str) -> float:
    """A finite number > 0 (e.g. the path-loss exponent η)."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        msg = f"expected a finite number > 0, got {text!r}"
        raise argparse.ArgumentTypeError(msg)
    return value
