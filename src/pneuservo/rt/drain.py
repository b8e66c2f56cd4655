"""The log writer's own process: drains the shared-memory ring into an Arrow IPC stream.

A thread formatting text in the loop's process was measured to make every period miss (it
holds the GIL; docs/realtime.md, "Timing"), so the loop only copies one row per period into
a preallocated ring in shared memory (:mod:`pneuservo.rt.recorder`) and this process,
started before the run, does the rest: every ``interval`` seconds it takes the rows written
since the last time, appends them to the stream file as one record batch and flushes it, and
(optionally) redraws the live status line. It ignores SIGINT (a Ctrl-C on the terminal
reaches the whole process group: the loop handles it and tells this process when to finish),
finishes on its own when the loop's process dies, and always closes the stream properly, so
the file is complete and readable however the run ended. It imports only NumPy and pyarrow
(and Rich for the status); the stream's metadata key and its reader are in :mod:`pneuservo.sim.logs`.

It also sends the live feed (:mod:`pneuservo.rt.feed`): after each drain, the decimated
rows to ``pneuservo view``; between drains it waits on the feed's socket instead of
sleeping, so a Stop request from the view sets the header's ``STOP`` word at once.

Shared-memory layout: an int64 header (:data:`HEADER` slots) then a float64 ring
``[capacity, n_columns]``. The loop writes row ``head % capacity``, then ``head += 1``;
this process publishes ``tail`` (rows written to the file) and ``STOP``: :data:`STOP_VIEW` (a
view asked for a stop) or :data:`STOP_WRITE_FAILED` (the file cannot be written: a full disk,
a removed folder), on which the loop goes to the safe state and ends the run.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import time
from typing import Any

from ..sim.logs import META_KEY

__all__ = ["HEAD", "TAIL", "DONE", "READY", "LOST", "CLOSED", "STOP", "STOP_VIEW", "STOP_WRITE_FAILED", "HEADER",
           "HEADER_BYTES", "drain_main", "main"]

HEAD, TAIL, DONE, READY, LOST, CLOSED, MAX_WRITE_NS, BATCHES, STOP = range(9)
HEADER = 16
#: values of the STOP word: a view's Stop; the log file could not be written
STOP_VIEW, STOP_WRITE_FAILED = 1, 2
HEADER_BYTES = HEADER * 8


def drain_main(shm_name: str, capacity: int, names: list[str], units: dict[str, str], path: str, metadata: str,
               overwrite: bool, parent_pid: int, interval: float, status: dict[str, Any] | None,
               feed: dict[str, Any] | None = None, result_fd: int | None = None) -> None:
    """Entry point of the writer process (arguments as :class:`pneuservo.rt.recorder.StreamRecorder` passes them).

    ``feed`` (optional): ``host``, ``port``, ``nonce``, ``decimation`` and ``hello`` of the
    live feed (:class:`pneuservo.rt.feed.FeedPublisher`). ``result_fd`` (optional): a pipe the
    writer closes with one JSON object, ``{"stop_requests": [...]}`` (who asked for a stop from
    the view: :attr:`pneuservo.rt.feed.FeedPublisher.stop_requests`), for the run's log.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    stop = {"term": False}
    signal.signal(signal.SIGTERM, lambda *_: stop.__setitem__("term", True))
    import numpy as np
    import pyarrow as pa
    import pyarrow.ipc as ipc

    buf, release = _attach(shm_name, HEADER_BYTES + capacity * len(names) * 8)
    ncols = len(names)
    header = np.ndarray((HEADER,), dtype=np.int64, buffer=buf, offset=0)
    ring = np.ndarray((capacity, ncols), dtype=np.float64, buffer=buf, offset=HEADER_BYTES)
    flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if overwrite else os.O_EXCL)
    fd = os.open(path, flags, 0o666)
    sink = os.fdopen(fd, "wb")
    meta = {META_KEY: json.dumps({"units": units, "metadata": json.loads(metadata)}).encode()}
    schema = pa.schema([pa.field(n, pa.float64()) for n in names], metadata=meta)
    writer = ipc.new_stream(sink, schema)
    sink.flush()
    live = None
    if status is not None:
        from .status import LiveStatus

        live = LiveStatus(status)
    publisher = _feed_publisher(feed, names, path)
    header[READY] = 1
    tail = 0
    ending = "completed"
    try:
        while True:
            done = bool(header[DONE]) or stop["term"] or os.getppid() != parent_pid
            if done and not header[DONE]:
                ending = "the run's process is gone" if os.getppid() != parent_pid else "writer terminated"
            head = int(header[HEAD])
            if head > tail:
                if head - tail > capacity:  # the loop lapped the ring: those rows are gone
                    header[LOST] += head - tail - capacity
                    tail = head - capacity
                t0 = time.monotonic_ns()
                idx = np.arange(tail, head) % capacity
                cols = np.ascontiguousarray(ring[idx].T)
                try:
                    writer.write_batch(pa.record_batch([pa.array(c) for c in cols], schema=schema))
                    sink.flush()
                except OSError as exc:  # a full disk, a removed folder: the loop stops the run at 5 V
                    header[STOP] = STOP_WRITE_FAILED
                    ending = f"the log could not be written: {exc.strerror or exc}"
                    print(f"error: {path}: {exc.strerror or exc}; the run stops at 5 V (its rows after "
                          f"{tail} are kept in memory for the result file)", file=sys.stderr, flush=True)
                    break
                header[MAX_WRITE_NS] = max(int(header[MAX_WRITE_NS]), time.monotonic_ns() - t0)
                header[BATCHES] += 1
                tail = head
                header[TAIL] = tail
                if live is not None:
                    live.update(cols[:, -1])
                if publisher is not None:
                    publisher.rows(cols, final=done and int(header[HEAD]) == tail)
            if done and int(header[HEAD]) == tail:
                break
            if publisher is None:
                time.sleep(interval)
            else:
                publisher.hello()
                _wait_for_stop(publisher, header, interval)
    finally:
        try:
            writer.close()
            sink.flush()
            os.fsync(sink.fileno())
        except OSError:  # the disk that failed a write: the stream ends where it could
            pass
        try:
            sink.close()
        except OSError:
            pass
        if live is not None:
            live.stop()
        if publisher is not None:
            publisher.end({"rows": tail, "lost": int(header[LOST]), "ending": ending,
                           "stop_requests": publisher.stop_requests})
            publisher.close()
        if result_fd is not None:
            _send_result(result_fd, {"stop_requests": publisher.stop_requests[:16] if publisher is not None else []})
        header[CLOSED] = 1
        del header, ring
        release()


