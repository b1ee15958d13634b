"""Batch evaluation: one function, `run_eval(spec)`, used by the command line and by an HTTP service.

Episodes run in spawned worker processes (each with its own MuJoCo model and renderer), or as Ray tasks
running the same episode function. Only the parent writes the run folder, one fsynced line per finished
episode, so a killed batch resumes where it stopped. Workers write their own rerun files.
"""

from __future__ import annotations

import concurrent.futures as cf
import gc
import importlib
import importlib.util
import itertools
import logging
import multiprocessing
import os
import random
import signal
import sys
import threading
import time
import traceback
import zlib
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from contextlib import closing, contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from locomotion.config import FRAME_SIZE_PX, HEAD_CAM_HFOV_DEG
from locomotion.gl import configure_gl, gl_env, renders_in_process
from navsim.engine import metrics
from navsim.engine.episode import LoopConfig, loop_config
from navsim.engine.rerun_mode import RerunMode
from navsim.engine.trace import EpisodeResult
from navsim.run import navigator_server as served
from navsim.run.preflight import check_start
from navsim.run.results import (
    INFRASTRUCTURE,
    STATUS_ERROR,
    STATUS_OK,
    RunStore,
    episode_key,
    file_stem,
    run_lock,
    split_by_status,
    video_path,
)
from navsim.run.sources import BUILTIN, DatasetSpec, load_episodes
from navsim.run.variants import DENSE, VARIANTS_DIR, is_dense, load_navigator, prepare_variants, variant_path
from navsim.support import lifetime, third_party
from scenes.episode import Episode
from scenes.errors import InputError
from scenes.rxr import is_rxr, parse_languages

log = logging.getLogger(__name__)

BACKENDS = ("local", "ray")
#: BLAS/OpenMP thread pools of a worker: one each, the workers are the parallelism
_SINGLE_THREAD_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
#: the traceback kept with an error record: its last lines, enough to find the failing call
_TRACEBACK_LINES = 12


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
        for variant in self.variants:
            is_dense(variant)  # a bad variant spec fails here, naming its bad part, before any episode runs

    def identity(self) -> dict:
        """The configuration stored in run.json and compared on resume: where and how fast it runs
        (workers, backend, rerun sink, output folder) does not change the results, so it is left out. The
        field of view, the languages and the success distance are stored only where they are not the
        default, so folders written before they existed still resume."""
        body = asdict(self)
        for key in _NOT_IDENTITY:
            body.pop(key)
        if body["hfov_deg"] == HEAD_CAM_HFOV_DEG:
            del body["hfov_deg"]
        if not body["languages"]:
            del body["languages"]
        if body["loop"]["success_distance_m"] is None:
            del body["loop"]["success_distance_m"]
        body["dataset"] = self.dataset.identity()
        return body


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
    **run,
) -> EvalSpec:
    """The one way a request (the command line's flags, an HTTP body, the main job) becomes an EvalSpec:
    variants, episode ids and languages as a comma-separated string or a sequence, the dataset and the
    loop built here (max_steps and success_distance_m left out: the dataset's own, RxR-Habitat's for an
    RxR dataset); `run` takes EvalSpec's other fields (episodes, workers, backend, ray_address, rerun,
    seed, out, frame_size_px, hfov_deg)."""
    if isinstance(variants, str):
        variants = [v.strip() for v in variants.split(",") if v.strip()]
    if isinstance(episode_ids, str):
        episode_ids = episode_ids.split(",") if episode_ids else ()
    if any(not str(e).strip() for e in episode_ids or ()):
        raise ValueError(
            f"episode ids: an empty id in {','.join(map(str, episode_ids))!r} (expected e.g. 1,2,3)"
        )
    source = DatasetSpec(dataset, split, scenes_dir, convention, up_axis)
    rxr = (max_steps is None or success_distance_m is None) and _is_rxr(source)
    return EvalSpec(
        navigator=navigator.strip(),
        variants=tuple(variants),
        dataset=source,
        episode_ids=tuple(episode_ids or ()),
        languages=parse_languages(languages),
        loop=loop_config(rxr, max_steps, success_distance_m),
        **run,
    )


