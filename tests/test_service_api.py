"""The evaluation service's API on a real loopback server: validation, authorisation, limits, paths.
These run no episodes (the service is started with --max-jobs 0, so submitted runs only queue)."""

from __future__ import annotations

import io
import json
import os
import re
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import av
import pytest

from navsim.service.app import MAX_PAGE
from navsim.service.config import InsecureBindError, ServiceConfig
from navsim.service.jobs import JobStore
from navsim.service.videos import VideoWriter, VideoWriterCrashed
from tests.service_helpers import Service

TOKEN = "s3cret-token"
ONE_EPISODE = {
    "coordinate_convention": "habitat",
    "episodes": [
        {
            "episode_id": 1,
            "scene_id": "apt_1000000",
            "start_position": [0, 0, 0],
            "start_rotation": [0, 0, 0, 1],
            "goals": [{"position": [1, 0, 0]}],
            "instruction": {"instruction_text": "go"},
            "reference_path": [[0, 0, 0], [1, 0, 0]],
            "info": {"geodesic_distance": 1.0},
        }
    ],
}
BAD_DATASETS = {
    "bad.json": "{bad",
    "list.json": "[]",
    "count.json": '{"episodes": 5}',
    "garbage.json.gz": "x",
}
BAD_VISION_CONFIG = {"model_type": "llava", "vision_config": {"image_size": "big"}}


@pytest.fixture(scope="module")
def service(tmp_path_factory):
    root = tmp_path_factory.mktemp("service")
    data, models = root / "datasets", root / "models"
    data.mkdir()
    (data / "episodes.json").write_text(json.dumps(ONE_EPISODE))
    (root / "outside.json").write_text(json.dumps(ONE_EPISODE))
    for name, text in BAD_DATASETS.items():
        (data / name).write_text(text)
    (models / "no-config").mkdir(parents=True)
    (models / "bad-config").mkdir()
    (models / "bad-config" / "config.json").write_text(json.dumps(BAD_VISION_CONFIG))
    args = ("--max-jobs", "0", "--dataset-root", str(data), "--model-root", str(models))
    svc = Service(root / "runs", *args, log=root / "service.log").start()
    svc.root = root
    yield svc
    svc.stop()


@pytest.fixture(scope="module")
def secured(tmp_path_factory):
    svc = Service(tmp_path_factory.mktemp("secured"), "--max-jobs", "0", "--token", TOKEN, token=TOKEN)
    yield svc.start()
    svc.stop()


def _field_of(response) -> list:
    assert response.status_code == 422, response.text
    return [tuple(d["loc"]) for d in response.json()["detail"]]


def test_submit_queues_a_run_and_lists_it(service):
    with service.client() as c:
        r = c.post("/runs", json={"navigator": "oracle", "episodes": 2})
        assert r.status_code == 201, r.text
        run = r.json()
        assert run["state"] == "queued" and run["navigator"] == "oracle"
        assert run["id"] in [x["id"] for x in c.get("/runs").json()]
        assert c.get(f"/runs/{run['id']}").json()["state"] == "queued"
        page = c.get(f"/runs/{run['id']}/episodes").json()
        assert page == {"offset": 0, "limit": 50, "total": 0, "episodes": []}
        assert c.get(f"/runs/{run['id']}/report").status_code == 409
    stored = JobStore(service.root / "runs").get(run["id"]).spec
    assert stored["frame_size_px"] == 128, "the navigator's size, resolved at submission"


def test_cancel_of_a_queued_run_is_immediate_and_delete_then_removes_it(service):
    with service.client() as c:
        run_id = c.post("/runs", json={"navigator": "forward"}).json()["id"]
        refused = c.delete(f"/runs/{run_id}")
        assert refused.status_code == 409 and f"POST /runs/{run_id}/cancel" in refused.json()["detail"]
        assert c.post(f"/runs/{run_id}/cancel").json()["state"] == "cancelled"
        assert c.post(f"/runs/{run_id}/cancel").json()["state"] == "cancelled"  # idempotent
        (service.root / "runs" / run_id).mkdir()
        (service.root / "runs" / run_id / "report.md").write_text("# report")
        assert c.delete(f"/runs/{run_id}").status_code == 204
        assert not (service.root / "runs" / run_id).exists()
        for route in ("", "/files", "/report", "/episodes"):
            assert c.get(f"/runs/{run_id}{route}").status_code == 404, route
        assert c.delete(f"/runs/{run_id}").status_code == 404
        assert c.post(f"/runs/{run_id}/cancel").status_code == 404


