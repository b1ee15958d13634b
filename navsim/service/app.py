"""The HTTP API (FastAPI). Every route but /health and the OpenAPI pages needs the bearer token when one
is configured, checked before anything else; bodies over `max_body_bytes` are refused before they are
read whole, and a body goes through the navigator servers' request checks (bounded nesting and numbers,
Unicode text) before FastAPI parses it."""

from __future__ import annotations

import hmac
import json
import math
import shutil
import threading
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Annotated, Literal

from fastapi import FastAPI, HTTPException, Query, Request, Response
from fastapi import Path as PathParam
from fastapi.responses import FileResponse, JSONResponse, PlainTextResponse
from fastapi.routing import APIRoute
from pydantic import BaseModel, Field
from starlette.datastructures import Headers
from starlette.routing import Match

from navsim.run.results import (
    EPISODES_FILE,
    RUN_FILE,
    STATUS_OK,
    SUMMARY_FILE,
    VIDEOS_DIR,
    read_episodes,
    video_path,
)
from navsim.run.variants import DENSE
from navsim.service import jobs
from navsim.service.config import ServiceConfig
from navsim.service.openapi import (
    BODY_STATUSES,
    FILE_CONTENT,
    FILE_MEDIA_TYPES,
    REPORT_CONTENT,
    SUBMIT_DESCRIPTION,
    SUBMIT_REFUSAL,
    VIDEO_CONTENT,
    responses,
    security,
    with_service_limits,
)
from navsim.service.scheduler import Scheduler
from navsim.service.spec import RunRequest, SpecRejected, to_eval_spec, warm_checks
from navsim.service.videos import VideoWriter, VideoWriterCrashed
from vla_bridge.remote.validate import (
    MAX_PATH_CHARS,
    NO_CONTROL_PATTERN,
    RequestError,
    parse_json,
    path_text_problem,
)

MAX_PAGE = 500
#: the reports of unfinished runs, one folder per run, kept apart from the run folders
REPORTS_DIR = ".reports"
#: the largest `offset` of a listing (SQLite's OFFSET is a 64-bit integer; no run holds this many rows)
MAX_OFFSET = 10**9
RunId = Annotated[str, PathParam(pattern=jobs.RUN_ID_PATTERN, description="the id `POST /runs` answered")]
FileName = Annotated[
    str,
    PathParam(
        pattern=NO_CONTROL_PATTERN,
        max_length=MAX_PATH_CHARS,
        description="a name `GET /runs/{run_id}/files` lists: a path inside the run folder, without control "
        f"characters; one of a kind the service does not serve ({', '.join(FILE_MEDIA_TYPES)}), outside "
        "the folder or with a component over 255 bytes names no file (404)",
    ),
]
EpisodeId = Annotated[
    str,
    PathParam(
        pattern=NO_CONTROL_PATTERN,
        max_length=MAX_PATH_CHARS,
        description="an episode id of the run; one with a component over 255 bytes names none (404)",
    ),
]
#: the longest variant name a video request may carry (a request's variants are checked as long)
MAX_VARIANT_CHARS = 512


class RunStatus(BaseModel):
    id: str
    state: str
    navigator: str
    variants: list[str]
    created_s: float
    started_s: float | None
    finished_s: float | None
    planned: int | None
    recorded: int
    done: int = Field(description="episodes of the run finished, by this attempt or before a restart")
    total: int = Field(description="episodes of the run, once its job has started (planned)")
    errors: int
    running_success_rate: float | None
    eta_s: float | None
    error: str | None
    note: str | None = Field(default=None, description="what the run does other than asked (a clamp)")


class EpisodePage(BaseModel):
    offset: int
    limit: int
    total: int
    episodes: list[dict]


