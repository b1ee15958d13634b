"""The HTTP API (FastAPI). Every route but /health needs the bearer token when one is configured; bodies
over `max_body_bytes` are refused before they are read whole, and a body goes through the navigator
servers' request checks (bounded nesting and numbers) before FastAPI parses it."""

from __future__ import annotations

import hmac
import json
import math
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Literal

from fastapi import Depends, FastAPI, HTTPException, Query, Request
from fastapi.responses import FileResponse, JSONResponse, PlainTextResponse
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from pydantic import BaseModel

from navsim.results import EPISODES_FILE, RUN_FILE, SUMMARY_FILE, read_episodes
from navsim.service import jobs
from navsim.service.config import ServiceConfig
from navsim.service.scheduler import Scheduler
from navsim.service.spec import RunRequest, SpecRejected, to_eval_spec
from navsim.variants import DENSE
from vla_bridge.remote.validate import RequestError, parse_json, path_text_problem

MAX_PAGE = 500
#: the largest `offset` of a listing (SQLite's OFFSET is a 64-bit integer; no run holds this many rows)
MAX_OFFSET = 10**9
#: what a run folder may serve: reports, plots, summary and recordings, nothing else of the host
_SERVED_SUFFIXES = (".md", ".csv", ".png", ".json", ".jsonl", ".rrd")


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
    done: int
    total: int
    errors: int
    running_success_rate: float | None
    eta_s: float | None
    error: str | None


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
        if run_dir not in path.parents or path.suffix not in _SERVED_SUFFIXES or not path.is_file():
            return None
    except (OSError, RuntimeError):  # a name too long for the file system, a symlink loop
        return None
    return path


def _status(job: jobs.Job, run_dir: Path) -> RunStatus:
    recorded = len(read_episodes(run_dir / EPISODES_FILE).records) if run_dir.exists() else 0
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
        done=job.done,
        total=job.total,
        errors=job.errors,
        running_success_rate=job.running_success_rate,
        eta_s=job.eta_s,
        error=job.error,
    )