def test_a_finished_run_cannot_be_cancelled(service):
    with service.client() as c:
        run_id = c.post("/runs", json={"navigator": "oracle"}).json()["id"]
    JobStore(service.root / "runs").finish(run_id, "done")
    with service.client() as c:
        r = c.post(f"/runs/{run_id}/cancel")
        assert r.status_code == 409 and "done" in r.json()["detail"]


def test_submit_describes_its_rules_across_fields_and_its_example_is_accepted(secured):
    import httpx

    schema = httpx.get(f"{secured.url}/openapi.json", timeout=60).json()
    submit = schema["paths"]["/runs"]["post"]
    for field in ("episode_ids", "languages", "variants", "scenes_dir"):
        assert f"`{field}`" in submit["description"], field
    refusal = submit["responses"]["422"]
    assert refusal["content"]["application/json"]["schema"]["$ref"].endswith("/FieldErrors")
    request = schema["components"]["schemas"]["RunRequest"]
    # without dataset roots, only the built-in dataset: the languages it holds, each at most once
    languages = request["properties"]["languages"]
    assert languages["items"]["enum"] == ["en-US"] and languages["uniqueItems"] and languages["maxItems"] == 1
    assert all(request["properties"][f]["uniqueItems"] for f in ("variants", "episode_ids")), "repeats: 422"
    assert "train" not in request["properties"]["split"]["enum"], "built on demand, not served"
    with secured.client() as c:
        (example,) = request["examples"]
        assert c.post("/runs", json=example).status_code == 201
        refused = c.post("/runs", json={**example, "split": "val_unseen"})  # R2R-style: no languages
        assert refused.status_code == 422 and _field_of(refused) == [("body", "languages")]


def test_security_is_declared_exactly_when_a_token_is_checked(service, secured):
    import httpx

    for svc, secured_routes in ((service, False), (secured, True)):
        schema = httpx.get(f"{svc.url}/openapi.json", timeout=60).json()
        for path, operations in schema["paths"].items():
            for method, operation in operations.items():
                checked = secured_routes and path != "/health"
                assert ("security" in operation) == checked, (svc.url, method, path)
                assert ("401" in operation["responses"]) == checked, (method, path)
        assert ("securitySchemes" in schema.get("components", {})) == secured_routes


def test_a_method_a_path_does_not_answer_is_405_listing_those_it_does(service):
    with service.client() as c:
        r = c.put("/runs")
        assert r.status_code == 405 and r.headers["allow"] == "GET, POST"


@pytest.mark.parametrize(
    ("body", "field"),
    [
        ({}, ("body", "navigator")),
        ({"navigator": "oracle", "colour": "red"}, ("body", "colour")),
        ({"navigator": "oracle", "split": "test"}, ("body", "split")),
        ({"navigator": "oracle", "episodes": 0}, ("body", "episodes")),
        ({"navigator": "oracle", "rerun": "spawn"}, ("body", "rerun")),
        ({"navigator": "oracle", "variants": ["wanda-5:4"]}, ("body", "variants[0]")),
        ({"navigator": "oracle", "variants": ["dense", "gluestick"]}, ("body", "variants[1]")),
        ({"navigator": "oracle", "workers": 64}, ("body", "workers")),
        ({"navigator": "teleport"}, ("body", "navigator")),
        ({"navigator": "hf:/etc"}, ("body", "navigator")),
        ({"navigator": "http://10.0.0.1:80"}, ("body", "navigator")),
        ({"navigator": "oracle", "scenes_dir": "/tmp"}, ("body", "scenes_dir")),
        ({"navigator": "forward:abc"}, ("body", "navigator")),
        ({"navigator": "random:-1"}, ("body", "navigator")),
        ({"navigator": "hf:/models\x00/x"}, ("body", "navigator")),
        ({"navigator": "oracle", "dataset": "/data\x00.json"}, ("body", "dataset")),
        ({"navigator": "oracle", "episode_ids": ["1", "no-such-episode"]}, ("body", "episode_ids[1]")),
        ({"navigator": "oracle", "episode_ids": ["a\x00b"]}, ("body", "episode_ids", 0)),  # the item named
        ({"navigator": "oracle", "dataset": "/" + "d" * 300 + ".json"}, ("body", "dataset")),
        ({"navigator": "oracle", "latency": "-5"}, ("body", "latency")),
        ({"navigator": "oracle", "latency": -5}, ("body", "latency")),
        ({"navigator": "oracle", "latency": "0x"}, ("body", "latency")),
        ({"navigator": "oracle", "latency": "soon"}, ("body", "latency")),
        ({"navigator": "oracle", "while_thinking": "stand"}, ("body", "while_thinking")),
        ({"navigator": "oracle", "latency": "off", "while_thinking": "stand"}, ("body", "while_thinking")),
        ({"navigator": "oracle", "latency": 250, "while_thinking": "sit"}, ("body", "while_thinking")),
    ],
)
def test_malformed_specs_are_422_naming_the_field(service, body, field):
    with service.client() as c:
        assert field in _field_of(c.post("/runs", json=body))