def _json_safe(value):
    """Run files keep NaN for undefined metrics (e.g. SR of zero episodes); JSON answers carry null."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_json_safe(v) for v in value]
    return value


def _servable(run_dir: Path, name: str) -> Path | None:
    """The file `name` names inside the (resolved) run folder if the service may serve it: a regular
    file of a served kind whose real path, symlinks followed, stays inside the folder. The listing and
    the download route both ask this, so the listing shows exactly what can be downloaded."""
    try:
        path = (run_dir / name).resolve()
        if run_dir not in path.parents or path.suffix not in FILE_MEDIA_TYPES or not path.is_file():
            return None
    except (OSError, RuntimeError):  # a name too long for the file system, a symlink loop
        return None
    return path


def _not_started(job: jobs.Job) -> str:
    if job.state == jobs.FAILED:
        return f"run {job.id} failed: {job.error}"
    if job.state == jobs.CANCELLED:
        return f"run {job.id} was cancelled before it started"
    return f"run {job.id} has not started yet"


def _current_report(job: jobs.Job, run_dir: Path, kept: Path) -> Path:
    """The folder with the run's report as of its latest episode: the run folder once the job wrote its
    own (done), else `kept`, outside the run folder (so it never writes beside the job's final report),
    regenerated only when the episodes or the state changed since it was last written."""
    from navsim.report.tables import REPORT_MD, write_report

    if job.state == jobs.DONE and (run_dir / REPORT_MD).is_file():
        shutil.rmtree(kept, ignore_errors=True)  # a report of the running job, no longer needed
        return run_dir
    episodes = run_dir / EPISODES_FILE
    written = episodes.stat() if episodes.exists() else None
    stamp = f"{job.state} {written.st_size} {written.st_mtime_ns}" if written else job.state
    stamp_file = kept / "stamp"
    if not (stamp_file.is_file() and stamp_file.read_text() == stamp):
        write_report([run_dir], out=kept)
        stamp_file.write_text(stamp)
    return kept


def _clamp_note(job: jobs.Job) -> str | None:
    """Said when the split has fewer episodes than the request's `episodes` (the run takes them all)."""
    asked, variants = job.spec.get("episodes"), len(job.spec.get("variants", [DENSE]))
    if asked is None or job.planned is None or job.planned >= asked * variants:
        return None
    return f"episodes: {asked} asked, the split has {job.planned // variants}: running all of them"


def _finished(run_dir: Path, variant: str, episode_id: str) -> bool:
    records = read_episodes(run_dir / EPISODES_FILE).records
    return any(
        r["variant"] == variant and str(r["episode_id"]) == episode_id and r["status"] == STATUS_OK
        for r in records
    )


def _status(job: jobs.Job, run_dir: Path) -> RunStatus:
    recorded = len(read_episodes(run_dir / EPISODES_FILE).records) if run_dir.exists() else 0
    started = job.planned is not None
    return RunStatus(
        id=job.id,
        state=job.state,
        navigator=job.spec["navigator"],
        variants=job.spec.get("variants", [DENSE]),
        created_s=job.created_s,
        started_s=job.started_s,
        finished_s=job.finished_s,
        planned=job.planned,
        recorded=recorded,
        done=recorded if started else job.done,
        total=job.planned if started else job.total,
        errors=job.errors,
        running_success_rate=job.running_success_rate,
        eta_s=job.eta_s,
        error=job.error,
        note=_clamp_note(job),
    )


def token_matches(authorization: str | None, token: str) -> bool:
    """Whether an Authorization header carries the bearer `token`, compared as bytes in constant time
    (header text is Latin-1, so any byte a client sends compares, never raises)."""
    scheme, _, credentials = (authorization or "").partition(" ")
    if scheme.lower() != "bearer":
        return False
    return hmac.compare_digest(credentials.strip().encode("latin-1"), token.encode("utf-8"))


def _answer(status: int, detail, headers: dict | None = None) -> JSONResponse:
    return JSONResponse({"detail": detail}, status, headers=headers)


class RequestGate:
    """What every request passes before a route (an ASGI middleware): the bearer token first, on every
    path but `public`, so that an unauthenticated client learns nothing about its body; then a body of
    POST, PUT or PATCH, read whole however it is sent (Content-Length or chunked) up to `max_body_bytes`,
    through the navigator servers' request checks (parse_json), and handed on to the route."""

    def __init__(self, app, config: ServiceConfig, public: frozenset[str]):
        self.app, self.config, self.public = app, config, public

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        headers = Headers(scope=scope)
        token = self.config.token
        if (
            token
            and scope["path"] not in self.public
            and not token_matches(headers.get("authorization"), token)
        ):
            refused = _answer(401, "missing or wrong bearer token", {"WWW-Authenticate": "Bearer"})
            return await refused(scope, receive, send)
        if scope["method"] not in ("POST", "PUT", "PATCH"):
            return await self.app(scope, receive, send)
        body = await self._body(headers.get("content-length"), receive)
        if body is None:
            return None  # the client left mid-body: no one to answer
        if isinstance(body, JSONResponse):
            return await body(scope, receive, send)
        if body:
            try:
                parse_json(body)
            except RequestError as exc:
                detail = [{"loc": ["body"], "msg": exc.detail, "type": "value_error"}]
                return await _answer(exc.status, detail)(scope, receive, send)
        return await self.app(scope, _replay(body, receive), send)

    async def _body(self, declared: str | None, receive) -> bytes | JSONResponse | None:
        """The whole body; a 413 answer when it is (or is declared) over the limit; None on a disconnect."""
        limit = self.config.max_body_bytes
        too_large = _answer(413, f"request body over {limit} bytes")
        if declared is not None and (not declared.isdigit() or int(declared) > limit):
            return too_large
        body = bytearray()
        while True:
            message = await receive()
            if message["type"] == "http.disconnect":
                return None
            body += message.get("body", b"")
            if len(body) > limit:
                return too_large
            if not message.get("more_body", False):
                return bytes(body)


def _replay(body: bytes, receive):
    """A receive that gives the route the body already read, then what the client sends next (its
    disconnect)."""
    sent = False

    async def replayed():
        nonlocal sent
        if sent:
            return await receive()
        sent = True
        return {"type": "http.request", "body": body, "more_body": False}

    return replayed


def _allowed_methods(app: FastAPI, scope) -> list[str]:
    """Every method some route of the request's path answers (each route knows only its own)."""
    matching = (route for route in app.routes if isinstance(route, APIRoute))
    return sorted({m for route in matching if route.matches(scope)[0] != Match.NONE for m in route.methods})


def create_app(config: ServiceConfig, start_scheduler: bool = True) -> FastAPI:
    store = jobs.JobStore(config.runs_dir)
    scheduler = Scheduler(config, store)
    videos = VideoWriter()

    @asynccontextmanager
    async def lifespan(_app: FastAPI):
        threading.Thread(target=warm_checks, args=(config,), name="warm-checks", daemon=True).start()
        if start_scheduler:
            scheduler.start()
        yield
        if start_scheduler:
            scheduler.stop()
        videos.close()

    app = FastAPI(title="navsim evaluation service", version="1", lifespan=lifespan)
    generated = app.openapi
    app.openapi = lambda: with_service_limits(generated(), config)
    public = {"/health", app.openapi_url, app.docs_url, f"{app.docs_url}/oauth2-redirect", app.redoc_url}
    app.add_middleware(RequestGate, config=config, public=frozenset(public))

    @app.exception_handler(405)
    async def method_not_allowed(request: Request, _exc) -> JSONResponse:
        allow = ", ".join(_allowed_methods(app, request.scope))
        return _answer(405, "method not allowed", {"Allow": allow})

    report_lock = threading.Lock()
    auth = security(config)
    run_answers = responses(config, 404, 422)

    def job_or_404(run_id: str) -> jobs.Job:
        job = store.get(run_id)
        if job is None:
            raise HTTPException(404, f"no run {run_id!r}")
        return job

    @app.get("/health", responses=responses(config, public=True))
    def health() -> dict:
        return {
            "status": "ok",
            "queued": len(store.by_state(jobs.QUEUED)),
            "running": len(store.by_state(jobs.RUNNING)),
        }

    @app.post(
        "/runs",
        status_code=201,
        response_model=RunStatus,
        dependencies=auth,
        description=SUBMIT_DESCRIPTION,
        responses=responses(config, *BODY_STATUSES, words={422: SUBMIT_REFUSAL}),
    )
    def submit(request: RunRequest) -> RunStatus:
        try:
            spec = to_eval_spec(request, config, config.runs_dir / "validation")
        except SpecRejected as exc:
            detail = [{"loc": ["body", exc.field], "msg": str(exc), "type": "value_error"}]
            raise HTTPException(422, detail) from exc
        # the frame size resolved once, at submission: a resumed job renders what it started with
        job = store.create(request.model_dump() | {"frame_size_px": spec.frame_size_px})
        return _status(job, config.runs_dir / job.id)

    @app.get("/runs", response_model=list[RunStatus], dependencies=auth, responses=responses(config, 422))
    def list_runs(
        offset: int = Query(0, ge=0, le=MAX_OFFSET), limit: int = Query(100, ge=1, le=MAX_PAGE)
    ) -> list[RunStatus]:
        return [_status(j, config.runs_dir / j.id) for j in store.list(offset, limit)]

    @app.get("/runs/{run_id}", response_model=RunStatus, dependencies=auth, responses=run_answers)
    def get_run(run_id: RunId) -> RunStatus:
        return _status(job_or_404(run_id), config.runs_dir / run_id)

    @app.post(
        "/runs/{run_id}/cancel",
        response_model=RunStatus,
        dependencies=auth,
        responses=responses(
            config, 404, 409, *BODY_STATUSES, words={409: "the run has finished (done or failed)"}
        ),
        description="A queued run is cancelled at once; a running one is `cancelling` until its episodes in "
        "flight finish (nothing is half-written), then `cancelled`. Cancelling a cancelled run answers it.",
    )
    def cancel_run(run_id: RunId) -> RunStatus:
        job = job_or_404(run_id)
        if job.state in (jobs.DONE, jobs.FAILED):
            raise HTTPException(409, f"run {run_id} has finished ({job.state}): there is nothing to cancel")
        if job.state != jobs.CANCELLED:
            job = store.request_cancel(run_id)
        return _status(job, config.runs_dir / run_id)

    @app.delete(
        "/runs/{run_id}",
        status_code=204,
        response_class=Response,
        dependencies=auth,
        responses=responses(config, 404, 409, 422, words={409: "the run has not finished: cancel it first"}),
        description="Removes a finished run (done, failed or cancelled): its record, its folder and its "
        "report; afterwards every route answers 404 for it.",
    )
    def delete_run(run_id: RunId) -> Response:
        job = job_or_404(run_id)
        with report_lock:  # no report is being written into the folder about to go
            if not store.delete(run_id):
                raise HTTPException(
                    409, f"run {run_id} is {job.state}: cancel it first (POST /runs/{run_id}/cancel)"
                )
            for folder in (config.runs_dir / run_id, config.runs_dir / REPORTS_DIR / run_id):
                shutil.rmtree(folder, ignore_errors=True)
        return Response(status_code=204)

    @app.get("/runs/{run_id}/episodes", response_model=EpisodePage, dependencies=auth, responses=run_answers)
    def episodes(
        run_id: RunId,
        offset: int = Query(0, ge=0, le=MAX_OFFSET),
        limit: int = Query(50, ge=1, le=MAX_PAGE),
    ) -> EpisodePage:
        job_or_404(run_id)
        records = read_episodes(config.runs_dir / run_id / EPISODES_FILE).records
        return EpisodePage(
            offset=offset,
            limit=limit,
            total=len(records),
            episodes=_json_safe(records[offset : offset + limit]),
        )

    @app.get(
        "/runs/{run_id}/report",
        dependencies=auth,
        responses=REPORT_CONTENT | responses(config, 404, 409, 422, words={409: "the run has not started"}),
    )
    def report(run_id: RunId, format: Literal["markdown", "csv", "json"] = "markdown"):
        job = job_or_404(run_id)
        run_dir = config.runs_dir / run_id
        if not (run_dir / RUN_FILE).exists():
            raise HTTPException(409, _not_started(job))
        if format == "json":
            summary = run_dir / SUMMARY_FILE
            return JSONResponse(_json_safe(json.loads(summary.read_text())) if summary.exists() else {})
        with report_lock:
            folder = _current_report(job, run_dir, config.runs_dir / REPORTS_DIR / run_id)
            if format == "markdown":
                return PlainTextResponse((folder / "report.md").read_text(), media_type="text/markdown")
            return PlainTextResponse((folder / "report.csv").read_text(), media_type="text/csv")

    @app.get("/runs/{run_id}/files", response_model=list[str], dependencies=auth, responses=run_answers)
    def list_files(run_id: RunId) -> list[str]:
        job_or_404(run_id)
        run_dir = (config.runs_dir / run_id).resolve()
        names = (str(p.relative_to(run_dir)) for p in run_dir.rglob("*"))
        return sorted(name for name in names if _servable(run_dir, name) is not None)

    @app.get(
        "/runs/{run_id}/files/{name:path}",
        dependencies=auth,
        response_class=FileResponse,
        responses=FILE_CONTENT | run_answers,
    )
    def download(run_id: RunId, name: FileName) -> FileResponse:
        job_or_404(run_id)
        path = _servable((config.runs_dir / run_id).resolve(), name)
        if path is None:
            raise HTTPException(404, f"no file {name!r} in run {run_id}")
        return FileResponse(path, media_type=FILE_MEDIA_TYPES[path.suffix])

    @app.get(
        "/runs/{run_id}/episodes/{episode_id}/video",
        dependencies=auth,
        response_class=FileResponse,
        responses=VIDEO_CONTENT | responses(config, 404, 409, 422),
    )
    def episode_video(
        run_id: RunId,
        episode_id: EpisodeId,
        variant: str | None = Query(None, max_length=MAX_VARIANT_CHARS, pattern=NO_CONTROL_PATTERN),
    ) -> FileResponse:
        """A finished episode's MP4 (of the run's first variant unless `variant` names one), written on
        first request if the run did not write it, then served as the run's files are."""
        job = job_or_404(run_id)
        if path_text_problem(episode_id) is not None:  # what the schema cannot say: too long to be recorded
            raise HTTPException(404, f"run {run_id} has no episode {episode_id[:64]!r}...")
        run_dir = (config.runs_dir / run_id).resolve()
        if not (run_dir / RUN_FILE).exists():
            raise HTTPException(409, _not_started(job))
        variant = variant or job.spec.get("variants", [DENSE])[0]
        if not _finished(run_dir, variant, episode_id):
            raise HTTPException(404, f"run {run_id} has no finished episode {episode_id!r} of {variant!r}")
        path = video_path(run_dir / VIDEOS_DIR, variant, episode_id)
        try:
            videos.ensure(path, run_dir, episode_id, variant)
        except VideoWriterCrashed as error:
            raise HTTPException(500, str(error)) from None
        served = _servable(run_dir, str(path.relative_to(run_dir)))
        if served is None:
            raise HTTPException(404, f"no video of episode {episode_id!r} in run {run_id}")
        return FileResponse(served, media_type="video/mp4")

    return app


def serve(config: ServiceConfig) -> None:
    import uvicorn

    from vla_bridge.remote.http_server import uvicorn_concurrency

    uvicorn.run(
        create_app(config),
        host=config.host,
        port=config.port,
        log_level="info",
        limit_concurrency=uvicorn_concurrency(config.max_connections),
    )
