"""Every benchmark runs as a user starts it, `python -m bench.NAME`, in its quickest form
(docs/benchmarks.md), and ends with the JSON line its readers rely on: a benchmark whose entry point
breaks fails here, not when someone next measures with it."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
BENCH_TIMEOUT_S = 600

#: module[:form] -> (its quickest flags, keys its final JSON line must have); {tmp} is the test's own folder
QUICKEST = {
    "bench.reference": (
        ["--queries", "1"],
        {"bench", "threads", "queries", "rows"},
    ),
    "bench.teacher": (
        ["--scenes", "1"],
        {"oracle", "teacher"},
    ),
    "bench.scenes": (
        ["--triangles", "20000", "--usd-triangles", "20000"],
        {
            "triangles",
            "convert_seconds",
            "cache_load_seconds",
            "spec_compile_seconds",
            "collision_boxes",
            "floor_boxes",
            "free_cells",
            "usd_triangles",
            "usd_convert_seconds",
            "usd_cache_load_seconds",
            "usd_free_cells",
        },
    ),
    "bench.episodes": (
        ["--episodes", "1", "--workers", "1", "--rerun", "off", "--frame-sizes", "64"],
        {
            "episodes",
            "errors",
            "wall_s",
            "episodes_per_hour",
            "success_rate",
            "episode_loop_s",
            "physics_s",
            "controller_s",
            "render_s",
            "navigator_s",
            "recording_s",
            "world_s",
            "overhead_s",
            "render_ms_per_frame",
        },
    ),
    "bench.locomotion": (
        ["--quick"],
        {
            "forward_distance_m",
            "turn_angle_deg",
            "stand_drift_m",
            "random_falls",
            "transition_falls",
            "wall_falls",
            "policy_step_us",
            "realtime_factor",
            "bars_met",
            "quick",
        },
    ),
    "bench.bridge": (
        ["--quick"],
        {
            "bench",
            "quick",
            "parse_us",
            "oracle_query_ms",
            "hf_act_ms",
            "hf_act_batch4_ms_per_obs",
            "hf_act_batch8_ms_per_obs",
            "http_round_trip_ms",
            "http_8_clients_queries_per_s",
            "navila_tcp_round_trip_ms",
        },
    ),
    "bench.compress": (
        ["--device", "cpu", "--quick"],
        {
            "by_kernel",
            "kernel",
            "prefill_ratio",
            "decode_ratio",
            "memory_ratio",
            "memory_ratio_int8",
            "sparse_prefill_ratio",
            "prime_seconds_exact",
            "prime_seconds_randomized",
            "randomized_errors",
        },
    ),
    "bench.quant": (["--quick"], {"device", "dtype", "ratios", "shape", "threads", "timings"}),
    "bench.video": (["--durations", "5", "--camera-px", "384"], {"camera_px", "episodes", "load_average"}),
    "bench.fidelity_cost": (
        ["--episodes", "1", "--workers", "1", "--variants", "dense,magnitude-2:4", "--max-steps", "40"],
        {"episodes_s", "fidelity_stage_s", "ratio", "replayed_queries", "stage_errors"},
    ),
    "bench.latency_sweep": (
        ["--navigator", "forward", "--variants", "dense", "--latencies", "0,200", "--episodes", "1"]
        + ["--workers", "1", "--max-steps", "50", "--out", "{tmp}/sweep"],
        {"navigator", "while_thinking", "episodes", "latencies_ms", "variants", "plot"},
    ),
    "bench.study_throughput": (
        ["--episodes", "1", "--workers", "1", "--variants", "dense", "--navigator-server", "off"]
        + ["--rerun", "off"],
        {
            "variants",
            "episodes",
            "errors",
            "wall_s",
            "episodes_per_hour",
            "full_study_s",
            "variant_span_s",
            "success_rate",
            "navigator_s",
            "overhead_s",
            "gpu_util_mean_pct",
        },
    ),
    # the GPU scaling study's process layout on two fake GPUs (FORM_ENV), a tiny model on the CPU
    "bench.study_throughput:llava-tiny-shaped": (
        ["--model", "llava-tiny-shaped", "--variants", "dense", "--episodes", "2", "--workers", "1"]
        + ["--gpu-counts", "2", "--max-steps", "10", "--rerun", "off"],
        {"gpu_counts", "runs", "scaling_efficiency", "scaling_efficiency_by_count", "errors"},
    ),
}
#: a form's environment beyond the test's own
FORM_ENV = {"bench.study_throughput:llava-tiny-shaped": {"LEGNAV_FAKE_GPUS": "8000000000,8000000000"}}
#: the ones that take over about 15 s on the 2-core CI box
SLOW = {
    "bench.bridge",
    "bench.compress",
    "bench.fidelity_cost",
    "bench.study_throughput",
    "bench.study_throughput:llava-tiny-shaped",
}


def run_bench(module: str, argv: list[str], cwd: Path, extra_env: dict | None = None) -> dict:
    """`python -m MODULE ARGV` from the repository's root (bench is not installed); its final JSON line."""
    env = {**os.environ, "PYTHONPATH": str(REPO), "LEGNAV_CACHE": str(cwd / "cache"), **(extra_env or {})}
    env.pop("NAVSIM_DEBUG", None)
    result = subprocess.run(
        [sys.executable, "-m", module, *(a.replace("{tmp}", str(cwd)) for a in argv)],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=BENCH_TIMEOUT_S,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    assert "Traceback" not in result.stderr, result.stderr[-3000:]
    return json.loads(result.stdout.strip().splitlines()[-1])


def test_every_benchmark_module_has_a_quickest_form():
    modules = {f"bench.{p.stem}" for p in (REPO / "bench").glob("*.py")} - {"bench.__init__", "bench.entry"}
    assert modules == {form.partition(":")[0] for form in QUICKEST}


@pytest.mark.parametrize(
    "form",
    [pytest.param(m, marks=pytest.mark.slow) if m in SLOW else m for m in QUICKEST],
)
def test_benchmark_runs_as_python_m_and_ends_with_its_json_line(form, tmp_path):
    argv, keys = QUICKEST[form]
    figures = run_bench(form.partition(":")[0], argv, tmp_path, FORM_ENV.get(form))
    assert keys <= set(figures), keys - set(figures)
    assert figures.get("errors", 0) == 0, "an episode of the benchmark's run ended in an error"
