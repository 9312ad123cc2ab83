"""Trainings of the shape prior side by side on a CPU's cores (:func:`map_forked`).

The prior trains on one torch thread (its network is too small for more to help), so on a CPU
with two or more cores its restarts can train at the same time: the first in this process, the
others in forked child processes. Each restart seeds its own initialisation and batches, so the
results are the same as one after the other, to the bit. :func:`spare_workers` says how many
children the CPU has room for (0 where processes are not forked: off Linux, with one core, or off
the main thread: a thread that forks while others hold locks can leave the child hung, as the
labeling server's tests showed). A child that has not answered well after the parent's own
training ended (:data:`WAIT_FACTOR`, :data:`WAIT_GRACE`) is stopped, and the caller trains that
restart itself.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from multiprocessing.connection import Connection
from typing import Any

import torch

__all__ = ["WAIT_FACTOR", "WAIT_GRACE", "map_forked", "spare_workers"]

#: a child's answer is awaited for this many times the parent's own work, plus WAIT_GRACE seconds
WAIT_FACTOR = 4.0
WAIT_GRACE = 30.0


def spare_workers(num_threads: int | None) -> int:
    """How many trainings of ``num_threads`` torch threads each (None: torch's current count) fit
    on this process's CPU cores beside its own; 0 off Linux (forking a process with torch's thread
    pools is relied on there only, as torch's DataLoader workers do)."""
    if (not sys.platform.startswith("linux") or "fork" not in multiprocessing.get_all_start_methods()
            or multiprocessing.current_process().daemon  # a daemonic process may not have children
            or threading.current_thread() is not threading.main_thread()):
        return 0
    cores = len(os.sched_getaffinity(0))
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        cores //= max(1, torch.distributed.get_world_size())  # every rank trains its own prior
    return max(0, cores // max(1, num_threads or torch.get_num_threads()) - 1)


def _child(conn: Connection, fn: Callable[..., Any], args: tuple[Any, ...], num_threads: int | None) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is for the parent, which stops its children
    if num_threads:
        torch.set_num_threads(num_threads)
    try:
        result = fn(*args)
    except BaseException:  # the parent reads EOF and runs the call itself, where the error is reported
        conn.close()
        os._exit(1)
    conn.send(result)
    conn.close()


def map_forked(fn: Callable[..., Any], calls: Sequence[tuple[Any, ...]], workers: int, num_threads: int | None,
               here: Callable[[], Any]) -> tuple[Any, list[Any]]:
    """``here()`` in this process while ``fn(*args)`` runs for each of ``calls`` in forked child
    processes, at most ``workers`` at a time (``num_threads`` torch threads each): ``here()``'s
    result and each call's, None for a call whose child raised, died or did not answer within
    ``WAIT_FACTOR`` times ``here()``'s time plus ``WAIT_GRACE`` seconds (the caller runs it
    again itself, and meets any error there).

    An exception in ``here()`` (Ctrl-C among them) stops the children and propagates."""
    ctx = multiprocessing.get_context("fork")
    pending = list(enumerate(calls))
    running: list[tuple[int, Any, Connection]] = []
    results: list[Any] = [None] * len(calls)

    def start() -> None:
        while pending and len(running) < max(1, workers):
            i, args = pending.pop(0)
            mine, theirs = ctx.Pipe(duplex=False)
            proc = ctx.Process(target=_child, args=(theirs, fn, args, num_threads), daemon=True)
            proc.start()
            theirs.close()  # the child's end: closed here, so a dead child reads as EOF
            running.append((i, proc, mine))

    try:
        start()
        t0 = time.monotonic()
        out = here()
        patience = WAIT_FACTOR * (time.monotonic() - t0) + WAIT_GRACE
        while running:
            i, proc, conn = running[0]
            try:
                results[i] = conn.recv() if conn.poll(patience) else None  # None: no answer in time
            except (EOFError, OSError):  # the child raised or died before sending
                results[i] = None
            running.pop(0)
            if proc.is_alive():
                proc.terminate()
            proc.join()
            conn.close()
            start()
        return out, results
    finally:
        for _, proc, conn in running:
            if proc.is_alive():
                proc.terminate()
            proc.join()
            conn.close()