def _send_result(fd: int, info: dict[str, Any]) -> None:
    """Write ``info`` (JSON, at most 16 kB: within a pipe's buffer, so never blocking) to the parent's pipe."""
    data = json.dumps(info).encode()
    if len(data) > 16384:
        data = json.dumps({"stop_requests": [], "truncated": True}).encode()
    try:
        os.write(fd, data)
        os.close(fd)
    except OSError as exc:  # the parent is gone: nobody to tell; the stream file holds the rows
        print(f"pneuservo log writer: could not return its result to the run ({exc})", file=sys.stderr, flush=True)


def _feed_publisher(feed: dict[str, Any] | None, names: list[str], path: str):
    """The live feed's sender, or None (no feed asked for, or no socket to be had: the log matters more)."""
    if not feed:
        return None
    from .feed import FeedPublisher

    try:
        publisher = FeedPublisher(feed["host"], feed["port"], feed["nonce"],
                                  {**feed.get("hello", {}), "stream": os.path.abspath(path), "writer_pid": os.getpid(),
                                   "started": time.time()}, names, feed["decimation"])
    except OSError:
        return None
    publisher.hello(force=True)
    return publisher


def _wait_for_stop(publisher, header, interval: float) -> None:
    """Wait ``interval`` s for the next drain, answering a view's stop request at once (sets ``STOP``)."""
    import select

    end = time.monotonic() + interval
    while True:
        left = end - time.monotonic()
        if left <= 0:
            return
        try:
            ready, _, _ = select.select([publisher.sock], [], [], left)
        except (OSError, ValueError):  # pragma: no cover - the socket is ours and open
            time.sleep(left)
            return
        if ready and publisher.poll_stop() is not None:
            header[STOP] = STOP_VIEW


def _attach(name: str, size: int):
    """Map the loop's shared-memory segment; returns ``(buffer, release)``.

    On Linux the segment is the file ``/dev/shm/<name>``: mapping it directly keeps this
    process's ``multiprocessing`` resource tracker out of it (the tracker would unlink a
    segment it thinks this process leaked; the loop's process owns it).
    """
    import mmap

    path = os.path.join("/dev/shm", name.lstrip("/"))
    if os.path.exists(path):
        fd = os.open(path, os.O_RDWR)
        try:
            mm = mmap.mmap(fd, size)
        finally:
            os.close(fd)
        return mm, mm.close
    from multiprocessing import resource_tracker, shared_memory  # pragma: no cover - not Linux

    shm = shared_memory.SharedMemory(name=name)
    try:
        resource_tracker.unregister(shm._name, "shared_memory")  # type: ignore[attr-defined]
    except Exception as exc:  # the tracker may then unlink the segment at exit: said, the log goes on
        print(f"log writer: cannot detach the shared-memory segment from the resource tracker ({exc})",
              file=sys.stderr, flush=True)
    return shm.buf, shm.close


def main() -> None:
    """``python -m pneuservo.rt.drain``: the arguments of :func:`drain_main` as one JSON object on stdin.

    A plain subprocess rather than ``multiprocessing``: a spawned ``multiprocessing`` child
    re-imports the parent's main script, which would run a user's script a second time.
    """
    import sys

    args = json.loads(sys.stdin.readline())
    drain_main(**args)


if __name__ == "__main__":
    main()
