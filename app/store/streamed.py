"""A request body handed from one thread to an HTTP PUT running in another, as it arrives.

:class:`StreamedPut` runs ``put(body)`` (e.g. boto3's ``put_object``) in a thread of its
own; ``body`` is a file-like object whose ``read`` returns the buffers given to
:meth:`StreamedPut.write`, in order, without copying them. At most :data:`QUEUE_DEPTH`
buffers wait between the two threads (memory stays bounded whatever the part's size),
and a failed PUT (the store went away) is raised by the next ``write`` instead of
leaving the writer blocked. The body cannot be rewound, so ``put`` must not retry.
"""
from __future__ import annotations

import queue
import threading
from collections.abc import Callable

from app.store.base import DamagedObject, PartStream, StoreError

#: Buffers waiting between the writer and the PUT (each as the caller passes them).
QUEUE_DEPTH = 2
#: How often a blocked ``write`` looks whether the PUT has failed.
POLL_S = 0.2

_EOF = object()
_ABORT = object()


class Aborted(Exception):
    """The writer abandoned the body: the PUT is cut off, nothing is stored."""


class _Body:
    """The PUT's body: buffers from the queue, returned as views (urllib3 sends them).

    ``read(n)`` returns the rest of the current buffer whatever ``n`` asks (urllib3
    sends what ``read`` returns, and nothing else reads an unsigned body): one send per
    buffer instead of one per 16 KiB block, each of which would have this thread wait
    for the GIL again (up to the 5 ms switch interval while the event loop runs Python),
    which made a streamed 64 MiB part slower than a buffered one.
    """

    def __init__(self, q: queue.Queue):
        self._q = q
        self._view = memoryview(b"")
        self._ended = False

    def read(self, n: int = -1) -> bytes | memoryview:
        while not self._view:
            if self._ended:
                return b""
            item = self._q.get()
            if item is _EOF:
                self._ended = True
                return b""
            if item is _ABORT:
                raise Aborted("the upload part was abandoned")
            self._view = memoryview(item).cast("B")
        out, self._view = self._view, memoryview(b"")
        return out


class StreamedPut(PartStream):
    """``size`` bytes written from one thread into ``put(body)`` running in another."""

    def __init__(self, put: Callable[[_Body], None], size: int, what: str):
        self.size, self.what, self.written = size, what, 0
        self._q: queue.Queue = queue.Queue(maxsize=QUEUE_DEPTH)
        self._error: BaseException | None = None
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(put,), daemon=True,
                                        name="store-streamed-put")
        self._thread.start()

    def _run(self, put: Callable[[_Body], None]) -> None:
        try:
            put(_Body(self._q))
        except BaseException as exc:  # noqa: BLE001 - raised by write/close
            self._error = exc
        finally:
            self._done.set()

    def _hand_over(self, item: object) -> bool:
        """Queue ``item`` for the PUT; ``False`` if the PUT has ended (failed) meanwhile."""
        while not self._done.is_set():
            try:
                self._q.put(item, timeout=POLL_S)
                return True
            except queue.Full:
                continue
        return False

    def _failure(self) -> BaseException:
        return self._error or StoreError(f"{self.what}: the store ended the PUT early")

    def write(self, data: bytes | memoryview) -> None:
        self.written += len(data)
        if self.written > self.size:
            raise ValueError(f"{self.what}: more than the {self.size} bytes announced")
        if not self._hand_over(data):
            raise self._failure()

    def close(self) -> None:
        if self.written != self.size:
            self.abort()
            raise DamagedObject(f"{self.what}: {self.written} of {self.size} bytes written")
        self._hand_over(_EOF)
        self._thread.join()
        if self._error is not None:
            raise self._error

    def abort(self) -> None:
        self._hand_over(_ABORT)
        self._thread.join()
