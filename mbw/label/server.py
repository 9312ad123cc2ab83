"""The Starlette app of ``mbw label``: three pages (pick, label, review) and a small JSON API.

Every request needs the session token, as ``?token=`` (the page URL printed at start; the reply
then sets an HttpOnly, SameSite=Strict cookie) or that cookie; otherwise 403. Only the hosts
``127.0.0.1`` and ``localhost`` are answered (no DNS rebinding). Frames and views come from the
browser as integers only; static files are served from the package by Starlette's
``StaticFiles``, which refuses paths outside its folder. Errors are JSON ``{"error": ...}`` with a
4xx status (409 for an edit based on an old version); nothing is written on an error.
"""

from __future__ import annotations

import json
import secrets
import threading
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from starlette.applications import Starlette
from starlette.concurrency import run_in_threadpool
from starlette.exceptions import HTTPException
from starlette.middleware import Middleware
from starlette.middleware.base import BaseHTTPMiddleware
from starlette.middleware.trustedhost import TrustedHostMiddleware
from starlette.requests import Request
from starlette.responses import FileResponse, HTMLResponse, JSONResponse, RedirectResponse, Response
from starlette.routing import Mount, Route
from starlette.staticfiles import StaticFiles

from mbw.errors import MbwError
from mbw.io.frames import ImageFolderSource
from mbw.label import selection, suggest
from mbw.label.detections import DetectorProposals, LockedFrames
from mbw.label.priors import PriorService
from mbw.label.review import RunResults, continue_command, points_json
from mbw.label.storage import BadEdit, LabelStore, VersionConflict
from mbw.skeleton import Skeleton

STATIC = Path(__file__).parent / "static"
PAGES = ("pick", "label", "review")
COOKIE = "mbw_token"
MAX_BODY = 1 << 20  # bytes of a JSON request
#: a click is flagged when its leave-one-out residual exceeds this times the prior's threshold
FLAG_FACTOR = 2.0


class LabelApp:
    """The state behind the routes: the recording, its labels, the prior and the run."""

    def __init__(
        self,
        root: Path,
        seq,
        store: LabelStore,
        run: RunResults | None = None,
        token: str | None = None,
        fraction: float = 0.015,
        priors: PriorService | None = None,
        detector: DetectorProposals | None = None,
        frame_lock: threading.Lock | None = None,
        sync: Path | None = None,
    ) -> None:
        self.root, self.seq, self.store, self.run = Path(root), seq, store, run
        self.sync = sync  # the sync.json aligning the views, if any (the retraining command takes it too)
        #: held while a frame is decoded (a video decoder serves one thread at a time)
        self.frame_lock = frame_lock or threading.Lock()
        self.frames = LockedFrames(seq, self.frame_lock)
        self.detector = detector
        self.token = token or secrets.token_urlsafe(24)
        self.fraction = float(fraction)
        self.priors = priors or PriorService()
        self.pick_state: dict[str, Any] = {"state": "idle", "done": 0, "total": 0, "frames": []}
        self._pick_lock = threading.Lock()
        self.update_prior()

    # -- helpers ---------------------------------------------------------------------------
    def update_prior(self) -> None:
        W = self.store.all_labels()
        if W is None:
            return
        if self.run is not None:
            self.priors.update(W, self.run.W, self.run.accepted)
        else:
            self.priors.update(W)

    def info(self) -> dict:
        sk = self.store.skeleton
        sel = self.store.selection()
        labeled = self.store.labeled_frames()
        return {
            "views": self.seq.view_names,
            "num_frames": self.seq.num_frames,
            "sizes": [list(self.seq.image_size(v)) for v in range(self.seq.num_views)],
            "skeleton": None if sk is None else sk.to_dict(),
            "selection": sel if sel is not None else sorted({*self.pick_state["frames"], *labeled}),
            "selection_saved": sel is not None,
            "labeled": labeled,
            "run": None if self.run is None else str(self.run.run_dir),
            "prior": self.priors.status(),
        }

    def start_pick(self) -> None:
        """Compute the suggested frames in a background thread (once)."""
        with self._pick_lock:
            if self.pick_state["state"] != "idle":
                return
            self.pick_state.update(state="running", total=0, done=0)

        def progress(done: int, total: int) -> None:
            self.pick_state.update(done=done, total=total)

        def work() -> None:
            try:
                frames = selection.suggest_frames(self.frames, fraction=self.fraction, progress=progress)
                self.pick_state.update(state="done", frames=frames)
            except Exception as exc:  # an unreadable frame (MbwError) or a bug: shown on the page
                self.pick_state.update(state="failed", error=f"cannot pick frames: {exc}")

        threading.Thread(target=work, daemon=True, name="mbw-pick").start()

    def proposal(self, frame: int) -> dict:
        W, _ = self.store.get(frame)
        if W is None:
            return {"W": None, "source": [], "flags": [], "prior": self.priors.status()}
        predict = self.priors.predictor()
        fallback, source, detector_error = None, "run", None
        if self.detector is not None and not suggest.known_views(W, self.priors.min_view_clicks).all():
            try:
                fallback, source = self.detector.get(frame), "detector"
            except Exception as exc:  # the run's stored labels stand in; the page says why
                detector_error = f"the run's detector failed on frame {frame} ({type(exc).__name__}: {exc})"
        if fallback is None and self.run is not None:
            fallback = self.run.W[frame]
        prop = suggest.propose(predict, W, self.priors.min_view_clicks, fallback, source)
        flags: list[suggest.Flag] = []
        if predict is not None:
            sk = self.store.skeleton
            flags = suggest.check_clicks(predict, W, FLAG_FACTOR * self.priors.threshold, sk.pairs if sk else (),
                                         self.priors.min_view_clicks)
        names = list(self.store.skeleton.names) if self.store.skeleton else []
        return {
            "W": points_json(prop.W),
            "source": prop.source,
            "flags": [{"view": f.view, "joint": f.joint, "swap": f.swap, "error": round(f.error, 4),
                       "message": f.message(names)} for f in flags],
            "prior": self.priors.status(),
            "detector_error": detector_error,
        }


