"""Throughput of the reference study on a GPU box: simulation workers and one navigator server per variant.

    python -m bench.study_throughput [--episodes 200] [--workers 15] [--variants all|short|A,B]
                                     [--navigator-server auto] [--rerun save]

Runs `navsim study`'s variants (navsim.run.study) as `navsim eval --navigator-server` runs them: variant by
variant, each built once in its own server process, every worker's queries batched there. Wall time is the
whole run as a user starts it (worker start-up, each server's start and variant build, the run folder).
`full_study_s` scales it to the full study (11 variants x 200 episodes) when fewer were run. The GPU's
utilisation and memory are sampled through NVML while the run lasts (absent without a GPU). The per-part
breakdown is the mean over episodes of the time each part took inside its worker. The last line is JSON.
`--out` keeps the run folder; one that holds a run already is refused (it would resume, not be timed). The
temporary default is removed after the run, but kept when a navigator server failed: its log is in there.

    python -m bench.study_throughput --model llava-8b-shaped [--gpus 0,1,...] [--gpu-counts 1,2,4,8]

is the GPU scaling study (`scaling_study`): a random-weight navigator of NaVILA's 8B shape
(vla_bridge.shaped), each variant's episodes split over k GPUs for each count k, one run a GPU, all at
once; episodes an hour, each GPU's utilisation, and the scaling efficiency in the last line.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import shutil
import tempfile
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from locomotion.gl import configure_gl

configure_gl()  # an entry point: the OpenGL backend, before mujoco is imported

from bench.entry import description  # noqa: E402
from bench.episodes import PARTS, breakdown  # noqa: E402
from navsim.cli.options import add_rerun_option, checked_spec, rerun_mode  # noqa: E402
from navsim.run import study  # noqa: E402
from navsim.run.devices import (  # noqa: E402
    FAKE_GPUS_ENV,
    Slot,
    chosen_gpus,
    server_plan,
    visible_devices_value,
    visible_gpus,
)
from navsim.run.navigator_server import SERVER_MODES, NavigatorServerError  # noqa: E402
from navsim.run.preflight import check_start  # noqa: E402
from navsim.run.results import (  # noqa: E402
    EPISODES_FILE,
    RUN_FILE,
    STATUS_OK,
    VARIANTS_DIR,
    file_stem,
    read_episodes,
)
from navsim.run.runner import run_eval  # noqa: E402
from navsim.run.sources import load_episodes  # noqa: E402
from navsim.run.spec import parse_gpus  # noqa: E402
from navsim.run.variants import is_dense, prepare_variants  # noqa: E402
from navsim.support.argtypes import at_least  # noqa: E402
from scenes.errors import InputError  # noqa: E402

STUDY_EPISODES = 200
FULL_STUDY_EPISODES = len(study.STUDY_VARIANTS) * STUDY_EPISODES
REFERENCE = "reference"
#: --model -> its navigator spec
MODELS = {
    REFERENCE: study.NAVIGATOR,
    "llava-8b-shaped": "shaped:llava-8b",
    "llava-tiny-shaped": "shaped:llava-tiny",
}
SCALING_VARIANTS = ("dense", "wanda-2:4+gluestick-500")
#: episodes an hour on k GPUs over k times those on one, at the largest count (issue #45's target)
TARGET_SCALING_EFFICIENCY = 0.85
TARGET_FULL_STUDY_S = 15 * 60
GPU_SAMPLE_S = 0.5


def _nvml_handle(pynvml, gpu: int):
    """NVML's handle of PyTorch's GPU `gpu`: the same physical GPU as CUDA_VISIBLE_DEVICES names it (an
    index or a UUID), NVML's numbering being CUDA's in PCI bus order (`main` asks CUDA for that order)."""
    physical = visible_devices_value(gpu)
    if physical.isdigit():
        return pynvml.nvmlDeviceGetHandleByIndex(int(physical))
    return pynvml.nvmlDeviceGetHandleByUUID(physical)


class GpuSampler:
    """NVML readings of some GPUs (PyTorch's numbers) in a background thread: utilisation (%) and memory
    used (GiB) of each, every GPU_SAMPLE_S."""

    def __init__(self, gpus: tuple[int, ...] = (0,)) -> None:
        self.gpus = gpus
        self.utilisation: dict[int, list[float]] = {g: [] for g in gpus}
        self.memory_gib: dict[int, list[float]] = {g: [] for g in gpus}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.name: str | None = None

    def __enter__(self) -> GpuSampler:
        try:
            import pynvml

            pynvml.nvmlInit()
            handles = {g: _nvml_handle(pynvml, g) for g in self.gpus}
        except Exception:  # no NVML or not these GPUs (fake ones): nothing to sample
            return self
        self.name = pynvml.nvmlDeviceGetName(handles[self.gpus[0]])

        def sample() -> None:
            while not self._stop.wait(GPU_SAMPLE_S):
                for g, handle in handles.items():
                    self.utilisation[g].append(float(pynvml.nvmlDeviceGetUtilizationRates(handle).gpu))
                    self.memory_gib[g].append(pynvml.nvmlDeviceGetMemoryInfo(handle).used / 2**30)

        self._thread = threading.Thread(target=sample, daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()

    def gpu_figures(self, gpu: int) -> dict:
        """One GPU's utilisation mean and max and its memory's max; None each where none was sampled."""
        util, memory = self.utilisation[gpu], self.memory_gib[gpu]
        return {
            "gpu_util_mean_pct": float(np.mean(util)) if util else None,
            "gpu_util_max_pct": float(np.max(util)) if util else None,
            "gpu_mem_max_gib": float(np.max(memory)) if memory else None,
        }

    def figures(self) -> dict:
        """The first GPU's figures and its name."""
        return {"gpu": self.name, **self.gpu_figures(self.gpus[0])}


@contextmanager
def variant_clock(variants: tuple[str, ...]):
    """A progress callback that notes when each variant's last episode ended; yields (callback, spans),
    spans[variant] = seconds from the previous variant's last episode (or the start) to its own last one,
    i.e. its server's start, its build and its episodes."""
    ends: dict[str, float] = {}

    def callback(p) -> None:
        variant = max((v for v in variants if p.key.startswith(f"{v}/")), key=len)
        if variant not in ends:
            print(f"{p.elapsed_s:7.1f} s  {p.done}/{p.total} done: {variant}'s first episode", flush=True)
        ends[variant] = p.elapsed_s

    spans: dict[str, float] = {}
    yield callback, spans
    previous = 0.0
    for variant in variants:
        if variant in ends:
            spans[variant] = ends[variant] - previous
            previous = ends[variant]


def _variants(text: str) -> tuple[str, ...]:
    if text == "all":
        return study.STUDY_VARIANTS
    if text == "short":
        return study.SHORT_VARIANTS
    return tuple(v.strip() for v in text.split(",") if v.strip())


def _fresh_out(text: str) -> str:
    """`--out`: a benchmark times a fresh run, and a folder holding one would resume (and skip) it all."""
    if (Path(text) / RUN_FILE).exists():
        raise argparse.ArgumentTypeError(f"{text} holds a run already ({RUN_FILE}); give a new folder")
    return text


@contextmanager
def _run_folder(out: str | None):
    """`--out`, else a temporary folder removed after the run; kept when a navigator server failed, as its
    error names the server's log in there."""
    if out is not None:
        yield out
        return
    tmp = tempfile.mkdtemp(prefix="bench_study_")
    server_failed = False
    try:
        yield tmp
    except NavigatorServerError:
        server_failed = True
        raise
    finally:
        if not server_failed:
            shutil.rmtree(tmp, ignore_errors=True)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=description(__doc__))
    parser.add_argument(
        "--model",
        choices=tuple(MODELS),
        default=REFERENCE,
        help="reference: the study, one server per variant; a shaped model: the GPU scaling study",
    )
    parser.add_argument(
        "--episodes",
        type=at_least(1),
        default=None,
        help="episodes of val_unseen per variant (default: 200; a shaped model: two of every worker's at "
        "the largest GPU count)",
    )
    parser.add_argument("--workers", type=at_least(1), default=15, help="a shaped model: per GPU")
    parser.add_argument(
        "--variants",
        default=None,
        help="all | short | a comma-separated list (default: all; a shaped model: "
        + ",".join(SCALING_VARIANTS)
        + ")",
    )
    parser.add_argument("--navigator-server", choices=SERVER_MODES, default="auto")
    parser.add_argument("--gpus", default="", help="a shaped model: the GPUs to use, 0,1,... (default: all)")
    parser.add_argument(
        "--gpu-counts",
        type=_counts,
        default=None,
        help="a shaped model: how many of them each run uses, e.g. 1,2,4,8 (default: 1, 2, 4, ... and all)",
    )
    parser.add_argument("--max-steps", type=at_least(1), default=None, help="control steps per episode")
    add_rerun_option(parser)
    parser.add_argument(
        "--out", type=_fresh_out, default=None, help="keep the run folder here (default: a temporary one)"
    )
    return parser


