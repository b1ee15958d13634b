"""Where the navigator servers go: largest variant first on the GPU with the most memory free, never
split, in rounds when they do not fit at once, and a variant no GPU can hold refused with the sizes."""

import itertools
import random

import pytest

from navsim.run.placement import GIB, Device, PlacementError, place


def gpus(*free_gib: float) -> list[Device]:
    return [Device(f"cuda:{i}", int(f * GIB)) for i, f in enumerate(free_gib)]


def sizes(**size_gib: float) -> dict[str, int]:
    return {v: int(s * GIB) for v, s in size_gib.items()}


def test_one_variant_per_gpu_when_there_are_as_many_gpus_as_variants():
    assert place(gpus(80, 80), sizes(dense=16, wanda=16)) == [{"dense": 0, "wanda": 1}]


def test_the_largest_variant_goes_first_to_the_gpu_with_the_most_memory_free():
    assert place(gpus(40, 80, 60), sizes(small=5, big=30, mid=20)) == [{"big": 1, "mid": 2, "small": 1}]


def test_more_variants_than_gpus_share_them_evenly():
    (only,) = place(gpus(80, 80), sizes(a=16, b=16, c=16, d=16, e=16))
    per_gpu = [sum(d == i for d in only.values()) for i in (0, 1)]
    assert sorted(per_gpu) == [2, 3] and set(only) == set("abcde")


def test_ties_go_to_the_variant_given_first_and_the_lower_gpu():
    assert place(gpus(10, 10, 10), sizes(x=3, y=3, z=3)) == [{"x": 0, "y": 1, "z": 2}]


def test_variants_of_no_size_are_spread_by_count():
    assert place(gpus(10, 10), {"a": 0, "b": 0, "c": 0}) == [{"a": 0, "b": 1, "c": 0}]


def test_an_exact_fit_is_placed():
    assert place(gpus(16, 8), sizes(dense=16, half=8)) == [{"dense": 0, "half": 1}]


def test_variants_that_do_not_fit_together_are_served_in_rounds():
    rounds = place(gpus(40, 40), sizes(a=30, b=30, c=30, d=10, e=10))
    assert rounds == [{"a": 0, "b": 1, "d": 0, "e": 1}, {"c": 0}]


def test_a_variant_larger_than_every_gpu_is_refused_in_one_line_with_the_sizes():
    with pytest.raises(PlacementError) as error:
        place(gpus(10, 12), sizes(dense=16, small=1, also=13))
    message = str(error.value)
    assert "\n" not in message
    assert "dense needs 16.00 GiB" in message and "also needs 13.00 GiB" in message
    assert "cuda:0 10.00 GiB, cuda:1 12.00 GiB" in message and "small" not in message


def test_no_gpu_is_refused():
    with pytest.raises(PlacementError, match="no GPU"):
        place([], sizes(dense=1))


def test_negative_sizes_are_refused():
    with pytest.raises(PlacementError, match=">= 0"):
        place(gpus(10), {"dense": -1})


@pytest.mark.parametrize("seed", range(200))
def test_every_round_fits_every_variant_is_served_once_and_each_round_is_full(seed):
    """Random GPUs and variants: no round holds more than a GPU has free, and no variant of a later
    round would have fitted where its round's predecessor left the most room."""
    rng = random.Random(seed)
    devices = [Device(f"cuda:{i}", rng.randint(1, 100)) for i in range(rng.randint(1, 8))]
    largest = max(d.free_bytes for d in devices)
    variants = {f"v{i}": rng.randint(0, largest) for i in range(rng.randint(1, 16))}
    rounds = place(devices, variants)
    assert sorted(itertools.chain.from_iterable(rounds)) == sorted(variants)
    for earlier, later in itertools.pairwise([*rounds, {}]):
        used = [sum(variants[v] for v, d in earlier.items() if d == i) for i in range(len(devices))]
        assert all(u <= d.free_bytes for u, d in zip(used, devices, strict=True))
        room = max(d.free_bytes - u for u, d in zip(used, devices, strict=True))
        assert all(variants[v] > room for v in later), "a later variant fitted in this round"