def _is_rxr(source: DatasetSpec) -> bool:
    """The dataset is RxR's (its limits are the run's defaults); one that cannot be read is refused, naming
    why, at the run's start check."""
    try:
        return is_rxr(load_episodes(source))
    except InputError:
        return False


@dataclass(frozen=True)
class EpisodeTask:
    """One (variant, episode) for a worker; self-contained so it can travel to a process or a Ray node."""

    key: str
    variant: str
    episode_index: int
    navigator: str
    dataset: DatasetSpec
    loop: LoopConfig
    frame_size_px: int
    seed: int
    rerun: str
    recording_path: str | None
    recording_id: str
    weights_path: str | None = None  # a compressed variant's cached weights (None: dense)
    hfov_deg: float = HEAD_CAM_HFOV_DEG
    navigator_url: str | None = None  # the run's navigator server for this variant, if it has one
    video_path: str | None = None  # where this episode's MP4 goes (eval --video)
    keep_states: bool = False  # dense's episodes of a run with the fidelity stage: its replay needs them


@dataclass(frozen=True)
class Progress:
    done: int
    total: int
    key: str
    status: str
    success_rate: float  # running, over the finished non-error episodes of this call
    elapsed_s: float


@dataclass
class RunSummary:
    out: str
    variants: dict[str, dict]  # variant -> run-level metrics (metrics.aggregate)
    episodes: int  # records in the folder (errors included)
    errors: int
    ran: int  # episodes run by this call
    skipped: int  # already finished (resumed)
    skipped_errors: int  # of those, the ones recorded as errors (retry_errors runs them again)
    stopped: bool  # should_stop() ended the call early
    wall_time_s: float

    def as_dict(self) -> dict:
        return asdict(self)


class RunFailedError(RuntimeError):
    """Every episode the run folder records ended in an error: there is no metric to report. `summary`
    is the run's summary (written to summary.json all the same)."""

    def __init__(self, summary: RunSummary, first_error: str):
        super().__init__(f"{summary.out}: every episode failed ({summary.errors}); first: {first_error}")
        self.summary = summary
        self.first_error = first_error


def first_error(records: list[dict]) -> str | None:
    """The first error record in one line: its key, scene, exception type and message."""
    r = next((r for r in records if r["status"] == STATUS_ERROR), None)
    if r is None:
        return None
    message = " ".join(str(r["error"]["message"]).split())
    return f"{r['key']} (scene {r.get('scene_id', '?')}): {r['error']['type']}: {message}"


def episode_seed(seed: int, variant: str, episode_id: str) -> int:
    """A per-episode seed that does not depend on the order or the worker the episode runs in."""
    return zlib.crc32(f"{seed}/{variant}/{episode_id}".encode()) & 0x7FFFFFFF


# ---- the episode function (workers and Ray tasks) -----------------------------------------------


_worker_cache: dict = {}


def _seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.manual_seed(seed)


def _cached(key, build):
    if key not in _worker_cache:
        _worker_cache[key] = build()
    return _worker_cache[key]


def _navigator(task: EpisodeTask):
    """The worker holds one navigator at a time: another variant's model left resident would count in this
    episode's measured peak memory (tasks come variant by variant, so each worker loads each variant once)."""
    key = ("navigator", task.navigator_url or task.navigator, task.weights_path)
    stale = [k for k in _worker_cache if k[0] == "navigator" and k != key]
    for k in stale:
        del _worker_cache[k]
    if stale:
        gc.collect()
    if task.navigator_url is not None:  # the variant's server: a client, the model is there
        return _cached(key, lambda: served.served_navigator(task.navigator_url))
    return _cached(key, lambda: load_navigator(task.navigator, task.weights_path))