def main(argv: list[str] | None = None) -> dict:
    args = _parser().parse_args(argv)
    args.rerun = rerun_mode(args.rerun)
    if args.model != REFERENCE:
        return scaling_study(args)
    args.episodes = args.episodes or STUDY_EPISODES
    variants = _variants(args.variants or "all")
    with _run_folder(args.out) as out:
        spec = checked_spec(
            navigator=study.NAVIGATOR,
            variants=variants,
            episodes=args.episodes,
            workers=args.workers,
            rerun=args.rerun,
            navigator_server=args.navigator_server,
            max_steps=args.max_steps,
            out=out,
        )
        with GpuSampler() as gpu, variant_clock(variants) as (progress, spans):
            t0 = time.perf_counter()
            summary = run_eval(spec, progress=progress)
            wall_s = time.perf_counter() - t0
        records = read_episodes(Path(spec.out) / EPISODES_FILE).records
    n = len(variants) * args.episodes
    parts = breakdown(records, wall_s=wall_s, workers=args.workers, episodes=n)
    figures = {
        "variants": list(variants),
        "episodes_per_variant": args.episodes,
        "episodes": n,
        "errors": summary.errors,
        "workers": args.workers,
        "navigator_server": args.navigator_server,
        "rerun": args.rerun,
        "wall_s": wall_s,
        "episodes_per_hour": 3600.0 * n / wall_s,
        "full_study_s": wall_s * FULL_STUDY_EPISODES / n,
        "target_full_study_s": TARGET_FULL_STUDY_S,
        "variant_span_s": spans,
        "success_rate": {v: summary.variants[v]["success"]["value"] for v in variants},
        **parts,
        **gpu.figures(),
    }
    print(f"{n} episodes ({len(variants)} variants), {args.workers} workers, server {args.navigator_server}")
    print(f"wall {wall_s:.1f} s: {figures['episodes_per_hour']:.0f} episodes/hour")
    print(f"full study ({FULL_STUDY_EPISODES} episodes): {figures['full_study_s'] / 60:.1f} min (target 15)")
    print(
        f"per episode: loop {parts['episode_loop_s']:.2f} s; "
        + ", ".join(f"{p} {parts[p]:.3f}" for p in PARTS)
    )
    print(f"overhead outside the loop and recording: {figures['overhead_s']:.2f} s of a worker per episode")
    print(
        "per variant (server start, build, episodes): "
        + ", ".join(f"{v} {s:.0f} s" for v, s in spans.items())
    )
    if figures["gpu_util_mean_pct"] is not None:
        print(
            f"{figures['gpu']}: utilisation mean {figures['gpu_util_mean_pct']:.0f}%, "
            f"max {figures['gpu_util_max_pct']:.0f}%, memory max {figures['gpu_mem_max_gib']:.1f} GiB"
        )
    print(json.dumps(figures))
    return figures


