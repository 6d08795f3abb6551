"""Every error a windscope user can see.

One root, :class:`WindscopeError`; the command line prints ``str(error)`` on one line and exits
non-zero. Messages say what was wrong, where (file and byte offset or line, or the manifest key),
and what to do about it.
"""

from __future__ import annotations

from pathlib import Path

__all__ = [
    "CampaignError",
    "ClockSyncError",
    "CorruptFileError",
    "FormatError",
    "ManifestError",
    "ReaderOptionError",
    "SimulationError",
    "TruncatedFileError",
    "UnknownFormatError",
    "WarehouseError",
    "WindscopeError",
]


class WindscopeError(Exception):
    """Root of every error windscope raises on purpose."""


class ManifestError(WindscopeError):
    """A ``campaign.toml`` (or simulator config) is missing a key, has a wrong type or an impossible value."""

    def __init__(self, path: str | Path, key: str, problem: str) -> None:
        self.path = str(path)
        self.key = key
        self.problem = problem
        super().__init__(f"{self.path}: key '{key}': {problem}" if key else f"{self.path}: {problem}")


class FormatError(WindscopeError):
    """A raw file does not follow its format; names the file and the byte offset or line."""

    def __init__(
        self,
        path: str | Path,
        problem: str,
        *,
        offset: int | None = None,
        line: int | None = None,
        hint: str = "",
    ) -> None:
        self.path = str(path)
        self.offset = offset
        self.line = line
        self.problem = problem
        where = self.path
        if offset is not None:
            where += f" at byte {offset}"
        if line is not None:
            where += f" line {line}"
        message = f"{where}: {problem}"
        if hint:
            message += f" ({hint})"
        super().__init__(message)


class CorruptFileError(FormatError):
    """Damaged bytes inside a file (strict mode); lenient readers skip them and report the range."""


class TruncatedFileError(FormatError):
    """The file ends inside a record (strict mode); lenient readers keep every complete record."""


class UnknownFormatError(FormatError):
    """No reader recognises the file's content."""


class ReaderOptionError(WindscopeError):
    """A reader was given an option it does not take, or a value of an option it cannot use."""


class CampaignError(WindscopeError):
    """A campaign folder is inconsistent: files missing, flights overlapping, devices unknown."""


class ClockSyncError(WindscopeError):
    """A clock model could not be estimated (no usable time source and no manual override)."""


class SimulationError(WindscopeError):
    """The simulator was asked for something it cannot fly or write."""


class WarehouseError(WindscopeError):
    """A warehouse is missing, locked by another writer, or inconsistent."""
