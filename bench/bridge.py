"""vla_bridge speed: the text parser, the oracle, the HF adapter (single vs batched generation on a tiny
LLaVA), and the round trip of both remote protocols on loopback. Prints figures and a final JSON line.

    python -m bench.bridge [--quick]

`--quick` times fewer calls of each (a smoke run; its figures are noisier).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from bench.entry import description
from vla_bridge.actions import parse_action
from vla_bridge.baselines import ForwardOnlyNavigator
from vla_bridge.hf import HFNavigator
from vla_bridge.llava_builder import build_llava
from vla_bridge.observation import Observation, PrivilegedState
from vla_bridge.oracle import OracleNavigator
from vla_bridge.remote.http_client import HTTPNavigator
from vla_bridge.remote.http_server import BackgroundHTTPServer
from vla_bridge.remote.navila_tcp import NavilaTCPNavigator, NavilaTCPServer

#: timed calls of each part, (full run, --quick)
CALLS = {"parse": (2000, 100), "oracle": (200, 20), "hf": (5, 1), "hf_batch": (3, 1), "remote": (30, 5)}
CLIENTS = 8


def per_call_ms(fn, n: int) -> float:
    start = time.perf_counter()
    for _ in range(n):
        fn()
    return 1000 * (time.perf_counter() - start) / n


def frames(n: int, shape=(224, 224, 3)) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(0)
    return tuple(rng.integers(0, 256, shape, dtype=np.uint8) for _ in range(n))


def bench_parser(calls: dict[str, int]) -> dict:
    texts = ["The next action is turn left 30 degrees.", "move forward move forward " * 50, "下一步" * 20]
    per_call = per_call_ms(lambda: [parse_action(t) for t in texts], calls["parse"])
    return {"parse_us": 1000 * per_call / len(texts)}


def bench_oracle(calls: dict[str, int]) -> dict:
    from scenes import load_dataset

    dataset = load_dataset("builtin", "val_unseen")
    episode = dataset.episodes[0]
    field = dataset.scene(episode.scene_id).grid.geodesic_field(np.asarray(episode.goal.position)[:2])
    state = PrivilegedState(episode.start_position, episode.start_yaw_rad, episode.goal.position, 3.0, field)
    observation = Observation(frames(1, (8, 8, 3)), episode.instruction, 0.0, state)
    oracle = OracleNavigator()
    return {"oracle_query_ms": per_call_ms(lambda: oracle.act(observation), calls["oracle"])}


def bench_hf(path, calls: dict[str, int]) -> dict:
    nav = HFNavigator(path, max_new_tokens=12)
    observations = [Observation(frames(1 + i), f"walk to room {i}", 0.0) for i in range(8)]
    nav.act(observations[0])  # warm-up
    out = {"hf_act_ms": per_call_ms(lambda: nav.act(observations[7]), calls["hf"])}
    for batch in (4, 8):
        ms = per_call_ms(lambda b=batch: nav.act_batch(observations[:b]), calls["hf_batch"])
        out[f"hf_act_batch{batch}_ms_per_obs"] = ms / batch
    return out


def bench_remote(calls: dict[str, int]) -> dict:
    observation = Observation(frames(8), "The next action is move forward 50 cm", 0.0)
    out = {}
    with BackgroundHTTPServer(ForwardOnlyNavigator()) as server, HTTPNavigator(server.url) as client:
        client.act(observation)
        n = calls["remote"]
        out["http_round_trip_ms"] = per_call_ms(lambda: client.act(observation), n)
        clients = [HTTPNavigator(server.url) for _ in range(CLIENTS)]
        start = time.perf_counter()
        with ThreadPoolExecutor(CLIENTS) as pool:
            list(pool.map(lambda c: [c.act(observation) for _ in range(max(1, n // 6))], clients))
        queries = CLIENTS * max(1, n // 6)
        out[f"http_{CLIENTS}_clients_queries_per_s"] = queries / (time.perf_counter() - start)
        for c in clients:
            c.close()
    with NavilaTCPServer(ForwardOnlyNavigator(), port=0) as server:
        client = NavilaTCPNavigator("127.0.0.1", server.port)
        client.act(observation)
        out["navila_tcp_round_trip_ms"] = per_call_ms(lambda: client.act(observation), n)
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=description(__doc__))
    parser.add_argument("--quick", action="store_true", help="time fewer calls of each (noisier figures)")
    args = parser.parse_args(argv)
    calls = {part: counts[args.quick] for part, counts in CALLS.items()}
    figures = bench_parser(calls)
    figures |= bench_oracle(calls)
    with tempfile.TemporaryDirectory() as tmp:
        figures |= bench_hf(build_llava(tmp), calls)
    figures |= bench_remote(calls)
    for name, value in figures.items():
        print(f"{name:36s} {value:10.3f}")
    print(
        json.dumps({"bench": "bridge", "quick": args.quick, **{k: round(v, 4) for k, v in figures.items()}})
    )


if __name__ == "__main__":
    from bench.entry import run_main

    run_main(main, "bench.bridge")
