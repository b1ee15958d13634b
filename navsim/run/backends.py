"""Where the tasks run: in this process, in worker processes (a fresh pool per variant), as Ray
tasks, or beside one navigator server per variant. Each backend yields the records as they finish; only
the caller writes them."""

from __future__ import annotations

import concurrent.futures as cf
import importlib
import importlib.util
import itertools
import multiprocessing
import multiprocessing.forkserver
import os
import signal
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

from locomotion.gl import gl_env, renders_in_process
from navsim.run import navigator_server as served
from navsim.run.devices import ServerPlan
from navsim.run.spec import EvalSpec
from navsim.run.task import EpisodeTask, evaluate_task
from navsim.run.variants import VARIANTS_DIR
from navsim.support import lifetime
from scenes.errors import InputError

#: BLAS/OpenMP thread pools of a worker: one each, the workers are the parallelism
_SINGLE_THREAD_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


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
    """Worker processes (forked from a fork server, never from this process: MuJoCo's GL context and
    rerun's recording id must not be inherited), a fresh pool for each variant: pages of a freed model
    stay with the process that loaded it, so a reused worker would add an earlier variant's load to this
    one's measured peak memory (served tasks, whose models are in their servers, share one pool). At most
    two tasks per worker in flight, so a stop request takes effect quickly."""
    _single_threaded()
    if tasks and tasks[0].navigator_url is not None:  # served: the models are in the servers, one pool
        yield from run_pool(tasks, workers, should_stop)
        return
    for _, group in itertools.groupby(tasks, key=lambda t: t.variant):  # tasks come variant by variant
        yield from run_pool(list(group), workers, should_stop)


def worker_environ(workers: int) -> dict[str, str]:
    """The environment a pool's workers take (`_worker_started`): this process's, and where the workers
    fill the machine's cores, Mesa's software renderer without rasterizer threads of its own
    (LP_NUM_THREADS=0: they would only contend with the other workers, and the frames are the same). A
    value the user set is kept; other drivers ignore the variable."""
    environ = dict(os.environ)
    if workers >= _cores():
        environ.setdefault("LP_NUM_THREADS", "0")
    return environ


def _cores() -> int:
    """The cores this process may run on (its affinity, where the system has one)."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def _single_threaded() -> None:
    """Workers and their fork server inherit it: two 1-thread workers, not two 2-thread ones, and a
    server whose imports start no BLAS threads (a process is forked safely only without threads)."""
    for var in _SINGLE_THREAD_ENV:
        os.environ.setdefault(var, "1")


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


def _worker_started(runner_pid: int, environ: dict[str, str]) -> None:
    """A worker ends with its runner, also one killed outright (SIGKILL, the OOM killer): an idle worker
    would otherwise wait for tasks for ever, holding its model (Linux; elsewhere it is left to the user).
    Forked by the fork server, it watches the runner itself (the server lives while its children do); and
    it takes the runner's environment as it is now, not as it was when the server started."""
    if lifetime.WATCH_SUPPORTED:
        lifetime.end_with_process(runner_pid, signal.SIGTERM)
    os.environ.clear()
    os.environ.update(environ)
    signal.signal(signal.SIGINT, signal.default_int_handler)  # the fork server's was SIG_IGN
    try:
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    except KeyboardInterrupt:  # a Ctrl-C came while it started: the run is stopping, quietly
        os._exit(1)


#: what the fork server imports once, so that a worker forked from it starts without importing it again:
#: the episode code with MuJoCo and the world, the dataset loaders (SciPy), and where the first pool's
#: workers load a model, PyTorch, the kernels and transformers' LLaVA (seconds of CPU a worker, and a
#: fresh pool for every variant). Not rerun: importing it starts threads, and a process with threads is
#: not safely forked; workers that record import it themselves.
EPISODE_PRELOAD = ("navsim.run.task", "navsim.engine.world", "scenes.dataset")
MODEL_PRELOAD = ("torch", "vla_bridge.compress.kernels", "transformers.models.llava.modeling_llava")


def _loads_model(navigator: str, navigator_url: str | None) -> bool:
    """True where the worker itself loads a model: a model navigator that no navigator server holds."""
    from vla_bridge.specs import MODEL_KINDS, spec_kind

    return navigator_url is None and spec_kind(navigator) in MODEL_KINDS