def evaluate_task(task: EpisodeTask) -> dict:
    """Run one episode and return its record for `episodes.jsonl`; any exception becomes an error record."""
    from navsim.engine.episode import run_episode, with_timings
    from navsim.engine.world import World
    from navsim.run.sources import load_scene

    base = {"key": task.key, "variant": task.variant, "seed": task.seed}
    episode = None
    try:
        episode = load_episodes(task.dataset)[task.episode_index]
        base.update(episode_id=episode.episode_id, scene_id=episode.scene_id)
        if episode.language is not None:  # RxR's: reports break results down by it
            base.update(language=episode.language, instruction_id=episode.instruction_id)
        scene = load_scene(task.dataset, episode.scene_id)
        navigator = _navigator(task)
        _seed_everything(task.seed)
        t0 = time.perf_counter()
        world = World(
            scene,
            episode,
            settle_s=task.loop.settle_s,
            frame_size_px=task.frame_size_px,
            hfov_deg=task.hfov_deg,
        )
        try:
            geodesic = scene.grid.geodesic_field(np.asarray(episode.goal.position)[:2])
            world_s = time.perf_counter() - t0  # assembly, settling and the goal's geodesic field
            mode = RerunMode.parse(task.rerun)
            keep_trace = mode.kind != "off" or task.video_path is not None
            result = with_timings(
                run_episode(
                    world,
                    navigator,
                    episode,
                    geodesic,
                    task.loop,
                    keep_trace=keep_trace,
                    keep_states=task.keep_states,
                ),
                world_s=world_s,
            )
        finally:
            world.close()
        if mode.kind != "off":
            from navsim.engine import recorder  # rerun: only for runs that record

            t0 = time.perf_counter()
            path = Path(task.recording_path) if task.recording_path else None
            recorder.record_episode(
                mode, task.recording_id, path, episode, result, scene.glb_path, task.variant
            )
            result = with_timings(result, recording_s=time.perf_counter() - t0)
        if task.video_path is not None:
            from navsim.report.video import write_from_trace

            t0 = time.perf_counter()
            write_from_trace(Path(task.video_path), task.variant, episode, result, scene.grid)
            result = with_timings(result, video_s=time.perf_counter() - t0)
        return {**base, "status": STATUS_OK, "result": result.to_json()}
    except Exception as exc:  # noqa: BLE001 - recorded as this episode's error; the batch goes on
        if episode is None:
            base.setdefault("episode_id", f"#{task.episode_index}")
        return error_record(base, exc)


def error_record(base: dict, exc: Exception) -> dict:
    """The record of a task that raised: its type, message and the traceback's last lines, flagged when
    the failure was the machine's (is_infrastructure)."""
    tb = traceback.format_exception(exc)
    error = {"type": type(exc).__name__, "message": str(exc), "traceback": "".join(tb[-_TRACEBACK_LINES:])}
    if is_infrastructure(exc):
        error[INFRASTRUCTURE] = True
    return {**base, "status": STATUS_ERROR, "error": error}


def is_infrastructure(exc: BaseException) -> bool:
    """A failure of what the episode runs on, not of the navigator under test: no OpenGL to render with,
    a navigator server that cannot be reached. Its record is not a result: a resume runs it again."""
    from vla_bridge.errors import NavigatorUnreachable

    gl_failed = type(exc).__name__ == "FatalError" and "OpenGL" in str(exc)  # mujoco.FatalError
    return gl_failed or isinstance(exc, NavigatorUnreachable)


# ---- scheduling ------------------------------------------------------------------------------------


