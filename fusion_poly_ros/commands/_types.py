"""argparse value types shared by the commands."""
from __future__ import annotations

import argparse


def positive_int(text: str) -> int:
    """An integer >= 1 (e.g. --jobs), else an argparse error naming the value."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value
