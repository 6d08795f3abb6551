"""One writer at a time per warehouse.

Local warehouses: an exclusive, non-blocking ``fcntl.flock`` on ``WH/.windscope.lock``; the kernel releases it
when the process dies, so a crash never leaves a stale lock. Object stores (``s3://``...) have no such lock: there
the guarantee is Delta's own optimistic commit protocol (concurrent commits to one table conflict instead of
interleaving; on S3 this needs deltalake's locking provider or conditional puts configured in
``storage_options``), and two concurrent ingests of the same flight may both redo its work; the catalog row is
still written whole or not at all.
"""

from __future__ import annotations

import fcntl
import os
from collections.abc import Iterator
from contextlib import contextmanager

from windscope.errors import WarehouseError
from windscope.store.layout import Warehouse

__all__ = ["writer_lock"]


@contextmanager
def writer_lock(warehouse: Warehouse) -> Iterator[bool]:
    """Hold the warehouse's writer lock for the ``with`` block.

    Yields:
        True when a lock is held (local warehouse), False for object stores (see the module docstring).

    Raises:
        WarehouseError: another process holds the lock.
    """
    if not warehouse.is_local:
        yield False
        return
    os.makedirs(warehouse.root, exist_ok=True)
    fd = os.open(warehouse.lock_path, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 64, 0).decode("ascii", "replace").strip() or "unknown"
            raise WarehouseError(
                f"{warehouse.uri}: locked by another windscope writer (pid {holder}); wait for it to finish "
                "(the lock goes when that process ends)"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, str(os.getpid()).encode("ascii"), 0)
        try:
            yield True
        finally:
            os.ftruncate(fd, 0)
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)