def _tasks(
    spec: EvalSpec, store: RunStore, weights: dict[str, str | None], chosen: list[Episode]
) -> tuple[list[EpisodeTask], list[str]]:
    """The chosen episodes' tasks (as the start check chose them) not yet finished, or recorded as errors
    when retried; the skipped keys."""
    index = {e.episode_id: i for i, e in enumerate(load_episodes(spec.dataset))}
    mode = RerunMode.parse(spec.rerun)
    run_name = Path(spec.out).resolve().name
    finished = store.finished() - (store.errored() if spec.retry_errors else set())
    keep_states = replayable(spec)
    tasks, skipped = [], []
    for variant in spec.variants:
        for episode in chosen:
            episode_id, i = episode.episode_id, index[episode.episode_id]
            key = episode_key(variant, episode_id)
            if key in finished:
                skipped.append(key)
                continue
            tasks.append(
                EpisodeTask(
                    key=key,
                    variant=variant,
                    episode_index=i,
                    navigator=spec.navigator,
                    dataset=spec.dataset,
                    loop=spec.loop,
                    frame_size_px=spec.frame_size_px,
                    hfov_deg=spec.hfov_deg,
                    seed=episode_seed(spec.seed, variant, episode_id),
                    rerun=spec.rerun,
                    recording_path=str(recording_path(store.recordings_dir, variant, episode_id))
                    if mode.kind == "save"
                    else None,
                    recording_id=f"{run_name}:{variant}:{episode_id}",
                    weights_path=weights[variant],
                    video_path=str(video_path(store.videos_dir, variant, episode_id)) if spec.video else None,
                    keep_states=keep_states and variant == dense_variant(spec),
                )
            )
    return tasks, skipped


def recording_path(recordings_dir: Path, variant: str, episode_id: str) -> Path:
    return recordings_dir / f"{file_stem(f'{variant}__{episode_id}')}.rrd"


def _run_inline(tasks: list[EpisodeTask], should_stop) -> Iterator[dict]:
    if importlib.util.find_spec("triton") is not None:
        # before this process's first GL context: Triton's bundled LLVM crashes a process where Mesa's
        # llvmpipe already has one, and a later run in this process may load a model (torch imports Triton)
        importlib.import_module("triton")
    for task in tasks:
        if should_stop():
            return
        yield evaluate_task(task)


def _run_local(tasks: list[EpisodeTask], workers: int, should_stop) -> Iterator[dict]:
    """Spawned processes (never fork: MuJoCo's GL context and rerun's recording id must not be inherited),
    a fresh pool for each variant: pages of a freed model stay with the process that loaded it, so a reused
    worker would add an earlier variant's load to this one's measured peak memory. At most two tasks per
    worker in flight, so a stop request takes effect quickly."""
    for var in _SINGLE_THREAD_ENV:  # children inherit it: two 1-thread workers, not two 2-thread ones
        os.environ.setdefault(var, "1")
    for _, group in itertools.groupby(tasks, key=lambda t: t.variant):  # tasks come variant by variant
        yield from _run_pool(list(group), workers, should_stop)


@contextmanager
def _ctrl_c_held():
    """Ctrl-C held back while worker processes are started (they inherit the held signal): one that
    reaches a worker while its interpreter starts up makes it print a fatal error. The worker takes it in
    `_worker_started`, this process when the block ends."""
    held = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, held)


def _worker_started(runner_pid: int) -> None:
    """A worker ends with its runner, also one killed outright (SIGKILL, the OOM killer): an idle worker
    would otherwise wait for tasks for ever, holding its model (Linux; elsewhere it is left to the user)."""
    if lifetime.SUPPORTED:
        lifetime.end_with_parent(runner_pid, signal.SIGTERM)
    try:
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    except KeyboardInterrupt:  # a Ctrl-C came while it started: the run is stopping, quietly
        os._exit(1)


def _run_pool(tasks: list, workers: int, should_stop, function: Callable = evaluate_task) -> Iterator[dict]:
    """`function` (evaluate_task, or the fidelity stage's) run on each task in spawned worker processes.
    Once every record is in, the pool is shut down without waiting for its processes to exit (a
    spawned worker's interpreter takes a few tenths of a second to finalise): the run goes on to its
    summary meanwhile. Closed early (an error, a stop), it waits for the episodes in flight."""
    context = multiprocessing.get_context("spawn")
    pending = iter(tasks)
    pool = cf.ProcessPoolExecutor(
        max_workers=workers, mp_context=context, initializer=_worker_started, initargs=(os.getpid(),)
    )
    in_flight: set[cf.Future] = set()
    try:

        def fill():
            while len(in_flight) < 2 * workers and not should_stop():
                task = next(pending, None)
                if task is None:
                    return
                with _ctrl_c_held():  # a submit may start a worker
                    in_flight.add(pool.submit(function, task))

        fill()
        while in_flight:
            done, _ = cf.wait(in_flight, return_when=cf.FIRST_COMPLETED)
            for future in done:
                in_flight.remove(future)
                yield future.result()
            fill()
    finally:
        pool.shutdown(wait=bool(in_flight))


