"""Which GPUs a run's navigator servers get: every one PyTorch sees, or those `gpus` names; each
variant's server sized from its model before any is built; impossible requests refused in one line
before the run folder exists. GPUs are declared through FAKE_GPUS_ENV here (a machine without any)."""

import pytest

from navsim.cli import main
from navsim.run.devices import FAKE_GPUS_ENV, SERVER_RESERVE_BYTES, Slot, server_bytes, server_plan
from navsim.run.spec import EvalSpec, eval_spec
from scenes.errors import InputError

TWO = ("dense", "magnitude-2:4")
GIB = 2**30


@pytest.fixture
def two_gpus(monkeypatch):
    monkeypatch.setenv(FAKE_GPUS_ENV, f"{8 * GIB},{8 * GIB}")
    monkeypatch.delenv("CUDA_VISIBLE_DEVICES", raising=False)


def test_on_the_cpu_the_variants_are_served_in_turn():
    assert server_plan("cpu", "reference", TWO) == ((Slot("dense", "cpu"),), (Slot("magnitude-2:4", "cpu"),))


def test_auto_serves_a_baseline_on_the_cpu_even_beside_gpus(two_gpus):
    assert server_plan("auto", "forward", TWO) == ((Slot("dense", "cpu"),), (Slot("magnitude-2:4", "cpu"),))


def test_two_variants_on_two_gpus_are_up_together_each_seeing_only_its_own(two_gpus):
    """Fake GPUs compute on the CPU; their servers are placed and started as on real ones."""
    (servers,) = server_plan("cuda", "reference", TWO)
    assert servers == (Slot("dense", "cpu", "cuda:0", "0"), Slot("magnitude-2:4", "cpu", "cuda:1", "1"))
    assert server_plan("auto", "reference", TWO) == ((*servers,),)


def test_gpus_restricts_the_placement_to_the_gpus_it_names(two_gpus):
    (servers,) = server_plan("cuda", "reference", TWO, gpus=(1,))
    assert {(s.gpu, s.visible_devices) for s in servers} == {("cuda:1", "1")}


def test_a_gpu_is_named_to_its_server_as_the_run_s_own_visible_devices_name_it(two_gpus, monkeypatch):
    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "4,6")
    (servers,) = server_plan("cuda", "reference", TWO, gpus=(1,))
    assert {s.visible_devices for s in servers} == {"6"}


def test_a_gpu_this_machine_lacks_is_refused_in_one_line(two_gpus):
    with pytest.raises(InputError, match=r"^gpus 0,5: no GPU 5 here \(PyTorch sees 2: 0, 1\)$"):
        server_plan("cuda", "reference", TWO, gpus=(0, 5))


def test_a_variant_no_gpu_can_hold_is_refused_with_the_sizes(monkeypatch):
    monkeypatch.setenv(FAKE_GPUS_ENV, f"{GIB},{GIB // 2}")
    need = server_bytes("reference") / GIB
    with pytest.raises(InputError) as error:
        server_plan("cuda", "reference", TWO)
    message = str(error.value)
    assert "\n" not in message and message.startswith("navigator 'reference': a variant fits on no GPU")
    assert f"dense needs {need:.2f} GiB, magnitude-2:4 needs {need:.2f} GiB" in message
    assert "free: cuda:0 1.00 GiB, cuda:1 0.50 GiB" in message


def test_cuda_without_a_gpu_is_refused_naming_the_fix(monkeypatch):
    monkeypatch.setenv(FAKE_GPUS_ENV, "")
    with pytest.raises(InputError, match="sees no CUDA device here: pass navigator_server='auto' or 'cpu'"):
        server_plan("cuda", "reference", TWO)
    assert server_plan("auto", "reference", TWO) == ((Slot("dense", "cpu"),), (Slot("magnitude-2:4", "cpu"),))


def test_fake_gpus_that_do_not_parse_are_refused_naming_the_variable(monkeypatch):
    monkeypatch.setenv(FAKE_GPUS_ENV, "8GiB")
    with pytest.raises(InputError, match=f"^{FAKE_GPUS_ENV}='8GiB': expected comma-separated free bytes"):
        server_plan("cuda", "reference", TWO)


def test_a_server_is_sized_as_its_dense_model_in_its_gpu_dtype_and_its_reserve():
    """Weights counted from the checkpoint's module tree as the loaded model holds them: bfloat16 on a
    GPU unless the spec names a dtype."""
    from vla_bridge import make_navigator

    navigator = make_navigator("reference")
    try:
        weights = sum(p.numel() for p in navigator.model.parameters())
        buffer_bytes = sum(b.numel() * b.element_size() for b in navigator.model.buffers())
    finally:
        navigator.close()
    assert server_bytes("reference") == 2 * weights + buffer_bytes + SERVER_RESERVE_BYTES
    assert server_bytes("reference?dtype=float32") == 4 * weights + buffer_bytes + SERVER_RESERVE_BYTES
    assert server_bytes("forward") == SERVER_RESERVE_BYTES


@pytest.mark.parametrize(
    ("kw", "message"),
    [
        ({"gpus": "0,x"}, "gpus '0,x': 'x' is not a GPU number"),
        ({"gpus": "1,1"}, "gpus 1,1: a GPU is named twice"),
        ({"gpus": "0", "navigator_server": "cpu"}, "needs navigator_server cuda or auto, not 'cpu'"),
        ({"gpus": [-1]}, "GPU numbers are integers >= 0"),
    ],
)
def test_gpu_numbers_that_cannot_be_are_refused_when_the_spec_is_made(kw, message):
    with pytest.raises(ValueError, match=message):
        eval_spec(navigator="reference", **{"navigator_server": "cuda", **kw})


def test_the_gpus_are_not_part_of_the_experiment():
    placed = EvalSpec(navigator="reference", navigator_server="cuda", gpus=(0, 1))
    assert placed.identity() == EvalSpec(navigator="reference").identity()


def test_the_command_refuses_a_missing_gpu_before_the_run_folder_exists(two_gpus, tmp_path, capsys):
    out = tmp_path / "run"
    args = ["eval", "--navigator", "reference", "--navigator-server", "cuda", "--gpus", "0,2"]
    assert main([*args, "--episodes", "1", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "navsim: error: gpus 0,2: no GPU 2 here (PyTorch sees 2: 0, 1)"
    assert not out.exists()
