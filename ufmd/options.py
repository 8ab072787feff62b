"""Option types the sub-commands share: argparse calls them on the text given and prints the
reason they raise, so each says what is expected."""

from __future__ import annotations

import argparse

from ufmd.bus_config import endpoint as endpoint_form


def positive_number(text: str) -> float:
    """An option's value that must be a finite number > 0 (seconds, mostly)."""
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not 0 < value < float("inf"):
        raise argparse.ArgumentTypeError(f"'{text}': expected a number > 0")
    return value


def endpoint(text: str) -> str:
    """An option's Zenoh endpoint, checked for its form before Zenoh sees it."""
    try:
        return endpoint_form(text)
    except ValueError as exc:  # argparse would print "invalid endpoint value" without the reason
        raise argparse.ArgumentTypeError(str(exc)) from None
