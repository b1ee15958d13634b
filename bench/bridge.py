"""vla_bridge speed: the text parser, the oracle, the HF adapter (single vs batched generation on a tiny
LLaVA), and the round trip of both remote protocols on loopback. Prints figures and a final JSON line.

    python -m bench.bridge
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


def per_call_ms(fn, n: int) -> float:
    start = time.perf_counter()
    for _ in range(n):
        fn()
    return 1000 * (time.perf_counter() - start) / n


def frames(n: int, shape=(224, 224, 3)) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(0)
    return tuple(rng.integers(0, 256, shape, dtype=np.uint8) for _ in range(n))


def bench_parser() -> dict:
    texts = ["The next action is turn left 30 degrees.", "move forward move forward " * 50, "下一步" * 20]
    return {"parse_us": 1000 * per_call_ms(lambda: [parse_action(t) for t in texts], 2000) / len(texts)}


def bench_oracle() -> dict:
    from scenes import load_dataset

    dataset = load_dataset("builtin", "val_unseen")
    episode = dataset.episodes[0]
    field = dataset.scene(episode.scene_id).grid.geodesic_field(np.asarray(episode.goal.position)[:2])
    state = PrivilegedState(episode.start_position, episode.start_yaw_rad, episode.goal.position, 3.0, field)
    observation = Observation(frames(1, (8, 8, 3)), episode.instruction, 0.0, state)
    oracle = OracleNavigator()
    return {"oracle_query_ms": per_call_ms(lambda: oracle.act(observation), 200)}


def bench_hf(path) -> dict:
    nav = HFNavigator(path, max_new_tokens=12)
    observations = [Observation(frames(1 + i), f"walk to room {i}", 0.0) for i in range(8)]
    nav.act(observations[0])  # warm-up
    out = {"hf_act_ms": per_call_ms(lambda: nav.act(observations[7]), 5)}
    for batch in (4, 8):
        ms = per_call_ms(lambda b=batch: nav.act_batch(observations[:b]), 3)
        out[f"hf_act_batch{batch}_ms_per_obs"] = ms / batch
    return out


def bench_remote() -> dict:
    observation = Observation(frames(8), "The next action is move forward 50 cm", 0.0)
    out = {}
    with BackgroundHTTPServer(ForwardOnlyNavigator()) as server, HTTPNavigator(server.url) as client:
        client.act(observation)
        out["http_round_trip_ms"] = per_call_ms(lambda: client.act(observation), 30)
        clients = [HTTPNavigator(server.url) for _ in range(8)]
        start = time.perf_counter()
        with ThreadPoolExecutor(8) as pool:
            list(pool.map(lambda c: [c.act(observation) for _ in range(5)], clients))
        out["http_8_clients_queries_per_s"] = 40 / (time.perf_counter() - start)
        for c in clients:
            c.close()
    with NavilaTCPServer(ForwardOnlyNavigator(), port=0) as server:
        client = NavilaTCPNavigator("127.0.0.1", server.port)
        client.act(observation)
        out["navila_tcp_round_trip_ms"] = per_call_ms(lambda: client.act(observation), 30)
    return out


def main(argv: list[str] | None = None) -> None:
    argparse.ArgumentParser(description=description(__doc__)).parse_args(argv)  # --help, nothing else
    figures = bench_parser()
    figures |= bench_oracle()
    with tempfile.TemporaryDirectory() as tmp:
        figures |= bench_hf(build_llava(tmp))
    figures |= bench_remote()
    for name, value in figures.items():
        print(f"{name:36s} {value:10.3f}")
    print(json.dumps({"bench": "bridge", **{k: round(v, 4) for k, v in figures.items()}}))


if __name__ == "__main__":
    from bench.entry import run_main

    run_main(main, "bench.bridge")
