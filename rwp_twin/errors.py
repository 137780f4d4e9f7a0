"""Exceptions that carry a one-line message meant for the user."""

from __future__ import annotations


class UserError(ValueError):
    """Bad input from the user (file, option, slider value); the CLI prints it and exits 2."""
