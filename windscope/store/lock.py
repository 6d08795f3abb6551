"""One writer at a time per warehouse.

Local warehouses: an exclusive ``fcntl.flock`` on ``WH/.windscope.lock``; the kernel releases it when the process
dies, so a crash (even SIGKILL) never leaves a stale lock: the file stays, with the dead writer's pid in it, but
nobody holds it. A second writer waits for the lock (up to ``wait_s``) instead of failing, so two ingests started
at once run one after the other. Object stores (``s3://``...) have no such lock: there the guarantee is Delta's own
optimistic commit protocol (concurrent commits to one table conflict instead of interleaving; on S3 this needs
deltalake's locking provider or conditional puts configured in ``storage_options``), and two concurrent ingests of
the same flight may both redo its work; the catalog row is still written whole or not at all.
"""

from __future__ import annotations

import fcntl
import os
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

from windscope.errors import WarehouseError
from windscope.store.layout import Warehouse

__all__ = ["DEFAULT_WAIT_S", "writer_lock"]

DEFAULT_WAIT_S = 600.0
_POLL_S = 0.05


def _holder(fd: int) -> str:
    return os.pread(fd, 64, 0).decode("ascii", "replace").strip() or "unknown"


def _acquire(fd: int, warehouse: Warehouse, wait_s: float, on_wait: Callable[[str], None]) -> None:
    deadline = time.monotonic() + wait_s
    told = False
    while True:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return
        except BlockingIOError:
            if time.monotonic() >= deadline:
                raise WarehouseError(
                    f"{warehouse.uri}: locked by another windscope writer (pid {_holder(fd)}), still after waiting "
                    f"{wait_s:g} s; wait for it to finish (the lock goes when that process ends)"
                ) from None
            if not told:
                on_wait(f"waiting for the warehouse's writer lock (held by pid {_holder(fd)})")
                told = True
            # Polling rather than a blocking flock: a blocking call cannot time out without a signal handler.
            time.sleep(_POLL_S)


@contextmanager
def writer_lock(
    warehouse: Warehouse, *, wait_s: float = DEFAULT_WAIT_S, on_wait: Callable[[str], None] | None = None
) -> Iterator[bool]:
    """Hold the warehouse's writer lock for the ``with`` block, waiting for another writer to finish first.

    Args:
        warehouse: the warehouse.
        wait_s: how long to wait for another writer's lock (0: fail at once).
        on_wait: told once, with a short message, when the lock is busy and we start waiting.

    Yields:
        True when a lock is held (local warehouse), False for object stores (see the module docstring).

    Raises:
        WarehouseError: another process still holds the lock after ``wait_s``.
    """
    if not warehouse.is_local:
        yield False
        return
    os.makedirs(warehouse.root, exist_ok=True)
    fd = os.open(warehouse.lock_path, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        _acquire(fd, warehouse, wait_s, on_wait or (lambda _message: None))
        os.ftruncate(fd, 0)
        os.pwrite(fd, str(os.getpid()).encode("ascii"), 0)
        try:
            yield True
        finally:
            os.ftruncate(fd, 0)
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)
