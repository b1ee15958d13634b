"""What a batch run is: `EvalSpec`, validated when made, and `eval_spec`, the one way a request (flags,
an HTTP body, the main job) becomes one. `identity()` is what makes two runs the same experiment."""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field

from locomotion.config import FRAME_SIZE_PX, HEAD_CAM_HFOV_DEG
from navsim.engine.embodiment import WALKING, check_embodiment
from navsim.engine.episode import LoopConfig, loop_config
from navsim.engine.latency import CONTINUE, NO_LATENCY, OFF, parse_latency
from navsim.engine.rerun_mode import RerunMode
from navsim.run import navigator_server as served
from navsim.run.sources import BUILTIN, DatasetSpec, load_episodes
from navsim.run.variants import DENSE, is_dense
from scenes.errors import InputError
from scenes.rxr import is_rxr, parse_languages

BACKENDS = ("local", "ray")



#: frame sizes and horizontal fields of view a run may ask for
FRAME_SIZE_RANGE_PX = (16, 1024)
#: frame_size_px's default: the size the navigator states (vla_bridge.specs.preferred_frame_size_px), else
#: FRAME_SIZE_PX; a spec holds the resolved number, so run.json records it
AUTO_FRAME_SIZE = "auto"
HFOV_RANGE_DEG = (10.0, 170.0)
#: EvalSpec fields that say where and how fast a run goes, and what it writes beside its results
_NOT_IDENTITY = (
    "workers",
    "backend",
    "ray_address",
    "rerun",
    "out",
    "navigator_server",
    "gpus",
    "retry_errors",
    "video",
    "fidelity",
)


def resolve_frame_size_px(frame_size_px: int | str, navigator: str) -> int:
    """`frame_size_px` as a number: `AUTO_FRAME_SIZE` is the navigator's stated size, else FRAME_SIZE_PX."""
    if frame_size_px != AUTO_FRAME_SIZE:
        return frame_size_px
    from vla_bridge.specs import preferred_frame_size_px

    preferred = preferred_frame_size_px(navigator)
    lo, hi = FRAME_SIZE_RANGE_PX
    if preferred is not None and not lo <= preferred <= hi:
        raise ValueError(
            f"frame_size_px: {navigator!r} states {preferred} px frames, outside [{lo}, {hi}]; "
            "give frame_size_px a number"
        )
    return FRAME_SIZE_PX if preferred is None else preferred


def check_camera(frame_size_px: int, hfov_deg: float) -> None:
    """ValueError naming the field when the head camera's frame size or field of view is out of range."""
    lo, hi = FRAME_SIZE_RANGE_PX
    if not isinstance(frame_size_px, int) or not lo <= frame_size_px <= hi:
        raise ValueError(f"frame_size_px must be an integer in [{lo}, {hi}], got {frame_size_px!r}")
    lo_deg, hi_deg = HFOV_RANGE_DEG
    if not lo_deg <= hfov_deg <= hi_deg:
        raise ValueError(f"hfov_deg must be in [{lo_deg:g}, {hi_deg:g}] degrees, got {hfov_deg!r}")


@dataclass(frozen=True)
class EvalSpec:
    """Everything a batch run needs. `identity()` is what makes two runs the same experiment."""

    navigator: str = "oracle"
    variants: tuple[str, ...] = (DENSE,)
    dataset: DatasetSpec = field(default_factory=DatasetSpec)
    episodes: int | None = None  # the first N episodes of the split (in the dataset's order)
    episode_ids: tuple[str, ...] = ()  # or exactly these
    languages: tuple[str, ...] = ()  # only the episodes in these languages (RxR's codes; none: all)
    workers: int = 1
    backend: str = "local"
    ray_address: str | None = None
    rerun: str = "save"
    seed: int = 0
    out: str = "runs/latest"
    loop: LoopConfig = field(default_factory=LoopConfig)
    frame_size_px: int | str = AUTO_FRAME_SIZE  # resolved to a number when the spec is made
    hfov_deg: float = HEAD_CAM_HFOV_DEG
    navigator_server: str = served.OFF  # or auto | cpu | cuda: one navigator process per variant
    gpus: tuple[int, ...] = ()  # the GPUs (PyTorch's numbers) the servers are placed on; none: all
    retry_errors: bool = False  # on resume, run the episodes recorded as errors again
    video: bool = False  # write each episode's MP4 as it finishes (navsim.report.video)
    fidelity: bool = True  # with dense and other variants: the fidelity stage after the episodes

    def __post_init__(self):
        if self.backend not in BACKENDS:
            raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got {self.backend!r}")
        if self.workers < 1:
            raise ValueError(f"workers must be >= 1, got {self.workers}")
        if not self.variants:
            raise ValueError("at least one variant is needed (e.g. dense)")
        if len(set(self.variants)) != len(self.variants):
            raise ValueError(f"variants repeat: {', '.join(self.variants)}")
        repeated = [i for i, n in Counter(self.episode_ids).items() if n > 1]
        if repeated:
            raise ValueError(f"episode_ids repeat: {', '.join(repeated)}")
        object.__setattr__(self, "frame_size_px", resolve_frame_size_px(self.frame_size_px, self.navigator))
        check_camera(self.frame_size_px, self.hfov_deg)
        if self.episodes is not None and self.episodes < 1:
            raise ValueError(f"episodes must be >= 1, got {self.episodes}")
        if self.episodes is not None and self.episode_ids:
            raise ValueError("episodes (the first N) and episode_ids (exactly these) exclude each other")
        if self.languages and self.episode_ids:
            raise ValueError("languages and episode_ids (exactly these) exclude each other")
        parse_languages(self.languages)
        if self.dataset.name == BUILTIN and self.dataset.scenes_dir is not None:
            raise ValueError(
                f"a scenes folder ({self.dataset.scenes_dir}) is for a VLN-CE file's mesh scenes: the "
                "built-in dataset builds its own apartments"
            )
        if self.ray_address is not None and self.backend != "ray":
            raise ValueError(f"a Ray address ({self.ray_address}) needs backend ray, not {self.backend!r}")
        RerunMode.parse(self.rerun)
        served.check_server_mode(self.navigator_server, self.navigator, self.backend)
        check_gpus(self.gpus, self.navigator_server)
        for variant in self.variants:
            is_dense(variant)  # a bad variant spec fails here, naming its bad part, before any episode runs

    def identity(self) -> dict:
        """The configuration stored in run.json and compared on resume: where and how fast it runs
        (workers, backend, rerun sink, output folder) does not change the results, so it is left out. The
        field of view, the languages, the success distance, the latency and the embodiment are stored only
        where they are not the default, so folders written before they existed still resume."""
        body = asdict(self)
        for key in _NOT_IDENTITY:
            body.pop(key)
        if body["hfov_deg"] == HEAD_CAM_HFOV_DEG:
            del body["hfov_deg"]
        if not body["languages"]:
            del body["languages"]
        if body["loop"]["success_distance_m"] is None:
            del body["loop"]["success_distance_m"]
        if self.loop.latency == NO_LATENCY:
            del body["loop"]["latency"]
        if self.loop.embodiment == WALKING:
            del body["loop"]["embodiment"]
        body["dataset"] = self.dataset.identity()
        return body


