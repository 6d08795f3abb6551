"""A mapped CSV as one raw source: its TOML mapping and the CSV it names, bundled into one tar.

A mapped CSV's values depend on its mapping as much as on its cells (units, time zone, frames), so the archive
keeps both: an ingest hashes and archives the pair as one uncompressed tar, the mapping first, then the CSV under
the name the mapping's ``file`` gives it. ``tar -xf`` gives the pair back, ready to be read again. Every member's
time, owner and mode are fixed, so the same pair always gives the same bytes (and sha256), whichever of its two
files the user named; a PAX global header (:data:`BUNDLE_KEY`) marks the tar as a windscope bundle.

The pair is one source: given either file, or both (a folder holding them), an ingest reads it once.

This module imports no dataframe library, so that planning an ingest stays light.
"""

from __future__ import annotations

import io
import tarfile
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from windscope.errors import FormatError, ManifestError
from windscope.ingest.common import MAPPING_SUFFIX

__all__ = [
    "BUNDLE_KEY",
    "Bundle",
    "bundle_bytes",
    "data_file",
    "inside",
    "is_bundle",
    "is_mapping_text",
    "load_mapping",
    "mapping_for",
    "parse_mapping",
    "unbundle",
]

BUNDLE_KEY = "windscope.bundle"
_BUNDLE_VALUE = "mapped-csv"
# A mapping file is small: one larger than the head format detection reads (4 KiB) is not taken for one.
_MAPPING_MAX_BYTES = 4096
# Where a tar header block keeps its type flag and its magic; blocks are 512 bytes.
_TYPE_OFFSET = 156
_TAR_MAGIC_OFFSET = 257
_BLOCK = 512
_HINT = "read the mapping and its CSV from their own files, or ingest them again"


def is_mapping_text(head: bytes, size: int) -> bool:
    """Whether a file's first bytes (``size`` in all) are a whole TOML mapping: ``file`` and ``stream`` keys."""
    if size > _MAPPING_MAX_BYTES:
        return False
    try:
        config = tomllib.loads(head.decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError):
        return False
    return "file" in config and "stream" in config


def mapping_for(path: Path) -> Path | None:
    """The mapping file of a mapped-CSV source given by either of its files, or None if ``path`` is neither."""
    sibling = path.with_name(path.name + MAPPING_SUFFIX)
    if sibling.is_file():
        return sibling
    if path.suffix != ".toml" or not path.is_file():
        return None
    size = path.stat().st_size
    if size > _MAPPING_MAX_BYTES:
        return None
    return path if is_mapping_text(path.read_bytes(), size) else None


def parse_mapping(mapping: Path, text: bytes) -> dict[str, Any]:
    """A mapping file's TOML (``text``, its bytes).

    Raises:
        ManifestError: not UTF-8 TOML.
    """
    try:
        return tomllib.loads(text.decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as err:
        raise ManifestError(mapping, "(file)", f"not valid TOML: {err}") from err


def load_mapping(mapping: Path) -> dict[str, Any]:
    """A mapping file read and parsed (:func:`parse_mapping`); an unreadable file is a ManifestError too."""
    try:
        text = mapping.read_bytes()
    except OSError as err:
        raise ManifestError(mapping, "(file)", f"cannot be read ({err.strerror or err})") from None
    return parse_mapping(mapping, text)


def inside(mapping: Path, relative: str, key: str) -> Path:
    """The file ``relative`` (a mapping's ``key``) names, resolved inside the mapping's folder.

    Raises:
        ManifestError: it is outside that folder, or missing.
    """
    folder = mapping.parent.resolve()
    target = (folder / relative).resolve()
    if not target.is_relative_to(folder):
        raise ManifestError(mapping, key, f"'{relative}' is outside the mapping file's folder {folder}")
    if not target.is_file():
        raise ManifestError(mapping, key, f"'{relative}' does not exist next to the mapping file")
    return target


def data_file(mapping: Path) -> Path:
    """The CSV a mapping names (its ``file``), resolved inside the mapping's folder.

    Raises:
        ManifestError: the mapping is not TOML, has no ``file``, or names a file outside its folder or missing.
    """
    relative = load_mapping(mapping).get("file")
    if not isinstance(relative, str):
        raise ManifestError(mapping, "file", "the CSV file name is missing")
    return inside(mapping, relative, "file")


def bundle_bytes(mapping: Path) -> bytes:
    """The mapping and its CSV as one tar (mapping first), byte-exact and the same on every call.

    Raises:
        ManifestError: the mapping does not name a CSV that exists inside its folder.
        OSError: a file cannot be read.
    """
    csv = data_file(mapping)
    members = [
        (mapping.name, mapping.read_bytes()),
        (csv.relative_to(mapping.parent.resolve()).as_posix(), csv.read_bytes()),
    ]
    buffer = io.BytesIO()
    with tarfile.open(
        fileobj=buffer, mode="w", format=tarfile.PAX_FORMAT, pax_headers={BUNDLE_KEY: _BUNDLE_VALUE}
    ) as archive:
        for name, data in members:
            info = tarfile.TarInfo(name)
            info.size = len(data)
            info.mode = 0o644
            archive.addfile(info, io.BytesIO(data))
    return buffer.getvalue()


def is_bundle(data: bytes) -> bool:
    """Whether raw bytes are a mapped-CSV bundle (a tar with windscope's mark), not a CSV or a mapping.

    Only the mark is looked at (the first header block is a PAX global header holding :data:`BUNDLE_KEY`), so that
    a damaged bundle is still known as one and :func:`unbundle` says what is wrong with it.
    """
    header, records = data[:_BLOCK], data[_BLOCK : 2 * _BLOCK]
    return (
        header[_TYPE_OFFSET : _TYPE_OFFSET + 1] == tarfile.XGLTYPE
        and header[_TAR_MAGIC_OFFSET : _TAR_MAGIC_OFFSET + 5] == b"ustar"
        and f" {BUNDLE_KEY}={_BUNDLE_VALUE}\n".encode() in records
    )


@dataclass(frozen=True)
class Bundle:
    """The two files of a mapped-CSV bundle: names as in the tar, and contents."""

    mapping_name: str
    mapping: bytes
    csv_name: str
    csv: bytes


def unbundle(data: bytes, where: Path) -> Bundle:
    """The mapping and the CSV of a bundle made by :func:`bundle_bytes`.

    Raises:
        FormatError: not such a bundle (damaged, or not two regular files), with ``where`` as the file named.
    """
    try:
        with tarfile.open(fileobj=io.BytesIO(data), mode="r:") as archive:
            members = archive.getmembers()
            if len(members) != 2 or not all(m.isfile() for m in members):
                raise FormatError(
                    where, "a mapped-CSV bundle holds its mapping and its CSV, two files", offset=0, hint=_HINT
                )
            contents = []
            for member in members:
                handle = archive.extractfile(member)
                assert handle is not None  # a regular file, checked above
                contents.append(handle.read())
    except tarfile.TarError as err:
        raise FormatError(where, f"a damaged mapped-CSV bundle ({err})", offset=0, hint=_HINT) from None
    return Bundle(members[0].name, contents[0], members[1].name, contents[1])
