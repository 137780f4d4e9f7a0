"""What the user is told: exceptions with a one-line message, and reports that warn."""

from __future__ import annotations


class UserError(ValueError):
    """Bad input from the user (file, option, slider value); the CLI prints it and exits 2."""


class Warned(str):
    """A report of a value that was applied with a warning: ``str(report)`` says what was
    applied, :attr:`warning` what it will lead to (the dashboard shows both)."""

    warning: str

    def __new__(cls, report: str, warning: str) -> Warned:
        made = super().__new__(cls, report)
        made.warning = warning
        return made
