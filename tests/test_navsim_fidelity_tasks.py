"""The fidelity stage's task list: a replay of each episode dense finished, a floor run of the first ones,
replays first (the long tasks), so that the workers end together on short ones."""

from navsim.run import runner
from navsim.run.replay import ReplayTask, replay_key
from navsim.run.results import STATUS_ERROR, STATUS_OK, RunStore, episode_key
from navsim.run.sources import load_episodes
from navsim.run.spec import EvalSpec
from navsim.run.task import EpisodeTask


def _dense_record(episode_id: str, status: str = STATUS_OK) -> dict:
    return {
        "key": episode_key("dense", episode_id),
        "variant": "dense",
        "episode_id": episode_id,
        "status": status,
        "result": {"episode_id": episode_id},
    }


def test_replays_come_before_floor_runs_and_dense_s_failures_get_neither(tmp_path, monkeypatch):
    monkeypatch.setattr(runner, "FLOOR_EPISODES", 2)
    spec = EvalSpec(navigator="oracle", variants=("dense", "magnitude-2:4"), out=str(tmp_path), rerun="off")
    chosen = load_episodes(spec.dataset)[:4]
    store = RunStore(spec.out)
    store.open(spec.identity())
    failed = chosen[1].episode_id
    for episode in chosen:
        status = STATUS_ERROR if episode.episode_id == failed else STATUS_OK
        store.append(_dense_record(episode.episode_id, status))
    weights = {"dense": None, "magnitude-2:4": str(tmp_path / "magnitude.safetensors")}
    tasks = runner._fidelity_tasks(spec, store, weights, chosen)
    kinds = [type(t) for t in tasks]
    ok = [e.episode_id for e in chosen if e.episode_id != failed]
    assert kinds == [ReplayTask] * 3 + [EpisodeTask]
    assert [t.key for t in tasks] == [*map(replay_key, ok), runner.floor_key(chosen[0].episode_id)]
    assert tasks[0].variants == (("magnitude-2:4", weights["magnitude-2:4"]),)
