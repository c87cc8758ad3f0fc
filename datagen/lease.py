"""One writer per store: a lease file the driver holds and renews while it runs."""

from __future__ import annotations

import json
import os
import socket
import time
import uuid
from dataclasses import dataclass

from zarr.abc.store import Store

from storage.store import delete_key, get_bytes, set_bytes

LEASE_KEY = "run.lock"


class LeaseHeld(RuntimeError):
    """Another run is writing this store."""


@dataclass
class Lease:
    """The driver's claim on a store; stale after ``timeout`` seconds without renewal, or at
    once when its process is gone from this host."""

    store: Store
    timeout: float = 60.0
    owner: str = ""

    def acquire(self) -> None:
        current = self._read()
        if current and current.get("owner") != self.owner and not self._stale(current):
            age = time.time() - float(current.get("renewed", 0))
            raise LeaseHeld(
                f"another run (pid {current.get('pid')} on {current.get('host')}) is writing this "
                f"store; it renewed its lease {age:.0f} s ago. If it died, wait "
                f"{self.timeout:.0f} s or delete {LEASE_KEY} in the store"
            )
        self.owner = self.owner or uuid.uuid4().hex
        self.renew()

    def renew(self) -> None:
        record = {
            "owner": self.owner,
            "host": socket.gethostname(),
            "pid": os.getpid(),
            "renewed": time.time(),
        }
        set_bytes(self.store, LEASE_KEY, json.dumps(record).encode())

    def release(self) -> None:
        current = self._read()
        if current and current.get("owner") == self.owner:
            delete_key(self.store, LEASE_KEY)

    def _read(self) -> dict | None:
        raw = get_bytes(self.store, LEASE_KEY)
        try:
            return json.loads(raw) if raw else None
        except json.JSONDecodeError:
            return None

    def _stale(self, record: dict) -> bool:
        if time.time() - float(record.get("renewed", 0)) > self.timeout:
            return True
        if record.get("host") == socket.gethostname():
            try:
                os.kill(int(record.get("pid", -1)), 0)
            except ProcessLookupError:
                return True
            except PermissionError:
                return False
        return False
