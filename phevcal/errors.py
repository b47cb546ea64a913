"""One error type for bad input: it names where the problem is and how to fix it.

Every stage raises :class:`PhevcalError` (or a subclass) for problems a user can fix;
the CLI prints ``str(err)`` on one line and exits non-zero.
"""

from __future__ import annotations


class PhevcalError(Exception):
    """A user-fixable error.

    Parameters
    ----------
    message: what is wrong.
    file: the file (or artifact) concerned, if any.
    channel: the channel / field / column concerned, if any.
    rows: a row range or description such as ``"rows 120-180"``.
    fix: what the user should do about it.
    """

    exit_code = 2

    def __init__(self, message: str, *, file=None, channel=None, rows=None, fix=None):
        self.message = message
        self.file = None if file is None else str(file)
        self.channel = channel
        self.rows = rows
        self.fix = fix
        super().__init__(self.__str__())

    def __str__(self) -> str:  # one line
        parts = []
        if self.file:
            parts.append(f"{self.file}:")
        if self.channel:
            parts.append(f"{'option' if str(self.channel).startswith('--') else 'channel'} '{self.channel}':")
        if self.rows:
            parts.append(f"{self.rows}:")
        parts.append(self.message)
        s = " ".join(parts)
        if self.fix:
            s += f" (fix: {self.fix})"
        return s

    def to_dict(self) -> dict:
        return {"error": self.message, "file": self.file, "channel": self.channel,
                "rows": self.rows, "fix": self.fix}


class NotBuiltError(PhevcalError):
    """A command or feature that is declared but not implemented yet."""

    exit_code = 3
