"""A preloaded ``mbw`` runner: import mbw (torch, lightning) once, then fork one child per command.

Starting ``python -m mbw`` costs several CPU seconds of imports before a command looks at its
input; the bad-input suite runs dozens of commands that fail within milliseconds after that.
This script imports the CLI and every subcommand module once (running no torch operation, so
no thread pool exists to be broken by ``fork``), then runs each job in a forked child exactly
as ``python -m mbw`` would (``sys.exit(main(argv))``: an uncaught exception prints its
traceback and exits 1), with stdout/stderr going to files. Each child is a real process with
its own exit code; the parent only waits.

A job may name a ``trigger`` file and a ``signal``: the moment the file exists the child gets
that signal (SIGKILL or SIGINT at a chosen point of a run); ``signalled`` then says so. Or it may
name ``interrupt_at`` (``"module:Class.method"`` or ``"module:function"``): the child sends itself
SIGINT on the first call of that function, so Ctrl-C lands exactly there; with ``"swallow": true``
the function catches the ``KeyboardInterrupt`` and goes on, as a finaliser (``__del__``) would.

Usage (stdin: a JSON object ``{"jobs": [{"argv": [...], "stdout": FILE, "stderr": FILE,
"cwd": DIR[, "trigger": FILE, "signal": 9]}, ...], "workers": 2, "timeout": 240}``; stdout: a
JSON list of ``{"rc": int, "timed_out": bool, "signalled": bool}`` in job order)::

    python tests/reliability/preloaded.py < jobs.json
"""

from __future__ import annotations

import json
import os
import signal
import sys
import time
import traceback
from typing import Any


def _child(job: dict[str, Any]) -> None:
    """Run one ``mbw`` command in this (forked) process and ``_exit`` with its code."""
    rc = 1
    try:
        os.chdir(job["cwd"])
        null = os.open(os.devnull, os.O_RDONLY)
        os.dup2(null, 0)
        for fd, key in ((1, "stdout"), (2, "stderr")):
            f = os.open(job[key], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
            os.dup2(f, fd)
            os.close(f)
        sys.stdout = open(1, "w", buffering=1, closefd=False)  # noqa: SIM115
        sys.stderr = open(2, "w", buffering=1, closefd=False)  # noqa: SIM115
        sys.argv = ["mbw", *job["argv"]]
        if job.get("interrupt_at"):
            _interrupt_at(job["interrupt_at"], bool(job.get("swallow")), job["stdout"] + ".fired")
        from mbw.cli import main

        try:
            code = main(list(job["argv"]))
        except SystemExit as exc:  # what the interpreter does with sys.exit(x)
            code = exc.code
        if code is None:
            rc = 0
        elif isinstance(code, int):
            rc = code
        else:
            print(code, file=sys.stderr)
            rc = 1
    except BaseException:  # an uncaught exception: the interpreter prints it and exits 1
        traceback.print_exc()
        rc = 1
    finally:
        for s in (sys.stdout, sys.stderr):
            try:
                s.flush()
            except Exception:  # noqa: BLE001 - nothing left to report to
                pass
        os._exit(rc & 0xFF)


def _interrupt_at(target: str, swallow: bool, marker: str) -> None:
    """Make the first call of ``target`` send this process SIGINT (see the module docstring) and
    create ``marker``, so the parent knows the interrupt happened where it was asked for."""
    import importlib

    module, _, path = target.partition(":")
    owner: Any = importlib.import_module(module)
    *parents, name = path.split(".")
    for p in parents:
        owner = getattr(owner, p)
    original = getattr(owner, name)
    fired = False

    def wrapper(*args: Any, **kwargs: Any) -> Any:
        nonlocal fired
        if not fired:
            fired = True
            open(marker, "w").close()
            try:
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(0.05)  # the handler runs here, at the next bytecode
            except KeyboardInterrupt:
                if not swallow:
                    raise
        return original(*args, **kwargs)

    setattr(owner, name, wrapper)


def run_jobs(jobs: list[dict[str, Any]], workers: int, timeout: float) -> list[dict[str, Any]]:
    """Run ``jobs`` in forked children, at most ``workers`` at a time."""
    results: list[dict[str, Any] | None] = [None] * len(jobs)
    running: dict[int, tuple[int, float]] = {}  # pid -> (job index, start time)
    signalled: set[int] = set()  # job indices whose trigger fired
    todo = list(range(len(jobs)))
    while todo or running:
        while todo and len(running) < workers:
            i = todo.pop(0)
            sys.stdout.flush()
            pid = os.fork()
            if pid == 0:
                _child(jobs[i])
            running[pid] = (i, time.monotonic())
        for p, (i, _) in running.items():
            trigger = jobs[i].get("trigger")
            if trigger and i not in signalled and os.path.exists(trigger):
                os.kill(p, int(jobs[i].get("signal", signal.SIGKILL)))
                signalled.add(i)
        pid, status = os.waitpid(-1, os.WNOHANG)
        if pid == 0:
            now = time.monotonic()
            for p, (i, t0) in list(running.items()):
                if now - t0 > timeout:
                    os.kill(p, signal.SIGKILL)
                    os.waitpid(p, 0)
                    del running[p]
                    results[i] = {"rc": -9, "timed_out": True, "signalled": i in signalled}
            time.sleep(0.005)
            continue
        i, _ = running.pop(pid)
        rc = os.waitstatus_to_exitcode(status)
        fired = os.path.exists(jobs[i]["stdout"] + ".fired")
        results[i] = {"rc": rc, "timed_out": False, "signalled": i in signalled or fired}
    return [r for r in results if r is not None]


def main() -> int:
    request = json.load(sys.stdin)
    import mbw.cli
    import mbw.cli.fit  # noqa: F401 - LightningCLI and the whole training stack

    mbw.cli.build_parser()  # imports every subcommand module
    out = run_jobs(request["jobs"], int(request.get("workers", 2)), float(request.get("timeout", 240)))
    json.dump(out, sys.stdout)
    return 0


if __name__ == "__main__":
    sys.exit(main())