def check_gpus(gpus: tuple[int, ...], navigator_server: str) -> None:
    """ValueError for GPU numbers that cannot be: negative, repeated, or without servers to place."""
    if not gpus:
        return
    listed = ",".join(map(str, gpus))
    if any(not isinstance(g, int) or isinstance(g, bool) or g < 0 for g in gpus):
        raise ValueError(f"gpus {listed}: GPU numbers are integers >= 0 (PyTorch's, e.g. 0,1)")
    if len(set(gpus)) != len(gpus):
        raise ValueError(f"gpus {listed}: a GPU is named twice")
    if navigator_server not in ("auto", "cuda"):
        raise ValueError(
            f"gpus {listed} places navigator servers: it needs navigator_server cuda or auto, "
            f"not {navigator_server!r}"
        )


def parse_gpus(gpus: str | Sequence[int] | None) -> tuple[int, ...]:
    """`gpus` as a tuple: a comma-separated string (``0,1``) or a sequence of integers."""
    if not isinstance(gpus, str):
        return tuple(gpus or ())
    parts = [p.strip() for p in gpus.split(",") if p.strip()]
    bad = [p for p in parts if not p.isdigit()]
    if bad:
        raise ValueError(f"gpus {gpus!r}: {bad[0]!r} is not a GPU number (expected e.g. 0,1)")
    return tuple(int(p) for p in parts)


def variant_list(variants: str | Sequence[str]) -> tuple[str, ...]:
    """Variants as a comma-separated string (`dense,wanda-2:4`) or a sequence, as a tuple."""
    if isinstance(variants, str):
        return tuple(v.strip() for v in variants.split(",") if v.strip())
    return tuple(variants)


def eval_spec(
    *,
    navigator: str,
    variants: str | Sequence[str] = DENSE,
    dataset: str = BUILTIN,
    split: str = "val_unseen",
    scenes_dir: str | None = None,
    convention: str | None = None,
    up_axis: str | None = None,
    episode_ids: str | Sequence[str] | None = (),
    languages: str | Sequence[str] | None = (),
    max_steps: int | None = None,
    success_distance_m: float | None = None,
    gpus: str | Sequence[int] | None = (),
    latency: str = OFF,
    while_thinking: str = CONTINUE,
    embodiment: str = WALKING,
    **run,
) -> EvalSpec:
    """The one way a request (the command line's flags, an HTTP body, the main job) becomes an EvalSpec:
    variants, episode ids, languages and GPUs as a comma-separated string or a sequence, the dataset and the
    loop built here (max_steps and success_distance_m left out: the dataset's own, RxR-Habitat's for an
    RxR dataset; latency and while_thinking in parse_latency's words; embodiment walking or kinematic);
    `run` takes EvalSpec's other fields (episodes, workers, backend, ray_address, rerun, seed, out,
    frame_size_px, hfov_deg)."""
    variants = variant_list(variants)
    if isinstance(episode_ids, str):
        episode_ids = episode_ids.split(",") if episode_ids else ()
    if any(not str(e).strip() for e in episode_ids or ()):
        raise ValueError(
            f"episode ids: an empty id in {','.join(map(str, episode_ids))!r} (expected e.g. 1,2,3)"
        )
    thinking = parse_latency(latency, while_thinking)  # refused before the dataset is read
    check_embodiment(embodiment)
    source = DatasetSpec(dataset, split, scenes_dir, convention, up_axis)
    rxr = (max_steps is None or success_distance_m is None) and _is_rxr(source)
    return EvalSpec(
        navigator=navigator.strip(),
        variants=variants,
        dataset=source,
        episode_ids=tuple(episode_ids or ()),
        languages=parse_languages(languages),
        loop=loop_config(rxr, max_steps, success_distance_m, thinking, embodiment),
        gpus=parse_gpus(gpus),
        **run,
    )


def _is_rxr(source: DatasetSpec) -> bool:
    """The dataset is RxR's (its limits are the run's defaults); one that cannot be read is refused, naming
    why, at the run's start check."""
    try:
        return is_rxr(load_episodes(source))
    except InputError:
        return False
