"""The bounded, fair pool that does a server's request work off Zenoh's callback threads.

Zenoh runs each callback entity on one thread, one call at a time, so whatever a callback does
delays every later query to the same key. A solve query needs real work before it can be
answered even from the store: its JSON is read, the catalog is consulted, the kind validates
the spec (importing the kind's module the first time, loading a grid for the placement kinds)
and the digest is taken. The callback therefore only checks what costs nothing (the key, the
payload's size as Zenoh reports it, the small attachment) and hands the rest to this pool.

- **Bounded**: `threads` threads; at most `per_client` items waiting per client and `total`
  altogether. An item that does not fit is refused at once (`submit` returns False: the server
  answers `busy`), so a flood costs the flooder its own refusals and nothing grows without bound.
- **Fair**: the threads take the clients in turn (round robin over the clients with work
  waiting), so one client's hundred requests wait behind each other, not in front of another
  client's one.

The client is the name a request gives itself (`service.protocol.RequestAttachment.client`), ""
for requests that give none; internal work (relaying a forwarded answer, a requester that left)
uses its own name and may not be refused.
"""
from __future__ import annotations

import collections
import sys
import threading
from collections.abc import Callable

INTERNAL = "@internal"


class FairIntake:
    """A fixed set of threads running callables, clients taken in turn.

    Parameters
    ----------
    threads : int
        Worker threads.
    per_client : int
        Items one client may have waiting.
    total : int
        Items all clients together may have waiting.
    name : str
        Prefix of the threads' names.
    fair : bool, default True
        False: one first-in first-out queue for everyone (for comparisons: `bench.bench_service`).
    """

    def __init__(self, threads: int, per_client: int, total: int, name: str = "synth-intake", fair: bool = True):
        if threads < 1 or per_client < 1 or total < 1:
            raise ValueError("threads, per_client and total must be >= 1")
        self.per_client, self.total, self.fair = per_client, total, fair
        self._queues: dict[str, collections.deque[tuple[Callable[[], None], Callable[[], None] | None]]] = {}
        self._turn: collections.deque[str] = collections.deque()   # clients with work, in turn order
        self._waiting = 0
        self._cond = threading.Condition()
        self._closing = False
        self.refused = 0
        self._threads = [threading.Thread(target=self._run, name=f"{name}-{i}", daemon=True) for i in range(threads)]
        for thread in self._threads:
            thread.start()

    def submit(self, client: str, work: Callable[[], None], cancel: Callable[[], None] | None = None) -> bool:
        """Queue `work` for `client`; False (nothing queued) when its share or the pool is full.
        `cancel` is called instead of `work` if the pool closes before the work ran."""
        with self._cond:
            if self._closing:
                return False
            if not self.fair:
                client = ""
            queue = self._queues.get(client)
            internal = client == INTERNAL
            if not internal and (self._waiting >= self.total or (queue is not None and len(queue) >= self.per_client)):
                self.refused += 1
                return False
            if queue is None:
                queue = self._queues[client] = collections.deque()
                self._turn.append(client)
            queue.append((work, cancel))
            self._waiting += 1
            self._cond.notify()
            return True

    def waiting(self) -> int:
        with self._cond:
            return self._waiting

    def _take(self) -> Callable[[], None] | None:
        with self._cond:
            while not self._turn and not self._closing:
                self._cond.wait()
            if self._closing:
                return None
            client = self._turn.popleft()
            queue = self._queues[client]
            work, _ = queue.popleft()
            self._waiting -= 1
            if queue:
                self._turn.append(client)   # its next item waits for everyone else's turn
            else:
                del self._queues[client]
            return work

    def _run(self) -> None:
        while True:
            work = self._take()
            if work is None:
                return
            try:
                work()
            except Exception as exc:   # the work answers its own errors; this is a bug
                print(f"synth serve: intake work failed: {type(exc).__name__}: {exc}", file=sys.stderr)

    def close(self, timeout_s: float = 5.0) -> None:
        """Stop the threads; the work that never ran gets its `cancel` call."""
        with self._cond:
            self._closing = True
            left = [cancel for q in self._queues.values() for _, cancel in q if cancel is not None]
            self._queues.clear(), self._turn.clear()
            self._waiting = 0
            self._cond.notify_all()
        for cancel in left:
            try:
                cancel()
            except Exception:
                pass
        for thread in self._threads:
            if thread is not threading.current_thread():
                thread.join(timeout_s)
