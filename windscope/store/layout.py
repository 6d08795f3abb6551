"""Where everything lives in a warehouse: one place for every path template.

A warehouse is a local folder or a URL (``file:///...``, ``s3://bucket/prefix``). Delta tables are addressed by
URI through deltalake (``storage_options`` carry object-store credentials); other files (MCAP archive, campaign
facts, the lock) go through :mod:`pyarrow.fs`, so no code here assumes a local path.

Layout::

    WH/catalog/                      Delta: one row per raw file; a flight exists once its rows are here; each
                                     commit names the table versions readers read (store.tables.committed_versions)
    WH/clocks/                       Delta: one row per (flight, device) clock model
    WH/files/                        Delta: sha256 of every data file and archive written, for `check`
    WH/tables/<stream>/              Delta per stream, partitioned by campaign, flight
    WH/archive/<campaign>/<flight>.mcap
    WH/archive/<campaign>/<flight>.mcap.next   a committed flight's rewritten archive, until renamed into place
    WH/campaigns/<campaign>.json     campaign facts (site, vehicle, stations, licence) for export datacards
    WH/rewrites/<campaign>/<flight>.json   a committed flight's rewrite in progress (removed when it completes)
    WH/.windscope.lock               writer lock (local warehouses)
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from urllib.parse import quote, unquote, urlparse

import pyarrow.fs as pafs

from windscope.schemas.book import CATALOG, CLOCKS, FILES

__all__ = ["CATALOG", "CLOCKS", "FILES", "PARTITION_COLUMNS", "Warehouse", "attachment_name", "original_name"]

PARTITION_COLUMNS = ["campaign", "flight"]


# Bytes kept as they are in an attachment name; every other byte of a path segment's UTF-8 is percent-encoded.
_SAFE_CHARACTERS = "+~"  # with the letters, digits and "_.-" that quote() always keeps


def attachment_name(relative_path: str) -> str:
    """A raw file's name in the archive and catalog: its path relative to the campaign, made safe and reversible.

    Each ``/``-separated segment is percent-encoded (UTF-8) except for ``A-Z a-z 0-9 . _ - + ~``, so ``a b.txt``
    becomes ``a%20b.txt`` and ``a_b.txt`` stays itself: distinct paths keep distinct names, and
    :func:`original_name` gives the path back. A ``..`` segment is encoded as ``%2E%2E`` and empty or ``.``
    segments (no-ops in a path) are dropped, so a tool that extracts attachments by name cannot write outside its
    own folder, and no control character reaches a terminal. The bytes are untouched; the sha256 identifies them.
    """
    # surrogateescape: a file name that is not valid UTF-8 keeps its exact bytes.
    parts = [part.encode("utf-8", "surrogateescape") for part in relative_path.split("/") if part not in ("", ".")]
    segments = [quote(part, safe=_SAFE_CHARACTERS) for part in parts]
    return "/".join("%2E%2E" if part == ".." else part for part in segments) or "unnamed"


def original_name(name: str) -> str:
    """The relative path an :func:`attachment_name` was made from."""
    return "/".join(unquote(part, errors="surrogateescape") for part in name.split("/"))


def _normalise(location: str) -> str:
    if urlparse(location).scheme and len(urlparse(location).scheme) > 1:
        return location.rstrip("/")
    return os.path.abspath(os.path.expanduser(location))


@dataclass(frozen=True)
class Warehouse:
    """A warehouse location and the paths inside it.

    ``uri`` is what deltalake is given (an absolute local path or a URL); ``fs`` and ``root`` address the same
    place through pyarrow for plain files.
    """

    uri: str
    storage_options: dict[str, str] = field(default_factory=dict, compare=False)

    @classmethod
    def at(cls, location: str | os.PathLike[str], storage_options: dict[str, str] | None = None) -> Warehouse:
        """A warehouse at a local path or URL (the folder need not exist yet)."""
        return cls(_normalise(os.fspath(location)), dict(storage_options or {}))

    @property
    def fs(self) -> pafs.FileSystem:
        filesystem, _ = pafs.FileSystem.from_uri(self.uri)
        return filesystem

    @property
    def root(self) -> str:
        _, path = pafs.FileSystem.from_uri(self.uri)
        return str(path).rstrip("/")

    @property
    def is_local(self) -> bool:
        return isinstance(self.fs, pafs.LocalFileSystem)

    def table_uri(self, name: str) -> str:
        """Delta URI of a stream table (``imu``, ``position``...) or of ``catalog``, ``clocks``, ``files``."""
        if name in (CATALOG, CLOCKS, FILES):
            return f"{self.uri}/{name}"
        return f"{self.uri}/tables/{name}"

    def table_path(self, name: str) -> str:
        """The same table as a pyarrow file-system path."""
        if name in (CATALOG, CLOCKS, FILES):
            return f"{self.root}/{name}"
        return f"{self.root}/tables/{name}"

    def archive_key(self, campaign: str, flight: str) -> str:
        """The archive's path relative to the warehouse (as recorded in the ``files`` table)."""
        return f"archive/{campaign}/{flight}.mcap"

    def path(self, key: str) -> str:
        """A pyarrow file-system path from a path relative to the warehouse."""
        return f"{self.root}/{key}"

    def campaign_key(self, campaign: str) -> str:
        """Relative path of the campaign facts file."""
        return f"campaigns/{campaign}.json"

    def rewrite_key(self, campaign: str, flight: str) -> str:
        """Relative path of the marker a rewrite of a committed flight leaves while it is in progress."""
        return f"rewrites/{campaign}/{flight}.json"

    @property
    def lock_path(self) -> str:
        return f"{self.root}/.windscope.lock"