def _counts(text: str) -> tuple[int, ...]:
    """`--gpu-counts`: distinct positive integers, e.g. 1,2,4,8."""
    try:
        counts = tuple(int(part) for part in text.split(",") if part.strip())
    except ValueError:
        counts = ()
    if not counts or min(counts) < 1 or len(set(counts)) != len(counts):
        raise argparse.ArgumentTypeError(f"{text!r}: expected distinct GPU counts >= 1, e.g. 1,2,4,8")
    return tuple(sorted(counts))


def default_counts(n_gpus: int) -> tuple[int, ...]:
    """1, 2, 4, ... below `n_gpus`, and `n_gpus`."""
    return tuple(sorted({2**i for i in range(n_gpus.bit_length()) if 2**i < n_gpus} | {n_gpus}))


def scaling_efficiency(per_hour: dict[int, float]) -> dict[int, float]:
    """For each GPU count k: episodes an hour over (k / k0) times those at the smallest count k0 (1 GPU
    where it was run): 1.0 is linear scaling."""
    k0 = min(per_hour)
    return {k: per_hour[k] / (per_hour[k0] * k / k0) for k in sorted(per_hour)}


def _slot(navigator: str, variant: str, mode: str, gpu: int) -> Slot:
    """Where `variant`'s server runs when its run is given GPU `gpu` alone; InputError, in one line,
    where the variant does not fit on it or the servers are not to run on GPUs."""
    slot = server_plan(mode, navigator, (variant,), (gpu,))[0][0]
    if slot.gpu is None:
        raise InputError(f"--navigator-server {mode}: the GPU scaling study serves on GPUs (cuda or auto)")
    return slot


