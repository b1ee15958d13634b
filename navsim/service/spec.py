"""The body of `POST /runs`: the options of `navsim eval`, checked against what the service allows, and
turned into an `EvalSpec` by the command line's path (navsim.run.spec.eval_spec)."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, StrictFloat, StrictInt, field_validator

from navsim.engine.embodiment import EMBODIMENTS, WALKING
from navsim.engine.latency import CONTINUE, FORMS, OFF, WHILE_THINKING
from navsim.run.sources import BUILTIN
from navsim.run.spec import AUTO_FRAME_SIZE, FRAME_SIZE_RANGE_PX, HFOV_RANGE_DEG, EvalSpec, eval_spec
from navsim.run.variants import DENSE
from navsim.service.config import ServiceConfig, inside
from scenes.errors import InputError
from scenes.rxr import LANGUAGES, select_languages
from vla_bridge.compress import SpecError, parse_variant
from vla_bridge.errors import NavigatorSpecError
from vla_bridge.remote.validate import NAME_PATTERN, path_text_problem
from vla_bridge.specs import PLUGIN_KINDS, SPEC_FORMS, hf_path, spec_kind

MAX_EPISODE_IDS = 10_000


#: the number a simple kind may take (`forward:50`, `random:7`): decimal digits, few enough for any int
_KIND_ARGUMENT = "(:[0-9]{1,9})?"
#: the options a model kind may take (`reference?max_new_tokens=8`), checked by name at submission
_OPTIONS = r"(\?.+)?"
#: the characters a JSON Schema (ECMA 262) and a Python pattern both read as syntax
_SYNTAX = re.compile(r"[\\^$.*+?()\[\]{}|]")


def _literal(text: str) -> str:
    return _SYNTAX.sub(lambda m: "\\" + m.group(), text)


def navigator_pattern(config: ServiceConfig) -> str:
    """The navigator specs this service runs, one pattern for the OpenAPI description and for the check
    at submission: its simple kinds (`forward` and `random` with an optional number, `reference` with
    options), `hf:` folders in its model roots (options included), and its remote and plugin navigators
    exactly as listed."""
    forms = [form.partition("[") for form in SPEC_FORMS if form.split("[")[0] in config.navigators]
    optional = {"": "", ":": _KIND_ARGUMENT, "?": _OPTIONS}
    alternatives = [kind + optional[rest[:1]] for kind, _, rest in forms]
    alternatives += [f"hf:{_literal(str(root))}/.+" for root in config.model_roots]
    alternatives += [_literal(spec) for spec in (*config.remote_navigators, *config.plugin_navigators)]
    return f"^({'|'.join(alternatives)})$"


#: a variant or an episode id: it names files, so it is not blank and holds no control character
Name = Annotated[str, Field(pattern=NAME_PATTERN)]
#: lists whose items a run refuses to see twice (navsim.run.spec.EvalSpec)
UNIQUE = {"uniqueItems": True}
FrameSize = Annotated[StrictInt, Field(ge=FRAME_SIZE_RANGE_PX[0], le=FRAME_SIZE_RANGE_PX[1])]


#: a body the built-in dataset runs, whatever the service's roots: the OpenAPI description's example
RUN_EXAMPLE = {"navigator": "oracle", "split": "rxr_val_unseen", "languages": ["en-US"], "episodes": 2}


class RunRequest(BaseModel):
    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [RUN_EXAMPLE]})

    navigator: str = Field(min_length=1, max_length=512, examples=["oracle"])
    variants: list[Name] = Field(default=[DENSE], min_length=1, max_length=32, json_schema_extra=UNIQUE)
    dataset: str = Field(default=BUILTIN, max_length=1024, description="'builtin' or a VLN-CE file")
    split: Literal["train", "val_seen", "val_unseen", "rxr_val_unseen"] = "val_unseen"
    scenes_dir: str | None = Field(default=None, max_length=1024)
    episodes: StrictInt | None = Field(default=None, ge=1, le=100_000)
    episode_ids: list[Name] = Field(default=[], max_length=MAX_EPISODE_IDS, json_schema_extra=UNIQUE)
    languages: list[Literal[LANGUAGES]] = Field(
        default=[],
        max_length=len(LANGUAGES),
        description="only with a dataset holding them; not with episode_ids",
        json_schema_extra=UNIQUE,
    )
    workers: StrictInt = Field(default=1, ge=1, le=256)
    rerun: Literal["off", "save"] = "save"
    seed: StrictInt = Field(default=0, ge=0, le=2**31 - 1)
    frame_size_px: FrameSize | Literal["auto"] = Field(
        default=AUTO_FRAME_SIZE, description="square head-camera frames (px); auto: the navigator's own size"
    )
    hfov_deg: StrictFloat = Field(default=EvalSpec.hfov_deg, ge=HFOV_RANGE_DEG[0], le=HFOV_RANGE_DEG[1])
    max_steps: StrictInt | None = Field(
        default=None, ge=1, le=1_000_000, description="default: the dataset's"
    )
    success_distance_m: StrictFloat | None = Field(
        default=None, gt=0, le=100, description="default: each goal's radius; RxR's 3 m for an RxR dataset"
    )
    latency: StrictInt | StrictFloat | Annotated[str, Field(max_length=32)] = Field(
        default=OFF, examples=["250", "2x"], description=f"simulated thinking time per query: {FORMS}"
    )
    while_thinking: Literal[WHILE_THINKING] = CONTINUE
    embodiment: Literal[EMBODIMENTS] = Field(
        default=WALKING, description="walking: the learned controller; kinematic: each action exactly"
    )

    @field_validator("navigator", "dataset", "scenes_dir", "variants", "episode_ids")
    @classmethod
    def _fit_to_name_files(cls, value):
        """These texts reach the file system (paths, recording and variant file names): no NUL bytes."""
        for text in [value] if isinstance(value, str) else value or []:
            problem = path_text_problem(text)
            if problem is not None:
                raise ValueError(problem)
        return value


class SpecRejected(ValueError):
    """A field names something the service does not allow; `field` is the field's name."""

    def __init__(self, field: str, message: str):
        super().__init__(message)
        self.field = field


