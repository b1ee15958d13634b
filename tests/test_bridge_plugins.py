"""Plugin navigators: `py:MODULE:FACTORY[?K=V]` specs and `legnav.navigators` entry points, their errors,
compression of a plugin's own torch model, and the service's allow-list."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

import navsim  # noqa: F401  (headless GL before mujoco loads)
from navsim.engine.episode import LoopConfig
from navsim.run import variants
from navsim.run.results import EPISODES_FILE, read_episodes
from navsim.run.runner import run_eval
from navsim.run.spec import EvalSpec
from navsim.service.config import ServiceConfig
from navsim.service.spec import RunRequest, SpecRejected, to_eval_spec
from tests.plugin_navigator import ACTIONS, TinyVilaNavigator, build
from vla_bridge.compress import CompressedLinear
from vla_bridge.errors import NavigatorSpecError
from vla_bridge.observation import Observation
from vla_bridge.specs import PLUGIN_GROUP, make_navigator, preferred_frame_size_px, spec_options

SPEC = "py:tests.plugin_navigator:build"


def observation(n_frames: int = 3) -> Observation:
    rng = np.random.default_rng(0)
    frames = tuple(rng.integers(0, 256, (16, 16, 3), dtype=np.uint8) for _ in range(n_frames))
    return Observation(frames, "go to the kitchen", 1.0)


def install_entry_point(root: Path, name: str, target: str) -> None:
    """A dist-info folder as pip would write it, holding only the entry point."""
    dist = root / "legnav_test_plugin-0.1.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: legnav-test-plugin\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text(f"[{PLUGIN_GROUP}]\n{name} = {target}\n")


def test_py_spec_builds_the_factorys_navigator_with_its_options():
    navigator = make_navigator(f"{SPEC}?width=8&seed=3")
    assert isinstance(navigator, TinyVilaNavigator)
    assert navigator.model.llm.layers[0].up.in_features == 8
    assert navigator.act(observation()) in ACTIONS
    assert make_navigator(SPEC, width=12).model.llm.layers[0].up.in_features == 12


def test_entry_point_spec(tmp_path, monkeypatch):
    install_entry_point(tmp_path, "tiny-vila", "tests.plugin_navigator:build")
    monkeypatch.syspath_prepend(str(tmp_path))
    navigator = make_navigator("plugin:tiny-vila?width=8")
    assert isinstance(navigator, TinyVilaNavigator)
    assert navigator.model.llm.layers[0].up.in_features == 8
    with pytest.raises(NavigatorSpecError, match=r"no entry point 'tiny-vla' .* installed: .*tiny-vila"):
        make_navigator("plugin:tiny-vla")
    assert preferred_frame_size_px("plugin:tiny-vila?width=8") == build.preferred_frame_size_px
    assert preferred_frame_size_px("plugin:tiny-vla") is None, "the run's start checks name it"


def _unannotated(a, b, c, d, e, f):
    return None


def _annotated(steps: int, scale: float, fast: bool, name: str, size: int | str, path: Path):
    return None


def test_options_without_annotations_are_typed_by_their_text():
    assert spec_options("s", "a=1&b=0.5&c=true&d=false&e=cpu&f=", _unannotated) == {
        "a": 1,
        "b": 0.5,
        "c": True,
        "d": False,
        "e": "cpu",
        "f": "",
    }
    with pytest.raises(NavigatorSpecError, match="K=V"):
        spec_options("s", "width", _unannotated)


def test_options_are_converted_by_the_factorys_annotations():
    options = spec_options("s", "steps=3&scale=2&fast=false&name=12&size=7&path=5", _annotated)
    assert options == {"steps": 3, "scale": 2.0, "fast": False, "name": "12", "size": "7", "path": "5"}
    assert type(options["scale"]) is float


@pytest.mark.parametrize(
    ("query", "says"),
    [
        ("steps=abc", "option steps='abc' is not int"),
        ("steps=1.5", "option steps='1.5' is not int"),
        ("scale=fast", "option scale='fast' is not float"),
        ("fast=yes", "option fast='yes' is not true/false"),
    ],
)
def test_a_bad_option_value_is_refused_naming_the_option(query, says):
    with pytest.raises(NavigatorSpecError, match=re.escape(says)):
        spec_options("s", query, _annotated)


def test_a_plugins_bad_option_is_refused_when_the_spec_is_read():
    with pytest.raises(NavigatorSpecError, match=re.escape("option width='abc' is not int")):
        make_navigator("py:tests.plugin_navigator:build?width=abc")


@pytest.mark.parametrize(
    ("spec", "named"),
    [
        ("py:", "expected py:MODULE:FACTORY or plugin:NAME"),
        ("py:tests.plugin_navigator", "expected py:MODULE:FACTORY"),
        ("py:no_such_lab.navigators:build", "cannot import module 'no_such_lab.navigators'"),
        ("py:tests.plugin_navigator:nothing", "has no callable 'nothing'"),
        ("py:tests.plugin_navigator:ACTIONS", "has no callable 'ACTIONS'"),
        ("py:tests.plugin_navigator:not_a_navigator", "returned a str, not a vla_bridge.navigator.Navigator"),
        ("py:tests.plugin_navigator:build?depth=3", r"bad options \['depth'\] for this plugin"),
    ],
)
def test_plugin_spec_errors_name_the_problem(spec, named):
    with pytest.raises(NavigatorSpecError, match=named):
        make_navigator(spec)


def test_service_allows_only_the_plugins_listed_at_its_start(tmp_path):
    allowed = ServiceConfig(runs_dir=tmp_path, plugin_navigators=(SPEC,))
    assert to_eval_spec(RunRequest(navigator=SPEC), allowed, tmp_path / "run").navigator == SPEC
    for spec in (f"{SPEC}?width=8", "py:os:system", "plugin:tiny-vila"):
        with pytest.raises(SpecRejected, match="the remote and plugin navigators it lists"):
            to_eval_spec(RunRequest(navigator=spec), allowed, tmp_path / "run")
    opened = ServiceConfig(runs_dir=tmp_path, navigators=("oracle", "py", "plugin"))
    with pytest.raises(SpecRejected, match="plugin navigator"):
        to_eval_spec(RunRequest(navigator=SPEC), opened, tmp_path / "run")


def test_a_plugin_runs_and_is_compressed_like_any_other(tmp_path, monkeypatch):
    monkeypatch.setattr(variants, "CALIBRATION_EPISODES", 2)
    spec = EvalSpec(
        navigator=SPEC,
        variants=("dense", "wanda-2:4@language+gluestick-16"),
        episodes=1,
        rerun="off",
        loop=LoopConfig(max_steps=5),
        out=str(tmp_path / "run"),
    )
    assert spec.frame_size_px == build.preferred_frame_size_px, "the size the factory states"
    summary = run_eval(spec)
    assert summary.errors == 0 and set(summary.variants) == set(spec.variants)
    records = read_episodes(tmp_path / "run" / EPISODES_FILE).records
    assert sorted(r["variant"] for r in records) == sorted(spec.variants)
    (card_path,) = (tmp_path / "run" / variants.VARIANTS_DIR).glob("*.json")
    card = json.loads(card_path.read_text())
    assert card["family"] == "vila"
    assert card["preset_linears"] == {"full": 9, "language": 4, "vision": 3, "projector": 2}
    assert sorted(card["layers"]) == [f"llm.layers.{i}.{p}" for i in range(2) for p in ("down", "up")]
    assert all(spec["rank"] == 16 for spec in card["layers"].values())
    loaded = variants.load_navigator(SPEC, str(card_path.with_suffix(".safetensors")))
    assert isinstance(loaded.model.llm.layers[0].up, CompressedLinear)
    assert loaded.act(observation()) in ACTIONS
