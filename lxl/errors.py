"""One error type for bad input: it always names the file, the field and what was expected."""

from __future__ import annotations

from pathlib import Path


class DataFormatError(ValueError):
    """Malformed or missing input data.

    The message reads ``<file>[:<line>]: <field>: expected <expected>[, got <got>]`` so that a user can
    go straight to the offending place.
    """

    def __init__(
        self,
        path: str | Path,
        field: str,
        expected: str,
        got: str | None = None,
        line: int | None = None,
    ) -> None:
        self.path = str(path)
        self.field = field
        self.expected = expected
        self.got = got
        self.line = line
        where = self.path if line is None else f"{self.path}:{line}"
        msg = f"{where}: {field}: expected {expected}"
        if got is not None:
            msg += f", got {got}"
        super().__init__(msg)


class ForeignFolderError(DataFormatError):
    """A folder that a writer refuses to write into because it did not create it (a user's data)."""