def _run_ray(tasks: list[EpisodeTask], address: str | None, workers: int, should_stop) -> Iterator[dict]:
    """The same episode function as Ray tasks, on a local instance or the cluster at `address`."""
    try:
        import ray
    except ImportError as exc:
        raise RuntimeError("--backend ray needs the ray extra: pip install 'legnav-bench[ray]'") from exc
    from navsim.run import ray_files

    started = not ray.is_initialized()
    if started:
        # a cluster's workers do not inherit this process's environment: hand them its OpenGL choice
        env = {"env_vars": gl_env()}
        ray.init(address=address, include_dashboard=False, log_to_driver=False, runtime_env=env)
    try:
        shipment = ray.put(ray_files.pack(tasks))  # nodes need not see the driver's files
        remote = ray.remote(num_cpus=1)(ray_files.evaluate_shipped)
        pending = iter(tasks)
        in_flight: dict = {}
        limit = max(2 * workers, 2)
        while True:
            while len(in_flight) < limit and not should_stop():
                task = next(pending, None)
                if task is None:
                    break
                in_flight[remote.remote(task, shipment)] = task
            if not in_flight:
                return
            done, _ = ray.wait(list(in_flight), num_returns=1)
            yield ray_files.store_recording(ray.get(done[0]), in_flight.pop(done[0]))
    finally:
        if started:
            ray.shutdown()


def _stream(spec: EvalSpec, tasks: list[EpisodeTask], should_stop) -> Iterator[dict]:
    if spec.navigator_server != served.OFF:
        base = served.ServerConfig(
            navigator=spec.navigator,
            variant="",
            cache_dir=str(Path(spec.out) / VARIANTS_DIR),
            frame_size_px=spec.frame_size_px,
            hfov_deg=spec.hfov_deg,
            device=spec.navigator_server,
            max_batch=spec.workers,
        )
        return served.run_with_servers(
            tasks,
            base=base,
            run_dir=Path(spec.out),
            run_group=lambda group: _run_backend(spec, group, should_stop),
            should_stop=should_stop,
        )
    return _run_backend(spec, tasks, should_stop)


def _runs_inline(spec: EvalSpec) -> bool:
    """One worker and one variant: the episodes run in this process. Variants compared in one run each get
    a fresh process, so that none's measured memory counts another's model."""
    return spec.backend == "local" and spec.workers == 1 and len(spec.variants) == 1


def _check_inline_gl(spec: EvalSpec) -> None:
    """Episodes run in this process need MuJoCo to have been imported after the OpenGL choice."""
    if _runs_inline(spec) and not renders_in_process():
        raise InputError(
            "MuJoCo was imported in this process before the run chose a headless OpenGL backend, and "
            "cannot render without a display: set MUJOCO_GL=egl (or osmesa) before importing it, or call "
            "locomotion.gl.configure_gl() first"
        )


def _run_backend(spec: EvalSpec, tasks: list[EpisodeTask], should_stop) -> Iterator[dict]:
    if spec.backend == "ray":
        return _run_ray(tasks, spec.ray_address, spec.workers, should_stop)
    if _runs_inline(spec):
        return _run_inline(tasks, should_stop)
    return _run_local(tasks, spec.workers, should_stop)


def summarize(records: list[dict], variants: tuple[str, ...], seed: int) -> dict[str, dict]:
    """Run-level metrics per variant from the folder's records (errors counted apart); the records are
    put in episode order first, so the resampled intervals do not depend on the order episodes ended."""
    records = sorted(records, key=lambda r: (r["variant"], str(r["episode_id"])))
    out = {}
    for variant in variants:
        ok, errors = split_by_status(r for r in records if r["variant"] == variant)
        out[variant] = metrics.aggregate([r["result"]["metrics"] for r in ok], len(errors), seed)
    return out


