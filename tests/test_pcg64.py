"""The compiled loop's PCG64 draws what numpy's PCG64 draws, from any state, and hands the state back intact."""

from __future__ import annotations

import numpy as np
import pytest

from sb3_tripleqa.common import _pcg64

DRAWS = 40


def _states(count: int) -> list[np.random.Generator]:
    """Generators in many states: seeded, advanced, jumped, and arbitrary 128-bit states and increments."""
    meta = np.random.default_rng(12345)
    generators = []
    for i in range(count):
        seed = int(meta.integers(2**63))
        g = np.random.default_rng(seed)
        if i % 4 == 1:
            g.bit_generator.advance(int(meta.integers(2**63)) * int(meta.integers(2**63)))
        elif i % 4 == 2:
            g = np.random.Generator(g.bit_generator.jumped(int(meta.integers(1, 5))))
        elif i % 4 == 3:
            state = g.bit_generator.state
            state["state"] = {
                "state": int.from_bytes(meta.bytes(16), "little"),
                "inc": int.from_bytes(meta.bytes(16), "little") | 1,
            }
            g.bit_generator.state = state
        generators.append(g)
    return generators


def _copy(g: np.random.Generator) -> np.random.Generator:
    twin = np.random.Generator(np.random.PCG64())
    twin.bit_generator.state = g.bit_generator.state
    return twin


def _edge_states() -> list[tuple[int, int]]:
    """States whose next state sits at the edges: rotation 0 and 63, zero and all-ones halves, carries."""
    mask128 = (1 << 128) - 1
    inc = 0xDA3E39CB94B95BDB_853C49E6748FEA9B | 1
    inverse = pow(_pcg64.MULTIPLIER, -1, 1 << 128)
    targets = [0, mask128, 1 << 122, (1 << 122) - 1, 63 << 122, (1 << 64) - 1, 1 << 64, mask128 ^ (1 << 127)]
    # the state whose step lands on `target`: (target - inc) * MULTIPLIER^-1
    return [(((target - inc) * inverse) & mask128, inc) for target in targets] + [(0, 1), (mask128, mask128)]


def test_raw_outputs_and_uniforms_equal_numpys():
    for g in _states(200):
        state = np.zeros(_pcg64.STATE_SIZE, dtype=np.uint64)
        full = _pcg64.read_state(g, state)
        reference = _copy(g)
        raw = reference.bit_generator.random_raw(DRAWS)
        assert [int(_pcg64.next_uint64(state)) for _ in range(DRAWS)] == raw.tolist()
        uniforms = np.array([_pcg64.next_double(state) for _ in range(DRAWS)])
        np.testing.assert_array_equal(uniforms, reference.random(DRAWS))
        # written back: the generator continues exactly where numpy's would be
        _pcg64.write_state(g, state, full)
        assert g.bit_generator.state == reference.bit_generator.state
        np.testing.assert_array_equal(g.random(5), reference.random(5))


@pytest.mark.parametrize("state, inc", _edge_states())
def test_edge_states(state, inc):
    g = np.random.Generator(np.random.PCG64())
    full = g.bit_generator.state
    full["state"] = {"state": state, "inc": inc}
    g.bit_generator.state = full
    array = np.zeros(_pcg64.STATE_SIZE, dtype=np.uint64)
    _pcg64.read_state(g, array)
    expected = _copy(g).bit_generator.random_raw(3).tolist()
    assert [int(_pcg64.next_uint64(array)) for _ in range(3)] == expected


def test_the_buffered_32_bit_half_is_kept():
    g = np.random.default_rng(7)
    g.integers(0, 2**32, dtype=np.uint32)  # leaves half of a 64-bit draw buffered
    assert g.bit_generator.state["has_uint32"] == 1
    reference = _copy(g)
    state = np.zeros(_pcg64.STATE_SIZE, dtype=np.uint64)
    full = _pcg64.read_state(g, state)
    for _ in range(10):
        _pcg64.next_double(state)
    _pcg64.write_state(g, state, full)
    reference.random(10)  # 64-bit draws leave the buffer alone
    assert g.bit_generator.state == reference.bit_generator.state
    assert g.integers(0, 2**32, dtype=np.uint32) == reference.integers(0, 2**32, dtype=np.uint32)


def test_only_pcg64_generators_qualify():
    assert _pcg64.is_pcg64(np.random.default_rng(0))
    assert not _pcg64.is_pcg64(np.random.Generator(np.random.MT19937(0)))
    assert not _pcg64.is_pcg64(np.random.Generator(np.random.PCG64DXSM(0)))
    assert not _pcg64.is_pcg64(np.random.RandomState(0))
