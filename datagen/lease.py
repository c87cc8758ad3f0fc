"""One writer per store: a lease file the driver holds and renews while it runs."""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field

from zarr.abc.store import Store
from zarr.core.buffer import default_buffer_prototype
from zarr.core.sync import sync

from gpnet_datagen.schemas.errors import StoreUnreachable
from gpnet_datagen.storage.layout import LEASE, LEASE_KEY, group_attributes, group_metadata
from gpnet_datagen.storage.store import (
    delete_key,
    delete_prefix,
    disk_full,
    get_bytes,
    list_prefix,
    set_bytes,
)

log = logging.getLogger(__name__)


class LeaseHeld(RuntimeError):
    """Another run is writing this store."""


def lease_record(store: Store) -> dict | None:
    """The lease's record (``owner``, ``host``, ``pid``, ``renewed``, ``timeout``), None where
    there is none or it is unreadable."""
    raw = get_bytes(store, LEASE_KEY)
    try:
        record = group_attributes(raw)["lease"] if raw else None
    except (ValueError, KeyError):
        return None
    return record if isinstance(record, dict) else None


def holder_fence(store: Store, owner: str) -> Callable[[], None]:
    """A check for a run's tasks to make before they remove or commit output: ``LeaseHeld``
    unless the lease of ``store`` is still ``owner``'s (a driver that lost it may not have
    cancelled its tasks yet; the run that took over writes the same objects)."""

    def fence() -> None:
        current = lease_record(store) or {}
        if current.get("owner") != owner:
            raise LeaseHeld(
                f"the run that started this task no longer holds the store's lease (held by "
                f"pid {current.get('pid')} on {current.get('host')}): nothing is written"
            )

    return fence


@dataclass
class Lease:
    """The driver's claim on a store; stale after ``timeout`` seconds without renewal, or at
    once when its process is gone from this host. The record carries its holder's timeout,
    which is the one that other runs wait for (a lease renewed every ``timeout / 4`` s is
    never stale to a run with a shorter timeout); a record without one, the reader's. A lease
    of another host (another hostname: a machine, a container) can only expire: its process
    cannot be looked for here. A run that holds it calls :meth:`check` as it goes: once its
    keep-alive finds the lease taken by another run, or cannot renew it for ``timeout``
    seconds (when another run may take it), ``check`` raises ``LeaseHeld``."""

    store: Store
    timeout: float = 60.0
    owner: str = ""
    _stop: threading.Event = field(default_factory=threading.Event)
    _thread: threading.Thread | None = None
    _lost: str = ""
    _full: OSError | None = None  # why the keep-alive could not renew: no space left

    def refuse_if_held(self) -> dict | None:
        """``LeaseHeld`` (saying whose it is) while another run holds the lease; else the
        lease's record as read (None where there is none). Reads only."""
        current = self._read()
        if current and current.get("owner") != self.owner and not self._stale(current):
            age = time.time() - float(current.get("renewed", 0))
            left = self._timeout_of(current) - age
            raise LeaseHeld(
                f"another run (pid {current.get('pid')} on {current.get('host')}) is writing this "
                f"store; it renewed its lease {age:.0f} s ago. If it died, its lease expires in "
                f"{max(left, 0.0):.0f} s; or delete {LEASE}/ in the store"
            )
        return current

    def acquire(self, keep_alive: bool = False) -> None:
        """Take the lease (or refuse, saying whose it is); with ``keep_alive`` a background
        thread renews it every ``timeout / 4`` s until :meth:`release`."""
        current = self.refuse_if_held()
        self.owner = self.owner or uuid.uuid4().hex
        if current is None:  # exclusive where the store can: two drivers never both win
            data = default_buffer_prototype().buffer.from_bytes(self._record())
            sync(self.store.set_if_not_exists(LEASE_KEY, data))
        else:
            set_bytes(self.store, LEASE_KEY, self._record())
        if (self._read() or {}).get("owner") != self.owner:
            raise LeaseHeld("another run took this store's lease at the same moment")
        if keep_alive:
            self._thread = threading.Thread(target=self._keep_alive, daemon=True)
            self._thread.start()

    def renew(self) -> None:
        """Renew the lease; ``LeaseHeld`` if another run has taken it meanwhile."""
        current = self._read()
        if current and current.get("owner") != self.owner:
            raise LeaseHeld(
                f"this run lost its lease to pid {current.get('pid')} on {current.get('host')}"
            )
        set_bytes(self.store, LEASE_KEY, self._record())

    def check(self) -> None:
        """``LeaseHeld`` once the keep-alive has lost the lease (see the class); the
        ``OSError`` once it found no space left to renew it (nothing more could be written)."""
        if self._lost:
            raise LeaseHeld(self._lost)
        if self._full is not None:
            raise self._full

    def _keep_alive(self) -> None:
        renewed = time.monotonic()
        while not self._stop.wait(self.timeout / 4):
            try:
                self.renew()
            except LeaseHeld as err:
                self._lost = f"{err}: this run stops writing"
                return
            except Exception as err:  # a store that does not answer: retried next time
                if (full := disk_full(err)) is not None:
                    self._full = full
                    return
                if time.monotonic() - renewed >= self.timeout:
                    self._lost = (
                        f"this run could not renew its lease for {self.timeout:.0f} s "
                        f"({type(err).__name__}: {err}), so another run may hold it: it stops"
                    )
                    return
            else:
                renewed = time.monotonic()

    def _record(self) -> bytes:
        record = {
            "owner": self.owner,
            "host": socket.gethostname(),
            "pid": os.getpid(),
            "renewed": time.time(),
            "timeout": self.timeout,
        }
        return group_metadata({"lease": record})

    def release(self) -> None:
        """Stop renewing and remove the lease if it is still this run's; a store that does
        not answer leaves it to go stale (a warning), so that the run still reports what it
        did."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        try:
            current = self._read()
            if current and current.get("owner") == self.owner:
                delete_key(self.store, LEASE_KEY)
                if not list_prefix(self.store, f"{LEASE}/"):  # only its empty folder: removed
                    delete_prefix(self.store, LEASE)
        except StoreUnreachable as err:
            log.warning(
                "the store's lease was not removed (%s): it goes stale in %.0f s, or at once "
                "for a run on this host once this process has ended",
                err,
                self.timeout,
            )

    def _read(self) -> dict | None:
        return lease_record(self.store)

    def _timeout_of(self, record: dict) -> float:
        """The timeout after which ``record`` is stale: its holder's, else this run's."""
        try:
            return float(record.get("timeout", self.timeout))
        except (TypeError, ValueError):
            return self.timeout

    def _stale(self, record: dict) -> bool:
        if time.time() - float(record.get("renewed", 0)) > self._timeout_of(record):
            return True
        if record.get("host") == socket.gethostname():
            try:
                os.kill(int(record.get("pid", -1)), 0)
            except ProcessLookupError:
                return True
            except PermissionError:
                return False
        return False
