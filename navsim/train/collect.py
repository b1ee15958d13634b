"""Data collection across processes: each worker renders whole scenes (one renderer per scene, all of
its episodes in lock-step); the learner, when there is one, answers every worker's pending queries in
one batched call in the parent (the GPU), which is what makes DAgger roll-outs cheap."""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait

import numpy as np

from navsim.train.camera import Augmentation, HeadCamera
from navsim.train.demos import EpisodeRecord, learner_choice, rollout
from navsim.train.kinematic import Footprint, Pose2D
from scenes.builtin import builtin_scene
from scenes.episode import Episode
from vla_bridge.history import select_frames
from vla_bridge.teacher import PursuitTeacher

#: a batch of queries, (episode index, the 8 frames the model sees) -> the learner's texts
LearnerFn = Callable[[Sequence[tuple[int, np.ndarray]]], list[str]]


@dataclass(frozen=True)
class SceneJob:
    scene_id: str
    episodes: tuple[tuple[int, Episode], ...]  # (index in the round's episode list, episode)
    image_size_px: int
    augment: bool
    seed: int
    beta: float = 1.0  # probability that the teacher's action is executed (1: pure demonstrations)


def _renderer(camera: HeadCamera, aug: Augmentation, rng: np.random.Generator | None):
    def render(pose: Pose2D) -> np.ndarray:
        camera.set_augmentation(aug)  # the camera is shared by the scene's episodes
        return camera.render(pose, rng)

    return render


def run_scene(job: SceneJob, learner: LearnerFn | None) -> list[tuple[int, EpisodeRecord]]:
    scene = builtin_scene(job.scene_id, None)
    camera = HeadCamera(scene.make_spec(), scene.floor_height_m, job.image_size_px)
    teacher = PursuitTeacher()
    footprint = Footprint(scene.grid)
    runs, rngs = {}, {}
    for index, episode in job.episodes:
        rng = np.random.default_rng([job.seed, index])
        aug = Augmentation.draw(rng) if job.augment else Augmentation.none()
        geodesic = scene.grid.geodesic_field(np.asarray(episode.goal.position, dtype=float)[:2])
        runs[index] = rollout(
            episode, _renderer(camera, aug, rng if job.augment else None), footprint, geodesic, teacher
        )
        rngs[index] = rng
    done: list[tuple[int, EpisodeRecord]] = []
    pending = {index: next(gen) for index, gen in runs.items()}
    while pending:
        if learner is None or job.beta >= 1.0:
            choices = dict.fromkeys(pending)
        else:
            queries = [(index, np.stack(select_frames(frames))) for index, frames in pending.items()]
            texts = learner(queries)
            choices = {
                index: learner_choice(text, rngs[index], job.beta)
                for (index, _), text in zip(queries, texts, strict=True)
            }
        still = {}
        for index, choice in choices.items():
            try:
                still[index] = runs[index].send(choice)
            except StopIteration as finished:
                done.append((index, finished.value))
        pending = still
    camera.close()
    return done


def _worker(conn: Connection, jobs: Sequence[SceneJob]) -> None:
    def ask(queries):
        conn.send(("query", queries))
        return conn.recv()

    records = []
    for job in jobs:
        records.extend(run_scene(job, ask))
    conn.send(("done", records))
    conn.close()


def collect(jobs: Sequence[SceneJob], learner: LearnerFn | None, workers: int) -> list[EpisodeRecord]:
    """Run every job; records come back in episode-index order. `workers=0` runs in this process."""
    if workers <= 0:
        pairs = [pair for job in jobs for pair in run_scene(job, learner)]
        return [record for _, record in sorted(pairs, key=lambda p: p[0])]
    ctx = mp.get_context("spawn")  # the parent may hold CUDA; renderers need fresh processes
    conns, procs = [], []
    for w in range(min(workers, len(jobs))):
        parent, child = ctx.Pipe()
        proc = ctx.Process(target=_worker, args=(child, jobs[w::workers]), daemon=True)
        proc.start()
        child.close()
        conns.append(parent)
        procs.append(proc)
    pairs: list[tuple[int, EpisodeRecord]] = []
    open_conns = list(conns)
    while open_conns:
        ready = wait(open_conns)
        asking = []
        for conn in ready:
            kind, payload = conn.recv()
            if kind == "done":
                pairs.extend(payload)
                open_conns.remove(conn)
            else:
                asking.append((conn, payload))
        if asking:
            texts = learner([q for _, queries in asking for q in queries])
            start = 0
            for conn, queries in asking:
                conn.send(texts[start : start + len(queries)])
                start += len(queries)
    for proc in procs:
        proc.join()
    return [record for _, record in sorted(pairs, key=lambda p: p[0])]