def test_dataset_paths_that_escape_the_roots_are_refused(service):
    data = service.root / "datasets"
    with service.client() as c:
        for path in ("/etc/passwd", str(service.root / "outside.json"), f"{data}/../outside.json"):
            assert ("body", "dataset") in _field_of(
                c.post("/runs", json={"navigator": "oracle", "dataset": path})
            )
        inside = c.post("/runs", json={"navigator": "oracle", "dataset": str(data / "episodes.json")})
        assert inside.status_code == 201, inside.text


def test_downloads_stay_inside_the_run_folder(service):
    with service.client() as c:
        run_id = c.post("/runs", json={"navigator": "oracle"}).json()["id"]
        for name in ("..%2Fjobs.sqlite", "%2E%2E/%2E%2E/outside.json", "..%2F..%2Foutside.json"):
            assert c.get(f"/runs/{run_id}/files/{name}").status_code == 404
        assert c.get("/runs/..%2F..%2Fetc/files/passwd").status_code in (404, 422)


def test_oversized_bodies_are_413(service):
    with service.client() as c:
        huge = {"navigator": "oracle", "episode_ids": ["x" * 100] * 2000}
        assert c.post("/runs", json=huge).status_code == 413


def test_unknown_run_is_404(service):
    with service.client() as c:
        assert c.get("/runs/deadbeef0000").status_code == 404
        assert c.delete("/runs/deadbeef0000").status_code == 404
        assert c.get("/runs/not-a-run-id").status_code == 422  # the id's pattern is in the schema


def test_token_is_required_everywhere_but_health(secured):
    import httpx

    with httpx.Client(base_url=secured.url, timeout=60) as anonymous:
        assert anonymous.get("/health").status_code == 200
        assert anonymous.get("/runs").status_code == 401
        assert anonymous.get("/runs/abc/episodes/1/video").status_code == 401
        assert anonymous.post("/runs", json={"navigator": "oracle"}).status_code == 401
        wrong = {"Authorization": "Bearer nope"}
        assert anonymous.get("/runs", headers=wrong).status_code == 401
    with secured.client() as c:
        assert c.get("/runs").status_code == 200


def test_binding_beyond_loopback_needs_a_token(tmp_path, monkeypatch):
    monkeypatch.delenv("NAVSIM_SERVICE_TOKEN", raising=False)
    with pytest.raises(InsecureBindError):
        ServiceConfig(runs_dir=tmp_path, host="0.0.0.0")
    assert ServiceConfig(runs_dir=tmp_path, host="0.0.0.0", token="t").token == "t"
    assert ServiceConfig(runs_dir=tmp_path, host="::1").token is None


#: every check on every operation; the one thing it configures: POST /runs may refuse a schema-valid body
#: with 422 (a rule across fields, which its OpenAPI operation lists) or 413 (over the body limit)
FUZZ_CONFIG = Path(__file__).parent / "fixtures" / "schemathesis.toml"


