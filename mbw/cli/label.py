"""``mbw label ROOT [--run RUN] [--sync sync.json] [--port P] [--no-browser]``: the labeling app in the browser.

Pick the frames to label, click keypoints in all views with the shape prior's multi-view
suggestions, and review the frames a run flagged. Serves on 127.0.0.1 only; the first line on
stdout is the URL with a random session token. Every edit is saved at once to
``ROOT/annot/CAM_<k>.pkl`` (``W_GT``), the previous version kept in ``ROOT/annot/.history/``.
The recording (and the run) is checked before the server starts: bad input is one line naming
the file, exit code 2. Views of different lengths (cameras started by hand) need ``--sync``, a
``sync.json`` from ``mbw sync`` (as ``mbw fit --data.sync`` takes it): the app then shows the
aligned frames and keeps each view's labels in its own frame numbers.
"""

from __future__ import annotations

import argparse
import errno
import socket
import sys
from pathlib import Path

from mbw.errors import InputError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("root", type=Path, metavar="ROOT",
                        help="recording in the MBW-Zoo layout: ROOT/images/CAM_<k>/ (or CAM_<k>.mp4)")
    parser.add_argument("--run", type=Path, default=None, metavar="RUN",
                        help="a finished `mbw fit` run on ROOT: review its flagged frames; its detector "
                             "(RUN/detector.ckpt) proposes joints in views with fewer than 3 clicks")
    parser.add_argument("--sync", type=Path, default=None, metavar="SYNC",
                        help="sync.json from `mbw sync` aligning views of different lengths (as fit's --data.sync)")
    parser.add_argument("--port", type=int, default=0, help="port on 127.0.0.1 (default 0: any free port)")
    parser.add_argument("--no-browser", action="store_true", help="print the URL, do not open a browser")
    parser.add_argument("--fraction", type=float, default=0.015,
                        help="share of frames suggested for labeling (default 0.015)")


def bind(port: int) -> socket.socket:
    """A listening socket on 127.0.0.1:``port``; InputError when the port is taken."""
    if not 0 <= port <= 65535:
        raise InputError(None, f"--port must be in 0..65535, got {port}")
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    try:
        sock.bind(("127.0.0.1", port))
    except OSError as exc:
        sock.close()
        if exc.errno == errno.EADDRINUSE:
            raise InputError(None, f"port {port} on 127.0.0.1 is in use: choose another with --port "
                                   "(0 picks a free one)") from None
        raise InputError(None, f"cannot listen on 127.0.0.1:{port} ({exc.strerror})") from None
    # answers go out at once: without this, Nagle's algorithm and the browser's delayed ACK add
    # 40 ms to every request on a kept-alive connection (accepted sockets inherit the option)
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    sock.listen(64)
    sock.set_inheritable(True)
    return sock


def build_state(root: Path, run: Path | None, fraction: float = 0.015, priors=None, sync: Path | None = None):
    """Check everything and return the :class:`~mbw.label.server.LabelApp` (before serving);
    ``priors``: a :class:`~mbw.label.priors.PriorService` (default settings if None)."""
    import threading

    from mbw.label.detections import DetectorProposals
    from mbw.label.inputs import open_recording
    from mbw.label.review import load_run
    from mbw.label.server import LabelApp
    from mbw.label.storage import LabelStore

    if not 0.0 < fraction <= 1.0:
        raise InputError(None, f"--fraction must be in (0, 1], got {fraction}")
    seq = open_recording(root, sync)
    store = LabelStore(root, seq.view_names, seq.num_frames, [seq.image_size(v) for v in range(seq.num_views)],
                       frame_index=seq.frame_index,
                       file_frames=max(len(s) for s in seq.sources) if seq.frame_index is not None else None)
    results, detector, lock = None, None, threading.Lock()
    if run is not None:
        if store.skeleton is None:
            raise InputError(root / "skeleton.json", "a run needs the recording's skeleton (or its annot/ labels)")
        results = load_run(run, seq.view_names, seq.num_frames, store.skeleton.num_joints)
        detector = DetectorProposals.from_run(run, seq, store.skeleton, results.box, lock)
    return LabelApp(root, seq, store, run=results, fraction=fraction, priors=priors, detector=detector,
                    frame_lock=lock, sync=sync)


def run(args: argparse.Namespace) -> int:
    import uvicorn

    from mbw.label.server import create_app

    state = build_state(Path(args.root), args.run, args.fraction, sync=args.sync)
    sock = bind(args.port)
    port = sock.getsockname()[1]
    url = f"http://127.0.0.1:{port}/?token={state.token}"
    print(url, flush=True)
    print(f"mbw label: serving {args.root} ({len(state.seq.view_names)} views x {state.seq.num_frames} frames); "
          f"labels are saved to {Path(args.root) / 'annot'}; Ctrl-C stops", file=sys.stderr, flush=True)
    if not args.no_browser:
        import webbrowser

        webbrowser.open(url)
    config = uvicorn.Config(create_app(state), log_level="warning", access_log=False, lifespan="off")
    uvicorn.Server(config).run(sockets=[sock])
    print("mbw label: stopped", file=sys.stderr)
    return 0
