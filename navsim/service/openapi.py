"""What the service's OpenAPI description says beyond the routes' own types: every status a route can
answer with the body it answers with, and the bearer scheme exactly when the service checks a token, so
that a client generated from the description (or a fuzzer reading it) expects what the server does."""

from __future__ import annotations

import contextlib
import functools

from fastapi import Depends
from fastapi.security import HTTPBearer
from pydantic import BaseModel

from navsim.run.sources import BUILTIN, DatasetSpec, load_episodes
from navsim.service.config import ServiceConfig
from navsim.service.spec import navigator_pattern
from scenes.errors import InputError
from scenes.rxr import language_counts

#: the media type each kind of run file is served as (the download route serves no other kind)
FILE_MEDIA_TYPES = {
    ".md": "text/markdown",
    ".csv": "text/csv",
    ".png": "image/png",
    ".json": "application/json",
    ".jsonl": "application/x-ndjson",
    ".rrd": "application/octet-stream",
    ".mp4": "video/mp4",
}


class ErrorMessage(BaseModel):
    """A refusal that concerns the request as a whole (no run, a conflict with its state, a limit)."""

    detail: str


class FieldError(BaseModel):
    loc: list[str | int]
    msg: str
    type: str


class FieldErrors(BaseModel):
    """A refusal naming where in the request the problem is (`loc`: body, path or query, then the field)."""

    detail: list[FieldError]


_DESCRIPTIONS = {
    400: "the body is not JSON",
    401: "missing or wrong bearer token (checked before anything else)",
    404: "no such run (or file)",
    409: "the run's state does not allow this",
    413: "the body is over the service's limit",
    422: "a field is invalid; `loc` names it",
}
_MODELS = {400: FieldErrors, 401: ErrorMessage, 404: ErrorMessage, 409: ErrorMessage, 413: ErrorMessage}
#: what uvicorn answers, as plain text, on a connection over --max-connections
_OVER_CAPACITY = {
    503: {
        "description": "more connections are open than the service allows (--max-connections)",
        "content": {"text/plain": {"schema": {"type": "string"}}},
    }
}
#: the gate reads and checks the body of every POST, whichever route it is for
BODY_STATUSES = (400, 413, 422)


def responses(
    config: ServiceConfig, *statuses: int, public: bool = False, words: dict[int, str] | None = None
) -> dict:
    """The `responses` of a route that can answer `statuses` (besides its success), with 401 where the
    service checks a token on it and 503 everywhere; `words` says what a status means on this route."""
    wanted = {*statuses, *([] if public or not config.token else [401])}
    answers: dict = {}
    for status in sorted(wanted):
        answer = {
            "model": _MODELS.get(status, FieldErrors),
            "description": (words or {}).get(status, _DESCRIPTIONS[status]),
        }
        if status == 401:
            answer["headers"] = {"WWW-Authenticate": {"schema": {"type": "string"}, "required": True}}
        answers[status] = answer
    return answers | _OVER_CAPACITY


def security(config: ServiceConfig) -> list:
    """The dependencies that declare the bearer scheme, only when a token is configured (the request gate
    checks it; this only describes it)."""
    return [Depends(HTTPBearer(auto_error=False))] if config.token else []


def _content(media_types: dict[str, dict]) -> dict:
    return {media: {"schema": schema} for media, schema in media_types.items()}


_TEXT, _BYTES = {"type": "string"}, {"type": "string", "format": "binary"}
#: the report's success answer, one media type per `format`
REPORT_CONTENT = {
    200: {
        "description": "the report: markdown, CSV, or the run's summary as JSON",
        "content": _content(
            {"text/markdown": _TEXT, "text/csv": _TEXT, "application/json": {"type": "object"}}
        ),
    }
}
#: a downloaded file's success answer, its media type given by its suffix
FILE_CONTENT = {
    200: {
        "description": "the file",
        "content": _content(
            {
                media: {} if media == "application/json" else _BYTES if "text/" not in media else _TEXT
                for media in FILE_MEDIA_TYPES.values()
            }
        ),
    }
}
#: an episode video's success answer
VIDEO_CONTENT = {200: {"description": "the episode's MP4", "content": _content({"video/mp4": _BYTES})}}


#: what a `POST /runs` body must also meet, which JSON Schema does not say across its fields: checked at
#: submission, a body that breaks one is a 422 whose `loc` names the field
SUBMIT_RULES = (
    "`episode_ids` must be episodes of the dataset's split",
    "`languages` must be languages the dataset's split holds, and not given with `episode_ids`",
    "`variants` other than dense must follow the compression toolkit's grammar (docs/compression.md) and "
    "need a navigator with a model (reference, hf:, plugins with a model)",
    "a navigator's options must be ones its kind takes",
    "`dataset` and `scenes_dir` must lie inside the service's dataset roots, `scenes_dir` only with a file",
)
SUBMIT_REFUSAL = (
    "a field is invalid, alone or with the others (the route's description lists how); `loc` names it"
)
SUBMIT_DESCRIPTION = (
    "Queues a run. Besides what the body's schema says, these rules across its fields are checked, a body "
    "breaking one refused with 422: " + "; ".join(SUBMIT_RULES) + "."
)


@functools.cache
def _builtin_languages(splits: tuple[str, ...]) -> list[str]:
    """The languages the built-in dataset's shipped splits hold, in LANGUAGES' order (read once a process;
    the train split, built on demand, is R2R-style)."""
    held: list[str | None] = []
    for split in splits:
        with contextlib.suppress(InputError):
            held += [e.language for e in load_episodes(DatasetSpec(BUILTIN, split))]
    return list(language_counts(code for code in held if code is not None))


def with_service_limits(schema: dict, config: ServiceConfig) -> dict:
    """The OpenAPI description with what this service's configuration allows in a `POST /runs` body (in
    place, idempotent): the navigators it runs, its workers per job, and, without dataset roots, only the
    built-in dataset (so no scenes_dir, its shipped splits and the languages they hold)."""
    fields = schema["components"]["schemas"]["RunRequest"]["properties"]
    fields["navigator"]["pattern"] = navigator_pattern(config)
    fields["workers"]["maximum"] = min(fields["workers"]["maximum"], config.max_workers_per_job)
    if not config.dataset_roots:
        fields["dataset"]["enum"] = [BUILTIN]
        # the built-in train split is built on demand (scenes.build_train_split), not served
        fields["split"]["enum"] = [split for split in fields["split"]["enum"] if split != "train"]
        fields["scenes_dir"] = {"type": "null", "default": None, "description": "only with a VLN-CE file"}
        languages = _builtin_languages(tuple(fields["split"]["enum"]))
        fields["languages"]["items"] = {"enum": languages, "type": "string"}
        fields["languages"]["maxItems"] = len(languages)
    return schema