# -- request parsing -------------------------------------------------------------------------
async def _json(request: Request) -> dict:
    body = await request.body()
    if len(body) > MAX_BODY:
        raise HTTPException(413, f"request body over {MAX_BODY} bytes")
    try:
        data = json.loads(body or b"null")
    except ValueError as exc:
        raise HTTPException(400, f"the body is not JSON ({exc})") from None
    if not isinstance(data, dict):
        raise HTTPException(400, "the body must be a JSON object")
    return data


def _points(value: Any, shape: tuple[int, int]) -> np.ndarray:
    """JSON [[ [x, y] | null ] * P] * V -> (V, P, 2) float64 with NaN for null."""
    v, p = shape
    if not isinstance(value, list) or len(value) != v or any(not isinstance(r, list) or len(r) != p for r in value):
        raise HTTPException(400, f"'W' must be a list of {v} views, each a list of {p} points [x, y] or null")
    out = np.full((v, p, 2), np.nan)
    for i, row in enumerate(value):
        for j, pt in enumerate(row):
            if pt is None:
                continue
            if (not isinstance(pt, list) or len(pt) != 2
                    or not all(isinstance(c, int | float) and not isinstance(c, bool) for c in pt)):
                raise HTTPException(400, f"view {i}, joint {j}: a point must be [x, y] numbers or null")
            out[i, j] = pt
    return out


def _error(status: int, message: str, **extra: Any) -> JSONResponse:
    return JSONResponse({"error": message, **extra}, status_code=status)


