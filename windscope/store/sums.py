"""``SHA256SUMS``: the sha256 of every file of a folder, in the format ``sha256sum -c`` reads.

Model folders carry one (see :mod:`windscope.models.registry`): a folder is copied elsewhere and loaded without the
warehouse, so its checksums travel inside it rather than in the warehouse's seal chain, and anyone can verify it
with coreutils alone (``cd FOLDER && sha256sum -c SHA256SUMS``). The list names every file of the folder,
subfolders included, except itself, as ``<64 hex digits>  <path relative to the folder, / separated>``, sorted by
path; a path holding a backslash, a newline or a carriage return is escaped as GNU ``sha256sum`` 9.1 escapes it
(the line starts with a backslash). :func:`verify_sums` finds a changed, truncated, missing or added file, and
anything that is not a regular file (a symbolic link could point anywhere).
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path

from windscope.atomic import atomic_write_text

__all__ = ["SUMS", "SumProblem", "folder_files", "verify_sums", "write_sums"]

SUMS = "SHA256SUMS"
_READ_CHUNK = 1 << 20
_HEX = frozenset("0123456789abcdef")
_ESCAPES = {"\\": "\\\\", "\n": "\\n", "\r": "\\r"}
_UNESCAPES = {"\\": "\\", "n": "\n", "r": "\r"}
#: How much of a damaged list is read before it is called damaged (a model folder's list is a few hundred bytes).
_MAX_SUMS_BYTES = 1 << 20


@dataclass(frozen=True)
class SumProblem:
    """One way a folder differs from its ``SHA256SUMS``: ``path`` (relative to the folder) and what differs."""

    path: str
    what: str


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as handle:
        while chunk := handle.read(_READ_CHUNK):
            digest.update(chunk)
    return digest.hexdigest()


def folder_files(folder: Path) -> tuple[list[str], list[str]]:
    """``(files, others)``: the regular files under ``folder`` except ``SHA256SUMS``, and the entries that are
    neither files nor folders (links, sockets, ...), as sorted relative paths. Links are never followed."""
    files: list[str] = []
    others: list[str] = []
    for current, folders, names in os.walk(folder, followlinks=False):
        base = Path(current)
        for name in [*names, *(f for f in folders if (base / f).is_symlink())]:
            path = base / name
            relative = path.relative_to(folder).as_posix()
            if relative == SUMS:
                continue
            (files if path.is_file() and not path.is_symlink() else others).append(relative)
    return sorted(files), sorted(others)


def _escaped(relative: str) -> tuple[str, str]:
    """(line prefix, name) as GNU sha256sum writes a name holding a backslash, a newline or a carriage return."""
    if any(c in relative for c in _ESCAPES):
        return "\\", "".join(_ESCAPES.get(c, c) for c in relative)
    return "", relative


def _unescaped(name: str) -> str | None:
    out = []
    characters = iter(name)
    for c in characters:
        if c != "\\":
            out.append(c)
            continue
        following = _UNESCAPES.get(next(characters, ""))
        if following is None:
            return None
        out.append(following)
    return "".join(out)


def write_sums(folder: Path) -> Path:
    """Write ``folder/SHA256SUMS`` (atomically) listing every file under ``folder``; returns its path.

    Raises:
        ValueError: the folder holds a link or another entry that is not a regular file (nothing is written).
    """
    files, others = folder_files(folder)
    if others:
        raise ValueError(f"{folder / others[0]}: not a regular file; a model folder holds files and folders only")
    lines = []
    for relative in files:
        prefix, name = _escaped(relative)
        lines.append(f"{prefix}{_sha256(folder / relative)}  {name}\n")
    path = folder / SUMS
    atomic_write_text(path, "".join(lines))
    return path


def _listed(text: str) -> tuple[dict[str, str], list[SumProblem]]:
    """The paths and digests ``SHA256SUMS`` lists, and its malformed lines."""
    listed: dict[str, str] = {}
    problems: list[SumProblem] = []
    for number, line in enumerate(text.split("\n")[:-1] if text.endswith("\n") else text.split("\n"), start=1):
        escaped = line.startswith("\\")
        digest, separator, name = line.removeprefix("\\").partition("  ")
        relative = _unescaped(name) if escaped else name
        parts = [] if relative is None else relative.split("/")
        if (
            separator != "  "
            or len(digest) != 64
            or not set(digest) <= _HEX
            or relative in (None, "", SUMS)
            or relative in listed
            or any(part in ("", ".", "..") for part in parts)
        ):
            problems.append(SumProblem(SUMS, f"line {number} is not '<sha256>  <file>' of one new file of the folder"))
            continue
        assert relative is not None  # rejected above
        listed[relative] = digest
    return listed, problems


def verify_sums(folder: Path) -> list[SumProblem] | None:
    """Every difference between ``folder`` and its ``SHA256SUMS``, sorted by path (empty: it verifies); None when
    the folder has no ``SHA256SUMS``. Never raises for damage: an unreadable file is a problem."""
    path = folder / SUMS
    if not path.exists() and not path.is_symlink():
        return None
    if path.is_symlink() or not path.is_file():
        return [SumProblem(SUMS, "is not a regular file")]
    try:
        with path.open("rb") as handle:
            raw = handle.read(_MAX_SUMS_BYTES + 1)
        text = raw.decode("utf-8")
    except (OSError, UnicodeDecodeError) as err:
        return [SumProblem(SUMS, f"is unreadable ({type(err).__name__})")]
    if len(raw) > _MAX_SUMS_BYTES:
        return [SumProblem(SUMS, f"is longer than {_MAX_SUMS_BYTES} bytes")]
    listed, problems = _listed(text)
    try:
        files, others = folder_files(folder)
    except OSError as err:
        return [*problems, SumProblem(".", f"cannot be listed ({type(err).__name__}: {err})")]
    problems += [SumProblem(p, "is not a regular file") for p in others]
    present = set(files)
    for relative in sorted(set(listed) | present):
        if relative not in present:
            if relative not in others:
                problems.append(SumProblem(relative, f"is missing (listed in {SUMS})"))
            continue
        if relative not in listed:
            problems.append(SumProblem(relative, f"is not listed in {SUMS} (added after the folder was written)"))
            continue
        try:
            actual = _sha256(folder / relative)
        except OSError as err:
            problems.append(SumProblem(relative, f"is unreadable ({type(err).__name__})"))
            continue
        if actual != listed[relative]:
            what = f"differs from {SUMS} (sha256 {actual[:12]}..., listed {listed[relative][:12]}...)"
            problems.append(SumProblem(relative, what))
    return sorted(problems, key=lambda p: p.path)