def _check_navigator(spec: str, variants: list[str], config: ServiceConfig) -> None:
    if re.fullmatch(navigator_pattern(config), spec) is None:
        allowed = [form for form in SPEC_FORMS if form.split("[")[0] in config.navigators]
        raise SpecRejected(
            "navigator",
            f"{spec!r}: this service runs {', '.join(allowed)}, hf:PATH in its model roots and the remote "
            "and plugin navigators it lists",
        )
    kind = spec_kind(spec)
    if kind in ("http", "https", "navila-tcp"):
        if spec not in config.remote_navigators:
            raise SpecRejected("navigator", f"remote navigator {spec!r} is not in the service's allowed list")
    elif kind in PLUGIN_KINDS:
        if spec not in config.plugin_navigators:
            raise SpecRejected("navigator", f"plugin navigator {spec!r} is not in the service's allowed list")
    elif kind == "hf":
        # the path the navigator will load: `~` expanded and options cut, as make_navigator reads it
        path = hf_path(spec)
        if path is None or inside(str(path), config.model_roots) is None:
            raise SpecRejected("navigator", f"{spec!r}: hf: checkpoints must lie inside the model roots")
        _check_builds(spec, variants)
    elif kind not in config.navigators:
        raise SpecRejected(
            "navigator", f"{spec!r}: allowed navigators are {', '.join(config.navigators)}, hf:PATH, URLs"
        )
    else:
        _check_builds(spec, variants)


def _check_builds(spec: str, variants: list[str]) -> None:
    """The run's own navigator check (navsim.run.preflight): the allowed kinds need no file or network, so
    they are built at submission (a checkpoint checked without loading its weights), and a bad argument,
    option or variant is refused."""
    from navsim.run.preflight import check_navigator

    try:
        check_navigator(spec, tuple(variants))
    except NavigatorSpecError as exc:
        raise SpecRejected("navigator", str(exc)) from exc
    except InputError as exc:  # a compressed variant of a navigator without a model
        raise SpecRejected("variants", str(exc)) from exc
    except ValueError as exc:  # a constructor's own check, which does not name the spec
        raise SpecRejected("navigator", f"{spec!r}: {exc}") from exc