def _build_variant(navigator: str, variant: str, cache_dir: str, frame_size_px: int, slot: Slot) -> None:
    """In a process of its own, seeing `slot`'s GPU alone: the variant compressed and cached once, so that
    the timed runs install it from the cache instead of each compressing it again."""
    if slot.visible_devices is not None:
        os.environ["CUDA_VISIBLE_DEVICES"] = slot.visible_devices
    prepare_variants(navigator, (variant,), Path(cache_dir), frame_size_px, device=slot.device)


def _in_process(target, *args) -> None:
    """`target(*args)` in a spawned process; RuntimeError where it fails (its traceback is on stderr)."""
    process = multiprocessing.get_context("spawn").Process(target=target, args=args)
    process.start()
    process.join()
    if process.exitcode != 0:
        raise RuntimeError(f"{target.__name__}{args[:2]} failed with exit code {process.exitcode}")


def _link_cache(source: Path, run_dir: Path) -> None:
    """The built variant's files in a run folder's variant cache (hard links, copies across disks)."""
    target = run_dir / VARIANTS_DIR
    target.mkdir(parents=True, exist_ok=True)
    for file in source.iterdir():
        try:
            os.link(file, target / file.name)
        except OSError:
            shutil.copy2(file, target / file.name)


def _timed_runs(specs: list, gpus: tuple[int, ...]) -> tuple[float, GpuSampler]:
    """The runs of `specs` at once, each in a process of its own (its workers and server, on its GPU);
    the wall time until the last has ended, and the GPUs' readings meanwhile."""
    context = multiprocessing.get_context("spawn")
    with GpuSampler(gpus) as sampler:
        t0 = time.perf_counter()
        processes = [context.Process(target=run_eval, args=(spec,)) for spec in specs]
        for process in processes:
            process.start()
        for process in processes:
            process.join()
        wall_s = time.perf_counter() - t0
    failed = [spec.out for spec, process in zip(specs, processes, strict=True) if process.exitcode != 0]
    if failed:
        raise RuntimeError(f"runs failed (their tracebacks are above; logs in their folders): {failed}")
    return wall_s, sampler


def _count_run(base: dict, variant: str, ids: list[str], gpus: tuple[int, ...], root: Path, built) -> dict:
    """`variant`'s episodes split over `gpus`, one run a GPU (its server there, `base["workers"]`
    workers), all at once; the figures of the whole."""
    specs = []
    for j, gpu in enumerate(gpus):
        run_dir = root / f"{file_stem(variant)}_{len(gpus)}gpu" / f"gpu{gpu}"
        if built is not None:
            _link_cache(built, run_dir)
        specs.append(
            checked_spec(
                **base, variants=(variant,), episode_ids=ids[j :: len(gpus)], gpus=(gpu,), out=str(run_dir)
            )
        )
    wall_s, sampler = _timed_runs(specs, gpus)
    records = [r for spec in specs for r in read_episodes(Path(spec.out) / EPISODES_FILE).records]
    return {
        "variant": variant,
        "gpu_count": len(gpus),
        "gpus": list(gpus),
        "gpu": sampler.name,
        "episodes": len(records),
        "errors": sum(r["status"] != STATUS_OK for r in records),
        "wall_s": wall_s,
        "episodes_per_hour": 3600.0 * len(records) / wall_s,
        "per_gpu": {str(g): sampler.gpu_figures(g) for g in gpus},
    }