@pytest.mark.slow
def test_fuzzing_the_openapi_description_with_every_check_finds_no_failure(secured, tmp_path):
    st = shutil.which("st") or str(Path(sys.executable).with_name("st"))
    command = [st, "--config-file", str(FUZZ_CONFIG), "run", f"{secured.url}/openapi.json", "--checks", "all"]
    command += ["-H", f"Authorization: Bearer {TOKEN}"]
    command += ["--max-examples", "10", "--generation-allow-x00", "true", "--seed", "1"]
    # the first body naming a model navigator makes the service import PyTorch and transformers to check
    # it: 7 s on an idle 2-core box, over schemathesis's default 10 s under load
    command += ["--no-color", "--workers", "1", "--request-timeout", "60"]
    result = subprocess.run(command, capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert result.returncode == 0, result.stdout[-4000:] + result.stderr[-2000:]
    # each phase runs once (a --max-time would repeat fuzzing until it is spent): every operation tested
    selected, total = map(int, re.search(r"Selected: (\d+)/(\d+)", result.stdout).groups())
    tested = int(re.search(r"Tested: (\d+)", result.stdout).group(1))
    assert selected == total == tested > 0, result.stdout[-2000:]
    for phase in ("Examples", "Coverage", "Fuzzing", "Stateful"):
        assert re.search(rf"(✅|⏭) +{phase}", result.stdout), (phase, result.stdout[-2000:])
    print(
        re.search(r"\d+ generated.*", result.stdout).group(),
        re.findall(r"=+ (.+ in [\d.]+s) =+", result.stdout)[-1],
    )


def test_adversarial_bodies_and_queries_are_4xx_and_the_service_stays_up(service):
    deep = b'{"navigator": ' + b"[" * 100_000 + b"]" * 100_000 + b"}"
    with service.client() as c:
        # the body limit is the first wall; the nesting check stands behind it for bodies under the limit
        assert c.post("/runs", content=deep, headers={"content-type": "application/json"}).status_code == 413
        nested = b'{"navigator": "oracle", "variants": ' + b"[" * 20_000 + b"]" * 20_000 + b"}"
        r = c.post("/runs", content=nested, headers={"content-type": "application/json"})
        assert r.status_code == 422 and "nests" in r.text
        long_number = b'{"navigator": "oracle", "seed": ' + b"9" * 4000 + b"}"
        r = c.post("/runs", content=long_number, headers={"content-type": "application/json"})
        assert r.status_code == 422 and "characters" in r.text
        for query in ("offset=99999999999999999999999", "offset=-1", "limit=0", "limit=100000"):
            assert c.get(f"/runs?{query}").status_code == 422, query
        run_id = c.post("/runs", json={"navigator": "oracle"}).json()["id"]
        assert c.get(f"/runs/{run_id}/episodes?offset=99999999999999999999999").status_code == 422
        assert c.get(f"/runs/{run_id}/files/a%00b.md").status_code == 422
        assert c.get("/health").status_code == 200


def test_the_files_listing_shows_only_what_can_be_downloaded(service, tmp_path):
    outside = tmp_path / "secret.md"
    outside.write_text("not the run's")
    with service.client() as c:
        run_id = c.post("/runs", json={"navigator": "oracle"}).json()["id"]
        run_dir = service.root / "runs" / run_id
        run_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / "report.md").write_text("# report")
        (run_dir / "escape.md").symlink_to(outside)
        (run_dir / "alias.md").symlink_to(run_dir / "report.md")
        (run_dir / "loop.md").symlink_to(run_dir / "loop.md")
        listed = c.get(f"/runs/{run_id}/files").json()
        assert listed == ["alias.md", "report.md"]
        for name in listed:
            assert c.get(f"/runs/{run_id}/files/{name}").status_code == 200
        for name in ("escape.md", "loop.md"):
            assert c.get(f"/runs/{run_id}/files/{name}").status_code == 404, name
        assert c.get(f"/runs/{run_id}/files/{'a' * 300}.md").status_code == 404  # beyond NAME_MAX: no file


def test_submit_checks_what_the_run_would_fail_on_later(tmp_path):
    from navsim.service.spec import RunRequest, SpecRejected, to_eval_spec

    models = tmp_path / "models"
    (models / "ckpt").mkdir(parents=True)
    (models / "ckpt" / "config.json").write_text("{}")
    (models / "weights.bin").write_text("")
    config = ServiceConfig(runs_dir=tmp_path / "runs", model_roots=(models,))
    cases = {
        f"hf:{models / 'weights.bin'}": "is not a directory",
        f"hf:{models / 'absent'}": "is not a directory",
        f"hf:{models / 'ckpt'}": "its config cannot be read",  # no model_type: no family to load it as
        "forward:abc": "this service runs oracle, forward\\[:CM\\]",
        "random:-1": "this service runs",
        " oracle": "this service runs",
    }
    for navigator, message in cases.items():
        with pytest.raises(SpecRejected, match=message) as refused:
            to_eval_spec(RunRequest(navigator=navigator), config, tmp_path / "out")
        assert refused.value.field == "navigator"
    with pytest.raises(SpecRejected, match="no episode 'x9'") as refused:
        to_eval_spec(RunRequest(navigator="forward", episode_ids=["1", "x9"]), config, tmp_path / "out")
    assert refused.value.field == "episode_ids[1]"


def _raw_post(c, body: bytes, **headers):
    return c.post("/runs", content=body, headers={"content-type": "application/json", **headers})