def _check_episodes(spec: EvalSpec) -> None:
    """The dataset loads with episodes to run (the run's own check, navsim.run.preflight) and every requested
    episode is in it, else the job would fail after it started."""
    from navsim.run.preflight import chosen_episodes

    try:
        episodes = chosen_episodes(spec.dataset, None, ())
    except InputError as exc:  # names the file, the record and the field
        raise SpecRejected("dataset", str(exc)) from exc
    except (OSError, ValueError) as exc:
        raise SpecRejected("dataset", f"{spec.dataset}: cannot be read ({exc})") from exc
    try:
        select_languages(episodes, spec.languages, str(spec.dataset))
    except InputError as exc:
        raise SpecRejected("languages", str(exc)) from exc
    known = {e.episode_id for e in episodes}
    for i, episode_id in enumerate(spec.episode_ids):
        if episode_id not in known:
            raise SpecRejected(f"episode_ids[{i}]", f"no episode {episode_id!r} in {spec.dataset}")


def _field_of(message: str) -> str:
    """The request field an EvalSpec error starts with (``episode_ids repeat: ...``), else the body."""
    first = message.replace(":", " ").split(maxsplit=1)
    return first[0] if first and first[0] in RunRequest.model_fields else "body"


def to_eval_spec(request: RunRequest, config: ServiceConfig, out: Path) -> EvalSpec:
    """Validate against the service's configuration; raises SpecRejected naming the field."""
    for i, variant in enumerate(request.variants):
        try:
            parse_variant(variant)
        except SpecError as exc:
            raise SpecRejected(f"variants[{i}]", str(exc)) from exc
    _check_navigator(request.navigator, request.variants, config)
    dataset, scenes_dir = request.dataset, request.scenes_dir
    if dataset != BUILTIN:
        resolved = inside(dataset, config.dataset_roots)
        if resolved is None or not resolved.is_file():
            raise SpecRejected("dataset", f"{dataset!r} is not an episode file inside the dataset roots")
        dataset = str(resolved)
        if scenes_dir is not None:
            scenes = inside(scenes_dir, config.dataset_roots)
            if scenes is None or not scenes.is_dir():
                raise SpecRejected("scenes_dir", f"{scenes_dir!r} is not a folder inside the dataset roots")
            scenes_dir = str(scenes)
    elif scenes_dir is not None:
        raise SpecRejected("scenes_dir", "scenes_dir applies only to a VLN-CE episode file")
    if request.workers > config.max_workers_per_job:
        raise SpecRejected("workers", f"at most {config.max_workers_per_job} workers per job")
    try:
        spec = eval_spec(
            navigator=request.navigator,
            variants=request.variants,
            dataset=dataset,
            split=request.split,
            scenes_dir=scenes_dir,
            episodes=request.episodes,
            episode_ids=request.episode_ids,
            languages=request.languages,
            workers=request.workers,
            rerun=request.rerun,
            seed=request.seed,
            frame_size_px=request.frame_size_px,
            hfov_deg=request.hfov_deg,
            max_steps=request.max_steps,
            success_distance_m=request.success_distance_m,
            latency=request.latency,
            while_thinking=request.while_thinking,
            embodiment=request.embodiment,
            out=str(out),
        )
    except NavigatorSpecError as exc:  # the navigator's stated frame size cannot be read
        raise SpecRejected("navigator", str(exc)) from exc
    except ValueError as exc:
        raise SpecRejected(_field_of(str(exc)), str(exc)) from exc
    _check_episodes(spec)
    return spec


def warm_checks(config: ServiceConfig) -> None:
    """Imports what checking a model navigator takes (PyTorch and transformers: seconds on a small CPU),
    so that the first submission naming one is answered as quickly as later ones. Run in a thread at the
    service's start; a service that allows no model navigator needs none of it."""
    if "reference" in config.navigators or config.model_roots:
        import vla_bridge.hf  # noqa: F401
