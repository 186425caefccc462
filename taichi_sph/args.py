"""Argument types and exit codes shared by the commands (run, view, bench)."""

from __future__ import annotations

import argparse
import math

from .scene import MAX_MAGNITUDE, MIN_MAGNITUDE  # a flag's number keeps a scene number's range

EXIT_OK, EXIT_ERROR, EXIT_INPUT, EXIT_DIVERGED, EXIT_INTERRUPTED = 0, 1, 2, 3, 130
EXIT_DISK_FULL = 4  # an output file could not be written for lack of space (or quota)


class InputError(ValueError):
    """A bad flag: reported in one line, exit code 2."""


class Parser(argparse.ArgumentParser):
    """argparse that raises InputError (one line, exit 2) instead of printing its usage."""

    def error(self, message: str):
        raise InputError(message)


def number(kind=float, low: float = 0.0, high: float | None = None, low_ok: bool = False):
    """An argparse type: a finite ``kind`` in (low, high] ([low, high] with ``low_ok``)."""
    allowed = f"{'>=' if low_ok else '>'} {low:g}" if high is None else f"in {'[' if low_ok else '('}{low:g}, {high:g}]"

    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected {'an integer' if kind is int else 'a number'} {allowed}, got {text!r}"
            ) from None
        if (
            not math.isfinite(value)
            or value < low
            or (value == low and not low_ok)
            or (high is not None and value > high)
        ):
            raise argparse.ArgumentTypeError(f"must be {allowed}, got {text}")
        if kind is float and not (value == 0 or MIN_MAGNITUDE <= abs(value) <= MAX_MAGNITUDE):
            raise argparse.ArgumentTypeError(
                f"must be 0 or of magnitude {MIN_MAGNITUDE:g} to {MAX_MAGNITUDE:g}, got {text}"
            )
        return value

    return parse


def parse_size(text: str) -> tuple[int, int]:
    """``WIDTHxHEIGHT`` in pixels, each in [16, 8192]."""
    w, sep, h = text.lower().partition("x")
    if not (sep and w.isdigit() and h.isdigit() and 16 <= int(w) <= 8192 and 16 <= int(h) <= 8192):
        raise argparse.ArgumentTypeError(f"{text!r}: expected WIDTHxHEIGHT in pixels (16 to 8192), e.g. 1280x720")
    return int(w), int(h)