def create_app(config: ServiceConfig, start_scheduler: bool = True) -> FastAPI:
    store = jobs.JobStore(config.runs_dir)
    scheduler = Scheduler(config, store)

    @asynccontextmanager
    async def lifespan(_app: FastAPI):
        if start_scheduler:
            scheduler.start()
        yield
        if start_scheduler:
            scheduler.stop()

    app = FastAPI(title="navsim evaluation service", version="1", lifespan=lifespan)
    bearer = HTTPBearer(auto_error=False)

    def authorised(credentials: HTTPAuthorizationCredentials | None = Depends(bearer)) -> None:
        if config.token is None:
            return
        if credentials is None or not hmac.compare_digest(credentials.credentials, config.token):
            raise HTTPException(401, "missing or wrong bearer token", headers={"WWW-Authenticate": "Bearer"})

    @app.middleware("http")
    async def limit_body(request: Request, call_next):
        declared, body = request.headers.get("content-length"), b""
        if declared is not None and (not declared.isdigit() or int(declared) > config.max_body_bytes):
            return JSONResponse({"detail": f"request body over {config.max_body_bytes} bytes"}, 413)
        if declared is None and request.method in ("POST", "PUT", "PATCH"):
            body = b""
            async for chunk in request.stream():
                body += chunk
                if len(body) > config.max_body_bytes:
                    return JSONResponse({"detail": f"request body over {config.max_body_bytes} bytes"}, 413)

            async def replay():
                return {"type": "http.request", "body": body, "more_body": False}

            request._receive = replay
        else:
            body = await request.body() if request.method in ("POST", "PUT", "PATCH") else b""
        if body:
            try:
                parse_json(body)
            except RequestError as exc:
                detail = [{"loc": ["body"], "msg": exc.detail, "type": "value_error"}]
                return JSONResponse({"detail": detail}, exc.status)
        return await call_next(request)

    def job_or_404(run_id: str) -> jobs.Job:
        job = store.get(run_id) if run_id.isalnum() else None
        if job is None:
            raise HTTPException(404, f"no run {run_id!r}")
        return job

    @app.get("/health")
    def health() -> dict:
        return {
            "status": "ok",
            "queued": len(store.by_state(jobs.QUEUED)),
            "running": len(store.by_state(jobs.RUNNING)),
        }

    @app.post("/runs", status_code=201, response_model=RunStatus, dependencies=[Depends(authorised)])
    def submit(request: RunRequest) -> RunStatus:
        try:
            spec = to_eval_spec(request, config, config.runs_dir / "validation")
        except SpecRejected as exc:
            detail = [{"loc": ["body", exc.field], "msg": str(exc), "type": "value_error"}]
            raise HTTPException(422, detail) from exc
        # the frame size resolved once, at submission: a resumed job renders what it started with
        job = store.create(request.model_dump() | {"frame_size_px": spec.frame_size_px})
        return _status(job, config.runs_dir / job.id)

    @app.get("/runs", response_model=list[RunStatus], dependencies=[Depends(authorised)])
    def list_runs(
        offset: int = Query(0, ge=0, le=MAX_OFFSET), limit: int = Query(100, ge=1, le=MAX_PAGE)
    ) -> list[RunStatus]:
        return [_status(j, config.runs_dir / j.id) for j in store.list(offset, limit)]

    @app.get("/runs/{run_id}", response_model=RunStatus, dependencies=[Depends(authorised)])
    def get_run(run_id: str) -> RunStatus:
        return _status(job_or_404(run_id), config.runs_dir / run_id)

    @app.delete("/runs/{run_id}", response_model=RunStatus, dependencies=[Depends(authorised)])
    def cancel_run(run_id: str) -> RunStatus:
        job = job_or_404(run_id)
        if job.state not in jobs.FINAL_STATES:
            job = store.request_cancel(run_id)
        return _status(job, config.runs_dir / run_id)

    @app.get("/runs/{run_id}/episodes", response_model=EpisodePage, dependencies=[Depends(authorised)])
    def episodes(
        run_id: str, offset: int = Query(0, ge=0, le=MAX_OFFSET), limit: int = Query(50, ge=1, le=MAX_PAGE)
    ) -> EpisodePage:
        job_or_404(run_id)
        records = read_episodes(config.runs_dir / run_id / EPISODES_FILE).records
        return EpisodePage(
            offset=offset,
            limit=limit,
            total=len(records),
            episodes=_json_safe(records[offset : offset + limit]),
        )

    @app.get("/runs/{run_id}/report", dependencies=[Depends(authorised)])
    def report(run_id: str, format: Literal["markdown", "csv", "json"] = "markdown"):
        from navsim.report import write_report

        job_or_404(run_id)
        run_dir = config.runs_dir / run_id
        if not (run_dir / RUN_FILE).exists():
            raise HTTPException(409, f"run {run_id} has not started yet")
        files = write_report([run_dir])
        if format == "markdown":
            return PlainTextResponse(files.markdown.read_text(), media_type="text/markdown")
        if format == "csv":
            return PlainTextResponse(files.csv.read_text(), media_type="text/csv")
        summary = run_dir / SUMMARY_FILE
        return JSONResponse(_json_safe(json.loads(summary.read_text())) if summary.exists() else {})

    @app.get("/runs/{run_id}/files", response_model=list[str], dependencies=[Depends(authorised)])
    def list_files(run_id: str) -> list[str]:
        job_or_404(run_id)
        run_dir = (config.runs_dir / run_id).resolve()
        names = (str(p.relative_to(run_dir)) for p in run_dir.rglob("*"))
        return sorted(name for name in names if _servable(run_dir, name) is not None)

    @app.get("/runs/{run_id}/files/{name:path}", dependencies=[Depends(authorised)])
    def download(run_id: str, name: str) -> FileResponse:
        job_or_404(run_id)
        problem = path_text_problem(name)
        if problem is not None:
            raise HTTPException(422, [{"loc": ["path", "name"], "msg": problem, "type": "value_error"}])
        path = _servable((config.runs_dir / run_id).resolve(), name)
        if path is None:
            raise HTTPException(404, f"no file {name!r} in run {run_id}")
        return FileResponse(path)

    return app


def serve(config: ServiceConfig) -> None:
    import uvicorn

    uvicorn.run(create_app(config), host=config.host, port=config.port, log_level="info")
