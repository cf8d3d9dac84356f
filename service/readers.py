"""Spec readers: the processes that read a solve request's spec and take its digest.

To answer a solve request at all (even from the store) the server needs the digest of the spec it
asks for: the JSON is read, the catalog consulted, the kind validates every field (a placement
spec loads and checks its grid, about 10 ms) and the normalised spec is hashed. That is CPU work
in Python; done on threads of the server it holds the GIL, and a flood of new specs from one
client then delays every other client's store hits (measured: 2.6-2.8x with two reader threads
in the server process, `bench.bench_service`). So it is done here, in `processes` separate
processes (spawned, never forked; one request at a time each; niced, memory-limited): the
server's intake threads only send the payload's bytes and wait on a pipe, with the GIL released.

A reader that takes longer than `timeout_s` (a spec built to be slow to read) is killed and
replaced; the request is `bad_request`. A reader that dies is replaced; the request is
`internal` naming the signal. The solver process reads the same bytes again when it solves
(`service.pool`), so the server itself never parses a spec.
"""
from __future__ import annotations

import multiprocessing
import os
import queue
import signal
import sys
import threading

from service.protocol import ErrorCode, RequestLimits, ServiceError


def _reader_main(conn, parent_pid: int, limits: RequestLimits, memory_mib: int | None) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    from service.pool import ProcessLimits, _apply_memory_limit, _die_with_parent, name_process, receive
    name_process(b"synth-reader")
    _die_with_parent(parent_pid)
    _apply_memory_limit(ProcessLimits(memory_mib=memory_mib, cpu_s_per_task=None, nice=10))
    from problems import catalog
    from service import protocol
    from synth import kinds, pipeline
    from synth.errors import SpecError
    for name in kinds.names():   # every import now, none per request
        kinds.get(name)
    problems = catalog.names()
    conn.send(("ready",))
    for problem, payload in receive(conn):
        try:
            body = protocol.read_solve_body(problem, payload, limits, problems)
            _, raw = catalog.resolve(*protocol.target_and_overrides(problem, body))
            conn.send(("ok", pipeline.normalise(raw, allow_local_files=False).digest))
        except ServiceError as exc:
            conn.send(("error", exc.to_dict()))
        except SpecError as exc:
            conn.send(("error", ServiceError.from_spec_error(exc).to_dict()))
        except RecursionError:
            conn.send(("error", ServiceError(ErrorCode.BAD_REQUEST, "payload: nested too deeply",
                                             field="payload").to_dict()))
        except MemoryError:
            conn.send(("error", ServiceError(ErrorCode.BAD_REQUEST, "payload: the spec needs more memory "
                                             "than a reader has to be read", field="payload").to_dict()))
        except Exception as exc:   # a bug: reported, the reader goes on
            conn.send(("error", ServiceError(ErrorCode.INTERNAL, f"{type(exc).__name__}: {exc}").to_dict()))


class _Reader:
    def __init__(self, context, limits: RequestLimits, memory_mib: int | None, ready_timeout_s: float):
        parent, child = context.Pipe(duplex=True)
        self.process = context.Process(target=_reader_main, args=(child, os.getpid(), limits, memory_mib),
                                       name="synth-spec-reader", daemon=True)
        self.process.start()
        child.close()
        self.conn = parent
        if not (parent.poll(ready_timeout_s) and parent.recv() == ("ready",)):
            self.stop()
            raise RuntimeError(f"a spec reader process was not ready after {ready_timeout_s} s")

    def stop(self) -> None:
        try:
            self.conn.send(None)
        except (OSError, ValueError):
            pass
        self.conn.close()
        self.process.join(1.0)
        if self.process.is_alive():
            self.process.kill()
            self.process.join(1.0)


class SpecReaders:
    """A fixed set of reader processes, one request at a time each.

    Parameters
    ----------
    processes : int
    limits : RequestLimits
        What a request may be (payload size, JSON depth).
    memory_mib : int or None
        Address-space limit of each reader.
    timeout_s : float
        How long one spec may take to read before its reader is replaced.
    """

    def __init__(self, processes: int, limits: RequestLimits, *, memory_mib: int | None = 2048,
                 timeout_s: float = 60.0, ready_timeout_s: float = 120.0):
        self._context = multiprocessing.get_context("spawn")
        self._limits, self._memory_mib = limits, memory_mib
        self.timeout_s, self._ready_timeout_s = timeout_s, ready_timeout_s
        self._idle: queue.Queue[_Reader] = queue.Queue()
        self._all: list[_Reader] = []
        self._lock = threading.Lock()
        self._closed = False
        self.replaced = 0
        for _ in range(processes):
            self._add(self._spawn())

    def _spawn(self) -> _Reader:
        return _Reader(self._context, self._limits, self._memory_mib, self._ready_timeout_s)

    def _add(self, reader: _Reader) -> None:
        with self._lock:
            self._all.append(reader)
        self._idle.put(reader)

    def digest(self, problem: str, payload: bytes) -> str:
        """The digest of the spec a solve request for `problem` with this payload asks for.

        Raises
        ------
        ServiceError
            ``bad_request`` (field named), ``unknown_problem``, ``too_large``, ``unavailable``
            (closing), ``internal`` (a reader died).
        """
        if self._closed:
            raise ServiceError(ErrorCode.UNAVAILABLE, "the server is shutting down")
        while True:
            try:
                reader = self._idle.get(timeout=1.0)
                break
            except queue.Empty:
                if self._closed:
                    raise ServiceError(ErrorCode.UNAVAILABLE, "the server is shutting down") from None
        healthy = True
        try:
            reader.conn.send((problem, payload))
            if not reader.conn.poll(self.timeout_s):
                healthy = False
                raise ServiceError(ErrorCode.BAD_REQUEST, f"payload: the spec took longer than "
                                   f"{self.timeout_s:g} s to read", field="payload")
            kind, value = reader.conn.recv()
        except (EOFError, OSError, BrokenPipeError):
            healthy = False
            reader.process.join(5.0)
            code = reader.process.exitcode
            raise ServiceError(ErrorCode.INTERNAL, f"the spec reader died (exit status {code})") from None
        finally:
            if healthy:
                self._idle.put(reader)
            else:
                self._replace(reader)
        if kind == "ok":
            return value
        raise ServiceError.from_dict(value)

    def _replace(self, reader: _Reader) -> None:
        reader.process.kill()
        reader.stop()
        with self._lock:
            self._all.remove(reader)
            if self._closed:
                return
        self.replaced += 1
        try:
            self._add(self._spawn())
        except RuntimeError as exc:
            print(f"synth serve: {exc}", file=sys.stderr)

    def close(self) -> None:
        self._closed = True
        with self._lock:
            readers = list(self._all)
            self._all.clear()
        for reader in readers:
            reader.stop()