# -- the app ---------------------------------------------------------------------------------
def create_app(state: LabelApp) -> Starlette:
    """The ASGI app serving ``state``."""

    async def page(request: Request) -> Response:
        name = request.url.path.strip("/") or "label"
        if name not in PAGES:
            raise HTTPException(404, "no such page")
        return HTMLResponse((STATIC / f"{name}.html").read_text(encoding="utf-8"),
                            headers={"Cache-Control": "no-store"})

    async def index(request: Request) -> Response:
        first = "review" if state.run is not None else ("label" if state.store.labeled_frames() else "pick")
        return RedirectResponse(f"/{first}?token={state.token}")

    async def info(request: Request) -> Response:
        return JSONResponse(state.info())

    async def image(request: Request) -> Response:
        v, i = request.path_params["view"], request.path_params["frame"]
        if not (0 <= v < state.seq.num_views and 0 <= i < state.seq.num_frames):
            raise HTTPException(404, f"no frame {i} in view {v}")
        width = request.query_params.get("w")
        src = state.seq.sources[v]
        headers = {"Cache-Control": "private, max-age=3600"}
        if width is None and isinstance(src, ImageFolderSource):
            return FileResponse(src.files[state.seq.source_index(v, i)], headers=headers)
        img = await run_in_threadpool(state.frames.frame, v, i)
        if width is not None:
            try:
                w = int(width)
            except ValueError:
                raise HTTPException(400, "w must be an integer width in pixels") from None
            if not 16 <= w <= 4096:
                raise HTTPException(400, "w must be in 16..4096")
            h = max(1, round(img.shape[0] * w / img.shape[1]))
            img = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
        ok, buf = cv2.imencode(".jpg", cv2.cvtColor(img, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 88])
        if not ok:
            raise HTTPException(500, "JPEG encoding failed")
        return Response(buf.tobytes(), media_type="image/jpeg", headers=headers)

    async def get_frame(request: Request) -> Response:
        i = request.path_params["frame"]
        if state.detector is not None and 0 <= i < state.seq.num_frames:
            state.detector.prefetch(i)  # first display: the detector runs while the images load
        W, version = state.store.get(i)
        out = {"frame": i, "W": None if W is None else points_json(W), "version": version}
        if state.run is not None:
            out["run"] = state.run.frame(i)
        return JSONResponse(out)

    async def put_frame(request: Request) -> Response:
        i = request.path_params["frame"]
        data = await _json(request)
        sk = state.store.skeleton
        if sk is None:
            raise HTTPException(400, "define the skeleton before labeling")
        version = data.get("version")
        if not isinstance(version, str):
            raise HTTPException(400, "'version' (a string from GET /api/frame) is required")
        W = _points(data.get("W"), (state.seq.num_views, sk.num_joints))
        try:
            new = state.store.put(i, W, version)
        except VersionConflict as exc:
            cur, ver = state.store.get(i)
            return _error(409, str(exc), version=ver, W=None if cur is None else points_json(cur))
        state.update_prior()
        return JSONResponse({"frame": i, "version": new})

    async def get_suggest(request: Request) -> Response:
        return JSONResponse(await run_in_threadpool(state.proposal, request.path_params["frame"]))

    async def skeleton(request: Request) -> Response:
        if request.method == "GET":
            sk = state.store.skeleton
            return JSONResponse(None if sk is None else sk.to_dict())
        data = await _json(request)
        try:
            sk = Skeleton.from_dict(data)
        except (TypeError, ValueError, KeyError) as exc:
            raise HTTPException(400, f"invalid skeleton: {exc}") from None
        if not data.get("names"):
            raise HTTPException(400, "a skeleton needs joint 'names'")
        state.store.set_skeleton(sk)
        return JSONResponse(sk.to_dict())

    async def pick(request: Request) -> Response:
        state.start_pick()
        sel = state.store.selection()
        return JSONResponse({**state.pick_state, "selection": sel, "labeled": state.store.labeled_frames()})

    async def put_selection(request: Request) -> Response:
        data = await _json(request)
        frames = data.get("frames")
        if not isinstance(frames, list) or not all(isinstance(i, int) and not isinstance(i, bool) for i in frames):
            raise HTTPException(400, "'frames' must be a list of frame numbers")
        return JSONResponse({"selection": state.store.set_selection(frames)})

    async def review(request: Request) -> Response:
        run = state.run
        if run is None:
            raise HTTPException(404, "no run to review: start mbw label with --run RUN")
        unc = np.where(np.isfinite(run.uncertainty), run.uncertainty, -1.0)
        return JSONResponse({
            "run": str(run.run_dir),
            "rows": run.rows,
            "accepted": run.accepted.T.astype(int).tolist(),  # (V, N)
            "uncertainty": np.round(unc.T, 4).tolist(),  # (V, N), -1 where unscored
            "command": continue_command(state.root, run.run_dir, state.sync),
        })

    async def on_http_error(request: Request, exc: Exception) -> Response:
        assert isinstance(exc, HTTPException)
        return _error(exc.status_code, str(exc.detail))

    async def on_bad_edit(request: Request, exc: Exception) -> Response:
        return _error(400, str(exc))

    async def on_crash(request: Request, exc: Exception) -> Response:  # never a traceback page
        return _error(500, f"internal error in mbw label ({type(exc).__name__}: {exc}); please report it")

    async def check_token(request: Request, call_next):
        ok = secrets.compare_digest(request.query_params.get("token", ""), state.token) or secrets.compare_digest(
            request.cookies.get(COOKIE, ""), state.token)
        if not ok:
            return _error(403, "missing or wrong session token: open the URL that mbw label printed")
        response = await call_next(request)
        if request.cookies.get(COOKIE) != state.token:
            response.set_cookie(COOKIE, state.token, httponly=True, samesite="strict")
        return response

    routes = [
        Route("/", index),
        *[Route(f"/{p}", page) for p in PAGES],
        Route("/favicon.ico", lambda request: Response(status_code=204)),
        Route("/api/info", info),
        Route("/api/image/{view:int}/{frame:int}.jpg", image),
        Route("/api/frame/{frame:int}", get_frame, methods=["GET"]),
        Route("/api/frame/{frame:int}", put_frame, methods=["PUT"]),
        Route("/api/suggest/{frame:int}", get_suggest),
        Route("/api/skeleton", skeleton, methods=["GET", "PUT"]),
        Route("/api/pick", pick),
        Route("/api/selection", put_selection, methods=["PUT"]),
        Route("/api/review", review),
        Mount("/static", StaticFiles(directory=STATIC), name="static"),
    ]
    return Starlette(
        routes=routes,
        middleware=[
            Middleware(TrustedHostMiddleware, allowed_hosts=["127.0.0.1", "localhost"]),
            Middleware(BaseHTTPMiddleware, dispatch=check_token),
        ],
        exception_handlers={HTTPException: on_http_error, BadEdit: on_bad_edit, MbwError: on_bad_edit,
                            Exception: on_crash},
    )