# ---- the fidelity stage -----------------------------------------------------------------------------

#: the stage's second dense run of an episode, with a seed of its own: how far dense deviates from itself
FLOOR_PREFIX = "floor"
#: the first episodes of a run that get a floor run (dense walks the same path whatever the seed, so
#: more would cost episodes and show the same zero)
FLOOR_EPISODES = 20


def dense_variant(spec: EvalSpec) -> str | None:
    return next((v for v in spec.variants if is_dense(v)), None)


def replayable(spec: EvalSpec) -> bool:
    """A run of dense and other variants: dense's episodes keep their frame states (a few kB), so that
    the fidelity stage can run, also on a resume of a run begun with it off."""
    return dense_variant(spec) is not None and len(spec.variants) > 1


def has_fidelity_stage(spec: EvalSpec) -> bool:
    """After the episodes, dense's replay and floor: a replayable run with fidelity on."""
    return spec.fidelity and replayable(spec)


def floor_key(episode_id: str) -> str:
    return f"{FLOOR_PREFIX}/{episode_id}"


def _fidelity_tasks(spec: EvalSpec, store: RunStore, weights: dict[str, str | None], chosen: list[Episode]):
    """Each chosen episode dense finished: its replay to the other variants and, for the first
    FLOOR_EPISODES, its floor run, unless recorded (errors are run again only when retried)."""
    from navsim.run.replay import ReplayTask, replay_key

    dense = dense_variant(spec)
    cache = Path(spec.out) / VARIANTS_DIR
    others = tuple(
        (v, None if is_dense(v) else weights[v] or str(variant_path(cache, v)))
        for v in spec.variants
        if v != dense
    )
    done = store.fidelity.finished() - (store.fidelity.errored() if spec.retry_errors else set())
    results = {
        r["episode_id"]: r["result"]
        for r in store.records()
        if r["variant"] == dense and r["status"] == STATUS_OK
    }
    index = {e.episode_id: i for i, e in enumerate(load_episodes(spec.dataset))}
    tasks: list = []
    for position, episode in enumerate(chosen):
        episode_id = episode.episode_id
        if episode_id not in results:  # dense failed on it: nothing to replay or to compare with
            continue
        if replay_key(episode_id) not in done:
            tasks.append(
                ReplayTask(
                    key=replay_key(episode_id),
                    episode_index=index[episode_id],
                    navigator=spec.navigator,
                    dataset=spec.dataset,
                    frame_size_px=spec.frame_size_px,
                    hfov_deg=spec.hfov_deg,
                    settle_s=spec.loop.settle_s,
                    dense_result=results[episode_id],
                    variants=others,
                )
            )
        if position < FLOOR_EPISODES and floor_key(episode_id) not in done:
            tasks.append(
                EpisodeTask(
                    key=floor_key(episode_id),
                    variant=dense,
                    episode_index=index[episode_id],
                    navigator=spec.navigator,
                    dataset=spec.dataset,
                    loop=spec.loop,
                    frame_size_px=spec.frame_size_px,
                    hfov_deg=spec.hfov_deg,
                    seed=episode_seed(spec.seed, FLOOR_PREFIX, episode_id),
                    rerun="off",
                    recording_path=None,
                    recording_id="",
                )
            )
    return tasks


def fidelity_task(task) -> dict:
    """A worker's fidelity-stage task: a floor episode, or an episode's replay (any exception its error)."""
    if isinstance(task, EpisodeTask):
        return evaluate_task(task)
    from navsim.run.replay import replay_task

    try:
        return replay_task(task)
    except Exception as exc:  # noqa: BLE001 - recorded as this replay's error; the stage goes on
        dense_id = task.dense_result.get("episode_id", f"#{task.episode_index}")
        return error_record({"key": task.key, "variant": "", "episode_id": dense_id}, exc)