def _print_run(run: dict) -> None:
    util = ", ".join(
        f"GPU {g} {f['gpu_util_mean_pct']:.0f}% ({f['gpu_mem_max_gib']:.1f} GiB)"
        for g, f in run["per_gpu"].items()
        if f["gpu_util_mean_pct"] is not None
    )
    print(
        f"{run['variant']} on {run['gpu_count']} GPU(s): {run['episodes']} episodes "
        f"in {run['wall_s']:.1f} s, "
        f"{run['episodes_per_hour']:.0f} episodes/hour" + (f"; utilisation {util}" if util else ""),
        flush=True,
    )


def scaling_study(args: argparse.Namespace) -> dict:
    """`--model` shaped: for each variant and GPU count k, its episodes split over k GPUs, one run (a
    server and `--workers` workers) a GPU, all at once; episodes an hour, each GPU's utilisation, and
    the scaling efficiency from the smallest count to each."""
    os.environ.setdefault("CUDA_DEVICE_ORDER", "PCI_BUS_ID")  # PyTorch's numbers as NVML's, for sampling
    navigator = MODELS[args.model]
    variants = _variants(args.variants or ",".join(SCALING_VARIANTS))
    try:
        asked = parse_gpus(args.gpus)
    except ValueError as exc:
        raise InputError(f"--gpus {args.gpus}: {exc}") from exc
    gpus = chosen_gpus(visible_gpus(), asked)
    if not gpus:
        raise InputError(
            "the GPU scaling study needs GPUs, and PyTorch sees none here "
            f"(on a CPU, {FAKE_GPUS_ENV} declares fake ones, e.g. {FAKE_GPUS_ENV}=8000000000,8000000000)"
        )
    mode = "cuda" if args.navigator_server == "auto" else args.navigator_server
    slots = {v: _slot(navigator, v, mode, gpus[0]) for v in variants}
    counts = args.gpu_counts or default_counts(len(gpus))
    if counts[-1] > len(gpus):
        raise InputError(f"--gpu-counts {','.join(map(str, counts))}: only {len(gpus)} GPUs to use")
    episodes = args.episodes or 2 * counts[-1] * args.workers
    base = dict(
        navigator=navigator,
        workers=args.workers,
        rerun=args.rerun,
        navigator_server=mode,
        max_steps=args.max_steps,
    )
    with _run_folder(args.out) as out:
        root = Path(out)
        first = checked_spec(**base, episodes=episodes, out=str(root / "check"))
        check_start(first)  # the dataset, the navigator and the variants, in one line where wrong
        ids = [e.episode_id for e in load_episodes(first.dataset)][:episodes]
        runs = []
        for variant in variants:
            built = None
            if not is_dense(variant):
                built = root / "built" / file_stem(variant)
                _in_process(
                    _build_variant, navigator, variant, str(built), first.frame_size_px, slots[variant]
                )
            for k in counts:
                runs.append(_count_run(base, variant, ids, gpus[:k], root, built))
                _print_run(runs[-1])
    efficiency = {
        v: scaling_efficiency({r["gpu_count"]: r["episodes_per_hour"] for r in runs if r["variant"] == v})
        for v in variants
    }
    for v, by_count in efficiency.items():
        print(f"{v}: scaling efficiency " + ", ".join(f"{k} GPUs {e:.0%}" for k, e in by_count.items()))
    figures = {
        "model": args.model,
        "navigator": navigator,
        "variants": list(variants),
        "gpus": list(gpus),
        "gpu_counts": list(counts),
        "episodes_per_variant": len(ids),
        "workers_per_gpu": args.workers,
        "errors": sum(r["errors"] for r in runs),
        "runs": runs,
        "scaling_efficiency": {v: e[counts[-1]] for v, e in efficiency.items()},
        "scaling_efficiency_by_count": {v: {str(k): x for k, x in e.items()} for v, e in efficiency.items()},
        "target_scaling_efficiency": TARGET_SCALING_EFFICIENCY,
    }
    print(json.dumps(figures))
    return figures


if __name__ == "__main__":
    from bench.entry import run_main

    run_main(main, "bench.study_throughput")