@pytest.mark.parametrize(
    ("body", "where"),
    [
        (rb'{"navigator":"oracle","variants":["magnitude-2:4@{x\ud800}"],"episodes":1}', "body.variants[0]"),
        (rb'{"navigator":"oracle","split":"\ud800"}', "body.split"),
        (rb'{"navigator":"oracle","bogus\ud800":1}', "body: key 'bogus\\ud800'"),
        (rb'{"navigator":"\udfff"}', "body.navigator"),
    ],
)
def test_lone_surrogates_are_422_naming_where_and_store_nothing(service, body, where):
    with service.client() as c:
        before = len(c.get("/runs", params={"limit": MAX_PAGE}).json())
        r = _raw_post(c, body)
        assert r.status_code == 422 and where in r.json()["detail"][0]["msg"], r.text
        listed = c.get("/runs", params={"limit": MAX_PAGE})
        assert listed.status_code == 200 and len(listed.json()) == before


def test_a_non_ascii_token_is_401_and_the_token_comes_before_body_checks(secured):
    import httpx

    with httpx.Client(base_url=secured.url, timeout=60) as anonymous:
        assert anonymous.get("/runs", headers={"Authorization": b"Bearer \xe9"}).status_code == 401
        for body in (b'{"navigator": NaN}', b"[" * 100 + b"]" * 100, b"x" * 100_000, b"{bad"):
            assert _raw_post(anonymous, body).status_code == 401, body[:20]
    with secured.client() as c:
        assert _raw_post(c, b'{"navigator": NaN}').status_code == 422


def test_chunked_bodies_are_read_and_limited(service):
    body = b'{"navigator": "oracle", "episodes": 1, "rerun": "off"}'
    with service.client() as c:
        r = _raw_post(c, iter([body[:10], body[10:]]))  # an iterator: httpx sends it chunked
        assert r.request.headers["transfer-encoding"] == "chunked"
        assert r.status_code == 201, r.text
        assert _raw_post(c, iter([b" " * 40_000] * 2)).status_code == 413


def test_a_client_leaving_mid_body_is_no_error(service):
    import socket

    with socket.create_connection(("127.0.0.1", service.port)) as raw:
        raw.sendall(b"POST /runs HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n")
        raw.sendall(b"Content-Length: 100\r\n\r\n" + b'{"navigator": ')
    with service.client() as c:
        assert c.get("/health").status_code == 200
    log = (service.root / "service.log").read_text()
    assert "ClientDisconnect" not in log and "Traceback" not in log, log[-2000:]


@pytest.mark.parametrize(
    ("body", "field"),
    [
        ({"navigator": "oracle", "episode_ids": ["1", "1", "1"]}, ("body", "episode_ids")),
        ({"navigator": "reference:x"}, ("body", "navigator")),
        ({"navigator": "oracle", "variants": ["svd-8"]}, ("body", "variants")),
        ({"navigator": "forward", "variants": ["dense", "magnitude-2:4"]}, ("body", "variants")),
        ({"navigator": "hf:{models}/no-config"}, ("body", "navigator")),
        ({"navigator": "hf:{models}/bad-config"}, ("body", "navigator")),
        *[
            ({"navigator": "oracle", "dataset": "{data}/" + name}, ("body", "dataset"))
            for name in BAD_DATASETS
        ],
        ({"navigator": "oracle", "episodes": True}, ("body", "episodes")),
        ({"navigator": "oracle", "seed": "12"}, ("body", "seed")),
        ({"navigator": "oracle", "frame_size_px": "64"}, ("body", "frame_size_px")),
        ({"navigator": "oracle", "hfov_deg": "90"}, ("body", "hfov_deg")),
    ],
)
def test_submit_refuses_what_the_job_would_fail_on(service, body, field):
    folders = {"models": service.root / "models", "data": service.root / "datasets"}
    body = {k: v.format(**folders) if isinstance(v, str) else v for k, v in body.items()}
    with service.client() as c:
        r = c.post("/runs", json=body)
        assert field in [loc[:2] for loc in _field_of(r)], r.text
        assert "Traceback" not in r.text


def test_bad_vision_config_is_named_with_its_field(service):
    with service.client() as c:
        r = c.post("/runs", json={"navigator": f"hf:{service.root / 'models' / 'bad-config'}"})
        message = r.json()["detail"][0]["msg"]
        assert r.status_code == 422 and "config.json" in message and "image_size" in message, r.text


