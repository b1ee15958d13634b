"""Batch evaluation: one function, `run_eval(spec)`, used by the command line and by an HTTP service.

Episodes run in worker processes (each with its own MuJoCo model and renderer), or as Ray tasks
running the same episode function. Only the parent writes the run folder, one fsynced line per finished
episode, so a killed batch resumes where it stopped. Workers write their own rerun files.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from contextlib import closing
from dataclasses import asdict, dataclass
from pathlib import Path

from locomotion.gl import configure_gl
from navsim.engine import metrics
from navsim.engine.rerun_mode import RerunMode
from navsim.run import navigator_server as served
from navsim.run.backends import check_inline_gl, run_pool, run_tasks, start_workers_early
from navsim.run.devices import ServerPlan, describe, server_plan
from navsim.run.preflight import check_start
from navsim.run.results import (
    STATUS_ERROR,
    STATUS_OK,
    RunStore,
    episode_key,
    recording_path,
    run_lock,
    split_by_status,
    video_path,
)
from navsim.run.sources import load_episodes
from navsim.run.spec import EvalSpec
from navsim.run.task import EpisodeTask, episode_seed, fidelity_task
from navsim.run.variants import VARIANTS_DIR, is_dense, prepare_variants, variant_path
from navsim.support import third_party
from scenes.episode import Episode

log = logging.getLogger(__name__)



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



def _episode_task(spec: EvalSpec, **fields) -> EpisodeTask:
    """A task of this run: the run's navigator, dataset, loop and camera, and the task's own `fields`."""
    return EpisodeTask(
        navigator=spec.navigator,
        dataset=spec.dataset,
        loop=spec.loop,
        frame_size_px=spec.frame_size_px,
        hfov_deg=spec.hfov_deg,
        **fields,
    )


def run_order(episodes: list[Episode], workers: int) -> list[Episode]:
    """The order in which a run's workers take its episodes. With several workers, each scene's episodes
    longest first (by geodesic distance), the scenes in the split's order: the run ends on its shortest
    episodes, so no worker waits long at the end for another's last one, and a worker's next episode is
    mostly in the scene it has loaded (its mesh and render context kept). One worker keeps the split's
    order."""
    if workers <= 1:
        return list(episodes)
    scene_rank: dict[str, int] = {}
    for episode in episodes:
        scene_rank.setdefault(episode.scene_id, len(scene_rank))

    def length_m(episode: Episode) -> float:
        d = episode.geodesic_distance_m
        return d if math.isfinite(d) else 0.0

    return sorted(episodes, key=lambda e: (scene_rank[e.scene_id], -length_m(e)))


def _tasks(
    spec: EvalSpec, store: RunStore, weights: dict[str, str | None], chosen: list[Episode]
) -> tuple[list[EpisodeTask], list[str]]:
    """The chosen episodes' tasks (as the start check chose them) not yet finished, or recorded as errors
    when retried, in `run_order`; the skipped keys."""
    index = {e.episode_id: i for i, e in enumerate(load_episodes(spec.dataset))}
    mode = RerunMode.parse(spec.rerun)
    run_name = Path(spec.out).resolve().name
    finished = store.finished() - (store.errored() if spec.retry_errors else set())
    keep_states = replayable(spec)
    order = run_order(chosen, spec.workers)
    tasks, skipped = [], []
    for variant in spec.variants:
        for episode in order:
            episode_id, i = episode.episode_id, index[episode.episode_id]
            key = episode_key(variant, episode_id)
            if key in finished:
                skipped.append(key)
                continue
            tasks.append(
                _episode_task(
                    spec,
                    key=key,
                    variant=variant,
                    episode_index=i,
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



def summarize(records: list[dict], variants: tuple[str, ...], seed: int) -> dict[str, dict]:
    """Run-level metrics per variant from the folder's records (errors counted apart); the records are
    put in episode order first, so the resampled intervals do not depend on the order episodes ended."""
    records = sorted(records, key=lambda r: (r["variant"], str(r["episode_id"])))
    out = {}
    for variant in variants:
        ok, errors = split_by_status(r for r in records if r["variant"] == variant)
        out[variant] = metrics.aggregate([r["result"]["metrics"] for r in ok], len(errors), seed)
    return out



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
    FLOOR_EPISODES, its floor run, unless recorded (errors are run again only when retried). The replays
    come first: each takes several floor episodes' time, and short tasks last keep the workers busy to
    the end."""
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
    replays: list = []
    floors: list = []
    for position, episode in enumerate(chosen):
        episode_id = episode.episode_id
        if episode_id not in results:  # dense failed on it: nothing to replay or to compare with
            continue
        if replay_key(episode_id) not in done:
            replays.append(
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
            floors.append(
                _episode_task(
                    spec,
                    key=floor_key(episode_id),
                    variant=dense,
                    episode_index=index[episode_id],
                    seed=episode_seed(spec.seed, FLOOR_PREFIX, episode_id),
                    rerun="off",
                    recording_path=None,
                    recording_id="",
                )
            )
    return replays + floors



def _fidelity_stage(spec: EvalSpec, store: RunStore, weights, chosen: list[Episode], should_stop) -> bool:
    """Run the stage's missing tasks (on this machine's workers, whatever the backend); True if stopped."""
    tasks = _fidelity_tasks(spec, store, weights, chosen)
    if tasks:
        log.info("fidelity: %d replays and floor episodes to run", len(tasks))
    done = 0
    with closing(run_pool(tasks, spec.workers, should_stop, fidelity_task)) as stream:
        for record in stream:
            store.fidelity.append(record)
            done += 1
    return done < len(tasks)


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
    start_workers_early(spec)
    episodes = check_start(spec)
    plan = _server_plan(spec)
    check_inline_gl(spec)  # before the folder is made or touched: a refused start leaves nothing
    with run_lock(spec.out):
        return _run_eval(spec, episodes, plan, progress, should_stop)


def _server_plan(spec: EvalSpec) -> ServerPlan:
    """Where each variant's navigator server runs (none without servers), logged in one line."""
    if spec.navigator_server == served.OFF:
        return ()
    plan = server_plan(spec.navigator_server, spec.navigator, spec.variants, spec.gpus)
    log.info("navigator servers: %s", describe(plan))
    return plan


def _run_eval(
    spec: EvalSpec,
    episodes: list[Episode],
    plan: ServerPlan,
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
    successes = finished_ok = done = 0
    # closed on error: the servers stop with it
    with closing(run_tasks(spec, tasks, should_stop, plan)) as stream:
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