def _worker_context(holds_model: bool) -> multiprocessing.context.BaseContext:
    """Workers forked from a fork server: a fresh process that imports the preload and opens no GL
    context nor recording, so its children inherit neither (plain fork would). The server starts with this
    process's first pool (or `start_workers_early`) and serves every later one, with the preload of the
    first: the model stack only if its workers load a model (a pool of rule-based navigators would pay
    for it and use none of it)."""
    context = multiprocessing.get_context("forkserver")
    model = MODEL_PRELOAD if holds_model else ()
    context.set_forkserver_preload([*model, *EPISODE_PRELOAD])
    return context


def start_workers_early(spec: EvalSpec) -> None:
    """Start the fork server of a run on local worker processes now, before the run's start checks, so
    that its imports (seconds) overlap them instead of following them; the first pool then forks its
    workers at once. Nothing for runs in this process or on Ray."""
    if spec.backend != "local" or runs_inline(spec):
        return
    _single_threaded()
    served_run = spec.navigator_server != served.OFF
    _worker_context(holds_model=not served_run and _loads_model(spec.navigator, None))
    _start_fork_server()


def _start_fork_server() -> None:
    """Start this process's fork server (once) with Ctrl-C ignored, a disposition it inherits (a blocked
    signal would not survive its exec): a Ctrl-C during its seconds of preload would make it print a
    traceback. Its workers take Ctrl-C back in `_worker_started`. Outside the main thread, where signal
    handlers cannot be set, it starts as it is."""
    if threading.current_thread() is not threading.main_thread():
        multiprocessing.forkserver.ensure_running()
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        multiprocessing.forkserver.ensure_running()
    finally:
        signal.signal(signal.SIGINT, previous)


def run_pool(tasks: list, workers: int, should_stop, function: Callable = evaluate_task) -> Iterator[dict]:
    """`function` (evaluate_task, or the fidelity stage's) run on each task in worker processes.
    Once every record is in, the pool is shut down without waiting for its processes to exit (a
    worker's interpreter takes a few tenths of a second to finalise): the run goes on to its
    summary meanwhile. Closed early (an error, a stop), it waits for the episodes in flight."""
    pending = iter(tasks)
    context = _worker_context(
        any(_loads_model(t.navigator, getattr(t, "navigator_url", None)) for t in tasks)
    )
    _start_fork_server()
    pool = cf.ProcessPoolExecutor(
        max_workers=workers,
        mp_context=context,
        initializer=_worker_started,
        initargs=(os.getpid(), worker_environ(workers)),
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


def run_tasks(spec: EvalSpec, tasks: list[EpisodeTask], should_stop, plan: ServerPlan) -> Iterator[dict]:
    """The tasks' records as they finish; with navigator servers, beside the servers of `plan`."""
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
            plan=plan,
            run_dir=Path(spec.out),
            run_group=lambda group: _run_backend(spec, group, should_stop),
            should_stop=should_stop,
        )
    return _run_backend(spec, tasks, should_stop)


def runs_inline(spec: EvalSpec) -> bool:
    """One worker and one variant: the episodes run in this process. Variants compared in one run each get
    a fresh process, so that none's measured memory counts another's model."""
    return spec.backend == "local" and spec.workers == 1 and len(spec.variants) == 1


def check_inline_gl(spec: EvalSpec) -> None:
    """Episodes run in this process need MuJoCo to have been imported after the OpenGL choice."""
    if runs_inline(spec) and not renders_in_process():
        raise InputError(
            "MuJoCo was imported in this process before the run chose a headless OpenGL backend, and "
            "cannot render without a display: set MUJOCO_GL=egl (or osmesa) before importing it, or call "
            "locomotion.gl.configure_gl() first"
        )


def _run_backend(spec: EvalSpec, tasks: list[EpisodeTask], should_stop) -> Iterator[dict]:
    if spec.backend == "ray":
        return _run_ray(tasks, spec.ray_address, spec.workers, should_stop)
    if runs_inline(spec):
        return _run_inline(tasks, should_stop)
    return _run_local(tasks, spec.workers, should_stop)