def test_a_job_refused_at_its_start_fails_in_one_line_and_its_report_says_so(service, tmp_path):
    import os
    import threading

    from navsim.service.worker import run_job

    dataset = service.root / "datasets" / "changes.json"
    dataset.write_text(json.dumps(ONE_EPISODE))
    with service.client() as c:
        run_id = c.post("/runs", json={"navigator": "oracle", "dataset": str(dataset)}).json()["id"]
        dataset.write_text("{bad")  # changed after the submission: the job's own checks refuse it
        config = ServiceConfig(runs_dir=service.root / "runs", dataset_roots=(service.root / "datasets",))
        JobStore(config.runs_dir).claim(run_id)
        run_job(config, run_id, os.getppid(), threading.Event())
        run = c.get(f"/runs/{run_id}").json()
        assert run["state"] == "failed" and "\n" not in run["error"] and "cannot read as JSON" in run["error"]
        report = c.get(f"/runs/{run_id}/report")
        assert report.status_code == 409 and f"run {run_id} failed: " in report.json()["detail"], report.text


def test_requests_over_the_connection_cap_get_503_and_the_service_then_answers(tmp_path):
    import socket
    import time

    svc = Service(tmp_path / "runs", "--max-connections", "1").start()
    try:
        with socket.create_connection(("127.0.0.1", svc.port)):
            time.sleep(0.1)  # the service has taken the idle connection
            with svc.client() as c:
                assert c.get("/health").status_code == 503
        time.sleep(0.1)
        with svc.client() as c:
            assert c.get("/health").status_code == 200
    finally:
        svc.stop()


def test_stopping_the_service_prints_no_warning_and_no_traceback(tmp_path):
    log = tmp_path / "service.log"
    svc = Service(tmp_path / "runs", "--max-jobs", "0", log=log).start()
    svc.process.send_signal(signal.SIGTERM)  # what `kill` and a service manager send
    svc.process.wait(timeout=60)  # uvicorn shuts down, then ends by the signal it caught
    text = log.read_text()
    assert "Application shutdown complete" in text
    assert "Warning" not in text and "Traceback" not in text, text


def test_a_finished_episodes_video_is_served_under_the_run_files_rules(service, tmp_path):
    from navsim.cli import main as navsim

    with service.client() as c:
        run_id = c.post("/runs", json={"navigator": "oracle"}).json()["id"]  # queued: --max-jobs 0
        route = f"/runs/{run_id}/episodes/1/video"
        assert c.get(route).status_code == 409, "not started: no run folder yet"
        run_dir = service.root / "runs" / run_id
        argv = ["eval", "--navigator", "oracle", "--episode-ids", "1", "--max-steps", "25", "--rerun", "off"]
        assert navsim([*argv, "--out", str(run_dir)]) == 0
        video = c.get(route)  # the run kept no frames: written on request, re-rendered
        assert video.status_code == 200, video.text
        assert video.headers["content-type"] == "video/mp4"
        with av.open(io.BytesIO(video.content)) as container:
            assert container.streams.video[0].codec_context.name == "h264"
        assert "videos/dense__1.mp4" in c.get(f"/runs/{run_id}/files").json()
        assert c.get(f"/runs/{run_id}/episodes/2/video").status_code == 404, "never ran"
        assert c.get(f"{route}?variant=wanda").status_code == 404
        assert c.get(f"/runs/{run_id}/episodes/a%00b/video").status_code == 422
        assert c.get(f"/runs/{run_id}/episodes/{'9' * 300}/video").status_code == 404, "too long to be one"
        assert c.get(f"{route}?variant=a%00b").status_code == 422
        outside = tmp_path / "elsewhere.mp4"
        outside.write_bytes(video.content)
        (run_dir / "videos" / "dense__1.mp4").unlink()
        (run_dir / "videos" / "dense__1.mp4").symlink_to(outside)
        assert c.get(route).status_code == 404, "a video's real path must stay inside the run folder"


def _die(run_dir, episode_id, variant):
    """A video writer that crashes as a segfault in the renderer would (module-level: the writer's
    spawned process imports it)."""
    os.kill(os.getpid(), signal.SIGSEGV)


def test_a_video_writer_that_crashes_fails_its_request_and_the_next_starts_a_new_one(tmp_path):
    writer = VideoWriter(write=_die)
    try:
        for _ in range(2):  # the second request gets a new process, not the broken one's error
            with pytest.raises(VideoWriterCrashed, match="episode '1'"):
                writer.ensure(tmp_path / "dense__1.mp4", tmp_path, "1", "dense")
    finally:
        writer.close()
