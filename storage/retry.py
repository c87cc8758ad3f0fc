"""An object store's reads and writes tried again after transient errors, with exponential
backoff and full jitter, within a deadline (:class:`schemas.config.RetryConfig`)."""

from __future__ import annotations

import asyncio
import functools
import random
import time
from collections.abc import AsyncGenerator, AsyncIterator, Awaitable, Callable, Iterable
from typing import TypeVar

from zarr.abc.buffer import Buffer
from zarr.abc.store import ByteRequest, Store
from zarr.core.buffer import BufferPrototype
from zarr.storage import WrapperStore

from gpnet_datagen.schemas.config import RetryConfig
from gpnet_datagen.schemas.errors import StoreUnreachable, behind

T = TypeVar("T")

# S3's error codes that say "not now" rather than "never" (a 5xx or 429 status says it too)
TRANSIENT_CODES = frozenset(
    {
        "SlowDown",
        "InternalError",
        "ServiceUnavailable",
        "RequestTimeout",
        "Throttling",
        "ThrottlingException",
        "RequestLimitExceeded",
        "TooManyRequests",
        "OperationAborted",
    }
)


def transient(err: BaseException) -> bool:
    """Whether ``err`` (or what it was raised from) says the service may answer if asked
    again: an HTTP status of 5xx or 429, or one of :data:`TRANSIENT_CODES`, a reset,
    refused or timed-out connection, a response cut short. A 403, 404 (a missing key is an
    answer: the store reads it as none), 400 or any other error is permanent."""
    for current in behind(err):
        if isinstance(current, StoreUnreachable):  # a deadline already spent: not again
            return False
        response = getattr(current, "response", None)
        if isinstance(response, dict) and "Error" in response:  # an S3 client's error reply
            status = response.get("ResponseMetadata", {}).get("HTTPStatusCode") or 0
            code = str(response["Error"].get("Code", ""))
            return status >= 500 or status == 429 or code in TRANSIENT_CODES
        if isinstance(current, _transport_errors()):
            return True
    return False


@functools.cache
def _transport_errors() -> tuple[type[BaseException], ...]:
    """A connection's failures, as builtins and as the S3 client stack raises them (those
    imported where installed: s3fs is an extra)."""
    errors: list[type[BaseException]] = [ConnectionError, TimeoutError]
    try:
        from botocore.exceptions import (
            ConnectionError as ClientConnectionError,
        )
        from botocore.exceptions import (
            HTTPClientError,
            IncompleteReadError,
        )
        from botocore.parsers import ResponseParserError

        errors += [ClientConnectionError, HTTPClientError, IncompleteReadError]
        errors.append(ResponseParserError)
    except ImportError:
        pass
    try:
        from aiohttp import ClientConnectionError as SocketError
        from aiohttp import ClientPayloadError

        errors += [SocketError, ClientPayloadError]
    except ImportError:
        pass
    return tuple(errors)


class RetryingStore(WrapperStore[Store]):
    """``store`` with each operation tried again after a :func:`transient` error, pause k
    drawn uniformly in [0, min(backoff_max_s, backoff_s * 2**k)], until ``policy.deadline_s``
    from its first try; then :class:`StoreUnreachable`. A listing is retried whole."""

    def __init__(self, store: Store, policy: RetryConfig | None = None) -> None:
        super().__init__(store)
        self.policy = policy or RetryConfig()
        self._jitter = random.Random()  # only when to retry: nothing stored depends on it

    def _with_store(self, store: Store) -> RetryingStore:
        return type(self)(store, self.policy)

    def __repr__(self) -> str:
        return f"RetryingStore({self._store!r}, deadline {self.policy.deadline_s:g} s)"

    async def _retried(self, attempt: Callable[[], Awaitable[T]], what: str) -> T:
        start, tries = time.monotonic(), 0
        while True:
            try:
                return await attempt()
            except Exception as err:
                if not transient(err):
                    raise
                bound = min(self.policy.backoff_max_s, self.policy.backoff_s * 2**tries)
                pause = self._jitter.uniform(0, bound)
                tries += 1
                if time.monotonic() - start + pause > self.policy.deadline_s:
                    brief = " ".join(str(err).split())[:200] or type(err).__name__
                    raise StoreUnreachable(
                        f"{self._store}: {what}: no answer but errors in {tries} tries over "
                        f"{time.monotonic() - start:.1f} s, and the next would pass the "
                        f"retry deadline of {self.policy.deadline_s:g} s (storage.retry); "
                        f"the last error: {brief}"
                    ) from err
                await asyncio.sleep(pause)

    async def get(
        self, key: str, prototype: BufferPrototype, byte_range: ByteRequest | None = None
    ) -> Buffer | None:
        return await self._retried(
            lambda: self._store.get(key, prototype, byte_range), f"reading {key}"
        )

    async def get_partial_values(
        self, prototype: BufferPrototype, key_ranges: Iterable[tuple[str, ByteRequest | None]]
    ) -> list[Buffer | None]:
        ranges = list(key_ranges)
        return await self._retried(
            lambda: self._store.get_partial_values(prototype, ranges),
            f"reading {len(ranges)} ranges",
        )

    async def _get_many(
        self, requests: Iterable[tuple[str, BufferPrototype, ByteRequest | None]]
    ) -> AsyncGenerator[tuple[str, Buffer | None], None]:
        for key, prototype, byte_range in requests:
            yield key, await self.get(key, prototype, byte_range)

    async def exists(self, key: str) -> bool:
        return await self._retried(lambda: self._store.exists(key), f"looking for {key}")

    async def getsize(self, key: str) -> int:
        return await self._retried(lambda: self._store.getsize(key), f"sizing {key}")

    async def set(self, key: str, value: Buffer) -> None:
        await self._retried(lambda: self._store.set(key, value), f"writing {key}")

    async def set_if_not_exists(self, key: str, value: Buffer) -> None:
        await self._retried(lambda: self._store.set_if_not_exists(key, value), f"writing {key}")

    async def _set_many(self, values: Iterable[tuple[str, Buffer]]) -> None:
        await asyncio.gather(*(self.set(key, value) for key, value in values))

    async def delete(self, key: str) -> None:
        await self._retried(lambda: self._store.delete(key), f"deleting {key}")

    async def delete_dir(self, prefix: str) -> None:
        await self._retried(lambda: self._store.delete_dir(prefix), f"deleting {prefix}")

    async def is_empty(self, prefix: str) -> bool:
        return await self._retried(lambda: self._store.is_empty(prefix), f"listing {prefix}")

    async def clear(self) -> None:
        await self._retried(self._store.clear, "clearing the store")

    def list(self) -> AsyncIterator[str]:
        return self._listed(self._store.list, "listing the store")

    def list_prefix(self, prefix: str) -> AsyncIterator[str]:
        return self._listed(lambda: self._store.list_prefix(prefix), f"listing {prefix}")

    def list_dir(self, prefix: str) -> AsyncIterator[str]:
        return self._listed(lambda: self._store.list_dir(prefix), f"listing {prefix}")

    async def _listed(self, keys: Callable[[], AsyncIterator[str]], what: str):
        async def collect() -> list[str]:
            return [key async for key in keys()]

        for key in await self._retried(collect, what):
            yield key
