"""Navigator spec strings."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

import vla_bridge
from vla_bridge.baselines import ForwardOnlyNavigator, RandomNavigator
from vla_bridge.errors import NavigatorSpecError
from vla_bridge.hf import HFNavigator
from vla_bridge.llava_builder import build_llava
from vla_bridge.oracle import OracleNavigator
from vla_bridge.remote.http_client import HTTPNavigator
from vla_bridge.remote.navila_tcp import NavilaTCPNavigator
from vla_bridge.remote.serve import serve
from vla_bridge.specs import TOKEN_ENV, make_navigator
from vla_bridge.teacher import PursuitTeacher


def test_model_free_specs():
    oracle = make_navigator("oracle", stop_distance_m=0.5)
    assert isinstance(oracle, OracleNavigator) and oracle.config.stop_distance_m == 0.5
    teacher = make_navigator("teacher", carrot_m=0.5)
    assert isinstance(teacher, PursuitTeacher) and teacher.config.carrot_m == 0.5
    assert make_navigator("forward").action.amount == 25
    assert make_navigator("forward:75").action.amount == 75
    assert isinstance(make_navigator(" forward "), ForwardOnlyNavigator)
    assert make_navigator("random").seed == 0
    random = make_navigator("random:42")
    assert isinstance(random, RandomNavigator) and random.seed == 42


def test_package_exports_make_navigator():
    assert vla_bridge.make_navigator is make_navigator


def test_hf_spec_loads_a_local_checkpoint(tmp_path):
    path = build_llava(tmp_path / "tiny")
    navigator = make_navigator(f"hf:{path}", max_new_tokens=4)
    assert isinstance(navigator, HFNavigator) and navigator.max_new_tokens == 4


def test_remote_specs(monkeypatch):
    monkeypatch.setenv(TOKEN_ENV, "from-env")
    http = make_navigator("http://127.0.0.1:8765", read_timeout_s=3.0)
    assert isinstance(http, HTTPNavigator) and http.url == "http://127.0.0.1:8765"
    assert http._client.headers["authorization"] == "Bearer from-env"
    assert make_navigator("http://127.0.0.1:8765", token="t")._client.headers["authorization"] == "Bearer t"
    tcp = make_navigator("navila-tcp://localhost:54321")
    assert isinstance(tcp, NavilaTCPNavigator) and (tcp.host, tcp.port) == ("localhost", 54321)


@pytest.mark.parametrize(
    ("spec", "named"),
    [
        ("", "empty navigator spec"),
        ("orcale", "unknown navigator 'orcale'"),
        ("random:abc", "seed 'abc' is not an integer"),
        ("forward:far", "forward step (cm) 'far' is not an integer"),
        ("hf:", "missing PATH"),
        ("hf:/no/such/checkpoint", "/no/such/checkpoint is not a directory"),
        ("http://127.0.0.1", "missing PORT"),
        ("http://:80", "missing HOST"),
        ("http://127.0.0.1:http", "Port could not be cast"),
        ("http://127.0.0.1:80/act", "unexpected path '/act'"),
        ("navila-tcp://gpu-box", "missing PORT"),
        ("oracle:x", "oracle takes no argument; write 'oracle'"),
    ],
)
def test_bad_specs_name_the_bad_part(spec, named):
    with pytest.raises(NavigatorSpecError) as caught:
        make_navigator(spec)
    assert named in str(caught.value)


def test_unknown_option_names_itself():
    with pytest.raises(NavigatorSpecError, match="stop_distance"):
        make_navigator("random:1", stop_distance=1.0)
    with pytest.raises(NavigatorSpecError, match="bad options"):
        make_navigator("oracle", stop_radius_m=1.0)


def test_reference_spec_fails_clearly_when_the_checkpoint_is_missing(monkeypatch, tmp_path):
    monkeypatch.setattr("vla_bridge.reference.checkpoint_path", lambda: tmp_path / "absent")
    with pytest.raises(NavigatorSpecError, match="no reference checkpoint at"):
        make_navigator("reference")


def test_reference_spec_loads_the_shipped_checkpoint_folder(monkeypatch, tmp_path):
    path = build_llava(tmp_path / "reference")
    monkeypatch.setattr("vla_bridge.reference.checkpoint_path", lambda: path)
    assert make_navigator("reference").path == path


def test_making_the_reference_navigator_leaves_the_gl_backend_alone():
    """Importing vla_bridge (the reference VLA included) chooses no OpenGL backend: entry points do."""
    code = (
        "import os, sys\n"
        "from vla_bridge.specs import make_navigator\n"
        "make_navigator('reference')\n"
        "print([k for k in ('MUJOCO_GL', 'PYOPENGL_PLATFORM') if k in os.environ], 'mujoco' in sys.modules)"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["[]", "False"]


def test_serve_refuses_the_oracle_and_bad_protocols():
    with pytest.raises(NavigatorSpecError, match="privileged"):
        serve("oracle")
    with pytest.raises(ValueError, match="protocol"):
        serve("forward", protocol="grpc")
    with pytest.raises(ValueError, match="needs a bearer token"):
        serve("forward", host="0.0.0.0")