def _fidelity_stage(spec: EvalSpec, store: RunStore, weights, chosen: list[Episode], should_stop) -> bool:
    """Run the stage's missing tasks (on this machine's workers, whatever the backend); True if stopped."""
    tasks = _fidelity_tasks(spec, store, weights, chosen)
    if tasks:
        log.info("fidelity: %d replays and floor episodes to run", len(tasks))
    done = 0
    with closing(_run_pool(tasks, spec.workers, should_stop, fidelity_task)) as stream:
        for record in stream:
            store.fidelity.append(record)
            done += 1
    return done < len(tasks)


def _import_in_background(module: str) -> None:
    """Import `module` in a thread while the episodes run elsewhere: the summary's statistics library
    takes a second or two to load, otherwise spent after the last episode has ended."""
    threading.Thread(target=importlib.import_module, args=(module,), name=f"import {module}").start()


def run_eval(
    spec: EvalSpec,
    progress: Callable[[Progress], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
) -> RunSummary:
    """Run (or resume) a batch; returns the run-level summary, also written to `summary.json`. Holds the
    run folder's lock throughout: RunLockedError when another process is writing it; RunFailedError when
    every recorded episode failed."""
    configure_gl()  # an entry point: headless OpenGL as the navsim command chooses it, workers inherit it
    third_party.choose_output()
    episodes = check_start(spec)
    _check_inline_gl(spec)  # before the folder is made or touched: a refused start leaves nothing
    with run_lock(spec.out):
        return _run_eval(spec, episodes, progress, should_stop)


def _run_eval(
    spec: EvalSpec,
    episodes: list[Episode],
    progress: Callable[[Progress], None] | None,
    should_stop: Callable[[], bool] | None,
) -> RunSummary:
    should_stop = should_stop or (lambda: False)
    started = time.perf_counter()
    store = RunStore(spec.out)
    store.open(spec.identity(), seeds={"run": spec.seed})
    if spec.navigator_server == served.OFF:
        weights = prepare_variants(
            spec.navigator, spec.variants, Path(spec.out) / VARIANTS_DIR, spec.frame_size_px, spec.hfov_deg
        )
    else:  # each variant's server builds it
        weights = dict.fromkeys(spec.variants)
    tasks, skipped = _tasks(spec, store, weights, episodes)
    if tasks and not _runs_inline(spec):  # this process only waits for records
        _import_in_background(metrics.STATISTICS_MODULE)
    successes = finished_ok = done = 0
    with closing(_stream(spec, tasks, should_stop)) as stream:  # closed on error: servers stop with it
        for record in stream:
            store.append(record)
            done += 1
            if record["status"] == STATUS_OK:
                finished_ok += 1
                successes += bool(record["result"]["metrics"]["success"])
            if progress is not None:
                progress(
                    Progress(
                        done=done,
                        total=len(tasks),
                        key=record["key"],
                        status=record["status"],
                        success_rate=successes / finished_ok if finished_ok else float("nan"),
                        elapsed_s=time.perf_counter() - started,
                    )
                )
    stopped = done < len(tasks)
    if not stopped and has_fidelity_stage(spec):
        stopped = _fidelity_stage(spec, store, weights, episodes, should_stop)
    records = store.records()
    summary = RunSummary(
        out=str(spec.out),
        variants=summarize(records, spec.variants, spec.seed),
        episodes=len(records),
        errors=sum(r["status"] == STATUS_ERROR for r in records),
        ran=done,
        skipped=len(skipped),
        skipped_errors=len(store.errored().intersection(skipped)),
        stopped=stopped,
        wall_time_s=time.perf_counter() - started,
    )
    store.write_summary(summary.as_dict())
    if summary.episodes and summary.errors == summary.episodes:
        raise RunFailedError(summary, first_error(records))
    return summary


def results_of(records: list[dict]) -> dict[str, dict[str, EpisodeResult]]:
    """variant -> episode id -> result, for the finished (non-error) records."""
    out: dict[str, dict[str, EpisodeResult]] = {}
    for r in records:
        if r["status"] == STATUS_OK:
            out.setdefault(r["variant"], {})[r["episode_id"]] = EpisodeResult.from_json(r["result"])
    return out
