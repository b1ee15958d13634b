"""Random-weight LLaVAs of a named shape (shaped:NAME) and generation constrained to NaVILA's answers."""

import numpy as np
import pytest

from navsim.run.devices import FAKE_GPUS_ENV, SERVER_RESERVE_BYTES, server_bytes, server_plan
from scenes.errors import InputError
from vla_bridge.actions import ActionKind, parse_action
from vla_bridge.constrain import allowed_tokens, answer_trie
from vla_bridge.errors import NavigatorSpecError
from vla_bridge.llava_builder import action_sentences
from vla_bridge.observation import Observation
from vla_bridge.specs import check_model_spec, make_navigator, preferred_frame_size_px

EOS = 99
WORDS = {}


def encode(text: str) -> list[int]:
    """Whole words as ids, numbered as they first appear."""
    return [WORDS.setdefault(w, len(WORDS)) for w in text.lower().split()]


def test_the_answer_trie_allows_exactly_the_continuations_of_the_answers_then_the_end():
    trie = answer_trie(encode, EOS, ["the action is stop", "the action is move forward 25 cm"])
    the, action, is_, stop, move = (WORDS[w] for w in ("the", "action", "is", "stop", "move"))
    assert allowed_tokens(trie, [], EOS) == [the]
    assert allowed_tokens(trie, [the, action, is_], EOS) == sorted([stop, move])
    assert allowed_tokens(trie, [the, action, is_, stop], EOS) == [EOS]
    # a finished answer, padded afterwards, only ever ends again
    assert allowed_tokens(trie, [the, action, is_, stop, EOS, 0], EOS) == [EOS]


def test_the_default_answers_are_every_navila_sentence():
    trie = answer_trie(encode, EOS)
    for sentence in action_sentences():
        ids = encode(sentence)
        assert all(ids[i] in allowed_tokens(trie, ids[:i], EOS) for i in range(len(ids)))


def observations(n: int, side_px: int = 32) -> list[Observation]:
    rng = np.random.default_rng(0)
    return [
        Observation(
            tuple(rng.integers(0, 255, (side_px, side_px, 3), dtype=np.uint8) for _ in range(3)),
            f"walk to the door number {i}",
            0.0,
        )
        for i in range(n)
    ]


@pytest.fixture(scope="module")
def tiny():
    navigator = make_navigator("shaped:llava-tiny?seed=1")
    yield navigator
    navigator.close()


def test_a_random_weight_model_answers_only_navila_moves_and_turns_in_a_batch(tiny):
    texts = tiny.generate_text(observations(4))
    actions = [parse_action(t) for t in texts]
    assert all(a.parsed and a.to_text().lower() == t for a, t in zip(actions, texts, strict=True))
    assert all(a.kind is not ActionKind.STOP for a in actions)


def test_the_same_seed_builds_the_same_model():
    a = make_navigator("shaped:llava-tiny?seed=3")
    b = make_navigator("shaped:llava-tiny?seed=3")
    weights_a, weights_b = a.model.state_dict(), b.model.state_dict()
    assert all(np.array_equal(weights_a[k].numpy(), weights_b[k].numpy()) for k in weights_a)


def test_the_8b_shape_has_navila_sizes_without_making_weights():
    skeleton = check_model_spec("shaped:llava-8b")
    vision = sum(p.numel() for n, p in skeleton.named_parameters() if "vision_tower" in n)
    total = sum(p.numel() for p in skeleton.parameters())
    assert 0.38e9 < vision < 0.43e9
    assert 8.0e9 < total < 8.7e9
    assert all(p.is_meta for p in skeleton.parameters())
    # bfloat16 weights on a GPU (and a few small buffers), plus the server's reserve
    assert 0 <= server_bytes("shaped:llava-8b") - SERVER_RESERVE_BYTES - 2 * total < 2**20
    assert preferred_frame_size_px("shaped:llava-8b") == 392


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("shaped:llava-9b", "unknown shape 'llava-9b'"),
        ("shaped:llava-tiny?dtype=int3", "dtype 'int3'"),
        ("shaped:llava-tiny?colour=red", "colour"),
    ],
)
def test_a_bad_shaped_spec_is_refused_in_one_line(spec, message):
    with pytest.raises(NavigatorSpecError, match=message):
        check_model_spec(spec)


def test_the_8b_shape_is_refused_on_gpus_too_small_for_it_with_the_sizes(monkeypatch):
    monkeypatch.setenv(FAKE_GPUS_ENV, "8000000000,8000000000")
    with pytest.raises(InputError, match=r"dense needs 17\.\d\d GiB.*cuda:0 7\.45 GiB"):
        server_plan("cuda", "shaped:llava-8b", ("dense",))


def test_two_8b_variants_go_one_to_each_of_two_gpus(monkeypatch):
    monkeypatch.setenv(FAKE_GPUS_ENV, "30000000000,30000000000")
    plan = server_plan("auto", "shaped:llava-8b", ("dense", "wanda-2:4+gluestick-500"))
    assert [[(s.variant, s.gpu) for s in servers] for servers in plan] == [
        [("dense", "cuda:0"), ("wanda-2:4+gluestick-500", "cuda:1")]
    ]


def test_an_hf_checkpoint_constrained_to_navilas_answers_writes_only_them(tmp_path):
    from vla_bridge.llava_builder import build_llava

    path = build_llava(tmp_path / "ckpt", seed=2)
    with make_navigator(f"hf:{path}?constrain_actions=true") as navigator:
        texts = navigator.generate_text(observations(3))
    sentences = {s.lower() for s in action_sentences()}
    assert texts and all(t in sentences for t in texts)
