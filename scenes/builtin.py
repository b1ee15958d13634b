"""The built-in dataset: procedural apartments named by seed, and its recipe.

The package ships the recipe and the episode files of val_seen, val_unseen (R2R style) and rxr_val_unseen
(RxR style: paths twice as long through several rooms, guide-like English instructions with word timings)
in scenes/data/builtin/; scenes themselves are rebuilt from their seeds on demand. Regenerate the files with
`python -m scenes.builtin` after changing the generator (and bump GENERATOR_VERSION).
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

from scenes.apartment import GENERATOR_VERSION, generate_apartment
from scenes.episode import Episode
from scenes.episodes_gen import R2R_STYLE, RXR_STYLE, generate_episodes
from scenes.scene import Scene, apartment_scene
from scenes.vlnce import write_episodes

BUILTIN_DIR = Path(__file__).parent / "data" / "builtin"
RECIPE_PATH = BUILTIN_DIR / "recipe.json"
EPISODES_PER_SCENE = 10
N_VAL_SCENES = 20
#: train (and val_seen) scenes come from seeds below this; val_unseen scenes from seeds at or above
VAL_UNSEEN_SEED_START = 1_000_000
#: the built-in RxR-style split; its scenes are the first RXR_SCENES apartments from RXR_SEED_START on
#: (unseen in training) that hold RXR_EPISODES_PER_SCENE of its long paths
RXR_SPLIT = "rxr_val_unseen"
RXR_SEED_START = 2_000_000
RXR_SCENES = 10
RXR_EPISODES_PER_SCENE = 4
#: the apartments tried for RxR_SPLIT before giving up (about one in three holds its paths)
RXR_SEEDS_TRIED = 200
#: mixed into every episode seed so that splits never share a random stream
SPLIT_TAGS = {"train": 1, "val_seen": 2, "val_unseen": 3, RXR_SPLIT: 4}
SPLIT_STYLES = {RXR_SPLIT: RXR_STYLE}
_SCENE_ID = re.compile(r"^apt_(\d{7})$")


def recipe(rxr_scene_seeds: list[int]) -> dict:
    """The built-in splits' recipe; RxR's scene seeds are those rxr_episodes found (the shipped
    recipe.json has them)."""
    return {
        "generator_version": GENERATOR_VERSION,
        "episodes_per_scene": EPISODES_PER_SCENE,
        "convention": "habitat",
        "splits": {
            "val_seen": {"scene_seeds": list(range(N_VAL_SCENES)), "episode_seed": 0},
            "val_unseen": {
                "scene_seeds": list(range(VAL_UNSEEN_SEED_START, VAL_UNSEEN_SEED_START + N_VAL_SCENES)),
                "episode_seed": 0,
            },
            RXR_SPLIT: {
                "scene_seeds": rxr_scene_seeds,
                "episode_seed": 0,
                "episodes_per_scene": RXR_EPISODES_PER_SCENE,
                "style": "rxr: 14.5-30 m through 3 or more rooms, en-US instructions of 60-150 words, timed",
            },
        },
        "train": {
            "scene_seeds": f"0, 1, 2, ... < {VAL_UNSEEN_SEED_START}; val_seen uses the first {N_VAL_SCENES}",
            "build": "scenes.build_train_split(n_episodes, seed)",
        },
    }


def seed_of(scene_id: str) -> int | None:
    m = _SCENE_ID.match(scene_id)
    return int(m.group(1)) if m else None


def check_scene_id(scene_id: str) -> str | None:
    """Why a scene id is not a built-in apartment (None when it is)."""
    if seed_of(scene_id) is None:
        return f"unknown scene {scene_id!r}: not a procedural apartment id (apt_NNNNNNN)"
    return None


def builtin_scene(scene_id: str, cache_dir: Path | None) -> Scene:
    seed = seed_of(scene_id)
    if seed is None:
        raise KeyError(check_scene_id(scene_id))
    return apartment_scene(generate_apartment(seed), cache_dir)


def _scene_episodes(split: str, seed: int, episode_seed: int, per_scene: int, first_id: int) -> list[Episode]:
    scene = apartment_scene(generate_apartment(seed), None)
    style = SPLIT_STYLES.get(split, R2R_STYLE)
    return generate_episodes(scene, per_scene, (SPLIT_TAGS[split], episode_seed, seed), first_id, style)


def split_episodes(split: str, scene_seeds: list[int], episode_seed: int, per_scene: int) -> list[Episode]:
    """Episodes of `split` over the given scenes, ids numbered from 1 through the split."""
    episodes: list[Episode] = []
    for seed in scene_seeds:
        episodes += _scene_episodes(split, seed, episode_seed, per_scene, len(episodes) + 1)
    return episodes


def rxr_episodes(episode_seed: int = 0) -> tuple[list[int], list[Episode]]:
    """RXR_SPLIT's scene seeds and episodes: apartments from RXR_SEED_START on, those too small for
    RXR_EPISODES_PER_SCENE of its paths skipped, until RXR_SCENES are found."""
    seeds: list[int] = []
    episodes: list[Episode] = []
    for seed in range(RXR_SEED_START, RXR_SEED_START + RXR_SEEDS_TRIED):
        try:
            found = _scene_episodes(RXR_SPLIT, seed, episode_seed, RXR_EPISODES_PER_SCENE, len(episodes) + 1)
        except ValueError:  # too small for its long paths
            continue
        seeds.append(seed)
        episodes += found
        if len(seeds) == RXR_SCENES:
            return seeds, episodes
    raise ValueError(f"{RXR_SPLIT}: only {len(seeds)} of {RXR_SCENES} apartments hold its paths")


def write_builtin(out_dir: Path = BUILTIN_DIR) -> list[Path]:
    rxr_seeds, rxr = rxr_episodes()
    rec = recipe(rxr_seeds)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = [out_dir / "recipe.json"]
    paths[0].write_text(json.dumps(rec, indent=1) + "\n")
    for split, spec in rec["splits"].items():
        eps = (
            rxr
            if split == RXR_SPLIT
            else split_episodes(split, spec["scene_seeds"], spec["episode_seed"], rec["episodes_per_scene"])
        )
        paths.append(write_episodes(out_dir / f"{split}.json.gz", eps, rec["convention"]))
    return paths


def main(argv: list[str] | None = None) -> None:
    """Rewrite the shipped recipe and episode files (after a generator change)."""
    parser = argparse.ArgumentParser(
        prog="python -m scenes.builtin",
        description=f"Regenerate the built-in dataset's recipe and episode files in {BUILTIN_DIR}.",
    )
    parser.parse_args(argv)
    for p in write_builtin():
        print(p)


if __name__ == "__main__":
    main()
