"""``np.random.default_rng(seed).random(n)``, draw for draw, in a numba kernel.

The evaluator seeds every evaluation afresh (an RNG that depends only on the design, task and seed);
creating numpy's ``Generator`` (its ``SeedSequence`` and ``PCG64``) cost more than the rest of a
design's set-up. :func:`uniform` runs the same algorithms compiled: ``SeedSequence``'s entropy mixing
(pool of 4 words, numpy's ``bit_generator.pyx``), ``PCG64``'s seeding and XSL-RR output, and
``random``'s 53-bit doubles. Tests hold it to numpy bit for bit.
"""

from __future__ import annotations

import numpy as np

from moirs_gym.jit import kernel

M32 = np.uint64(0xFFFFFFFF)
_INIT_A, _MULT_A = np.uint64(0x43B0D7E5), np.uint64(0x931E8875)
_INIT_B, _MULT_B = np.uint64(0x8B51F9DD), np.uint64(0x58F38DED)
_MIX_L, _MIX_R = np.uint64(0xCA01F9DD), np.uint64(0x4973F715)
_PCG_MULT_HI, _PCG_MULT_LO = np.uint64(0x2360ED051FC65DA4), np.uint64(0x4385DF649FCCF645)
_POOL = 4  # SeedSequence's default pool size (words)


@kernel
def _hashmix(value: np.uint64, hash_const: np.ndarray) -> np.uint64:
    """SeedSequence's hashmix of a 32-bit word; ``hash_const`` (1,) advances in place."""
    value = value ^ hash_const[0]
    hash_const[0] = (hash_const[0] * _MULT_A) & M32
    value = (value * hash_const[0]) & M32
    return value ^ (value >> np.uint64(16))


@kernel
def _mix(x: np.uint64, y: np.uint64) -> np.uint64:
    """SeedSequence's mix of two 32-bit words of its entropy pool."""
    result = (_MIX_L * x - _MIX_R * y) & M32
    return result ^ (result >> np.uint64(16))


@kernel
def _mul128(a_hi: np.uint64, a_lo: np.uint64, b_hi: np.uint64, b_lo: np.uint64) -> tuple[np.uint64, np.uint64]:
    """(a * b) mod 2**128 of 128-bit numbers given as (high, low) 64-bit halves."""
    a0, a1, b0, b1 = a_lo & M32, a_lo >> np.uint64(32), b_lo & M32, b_lo >> np.uint64(32)
    p00, p01, p10 = a0 * b0, a0 * b1, a1 * b0
    mid = (p00 >> np.uint64(32)) + (p01 & M32) + (p10 & M32)
    lo = (mid << np.uint64(32)) | (p00 & M32)
    hi = a1 * b1 + (p01 >> np.uint64(32)) + (p10 >> np.uint64(32)) + (mid >> np.uint64(32))
    return hi + a_lo * b_hi + a_hi * b_lo, lo


@kernel
def _add128(a_hi: np.uint64, a_lo: np.uint64, b_hi: np.uint64, b_lo: np.uint64) -> tuple[np.uint64, np.uint64]:
    """(a + b) mod 2**128 of 128-bit numbers given as (high, low) 64-bit halves."""
    lo = a_lo + b_lo
    return a_hi + b_hi + np.uint64(lo < a_lo), lo


@kernel
def _step(s_hi: np.uint64, s_lo: np.uint64, inc_hi: np.uint64, inc_lo: np.uint64) -> tuple[np.uint64, np.uint64]:
    """One PCG64 step: state * multiplier + increment (mod 2**128)."""
    hi, lo = _mul128(s_hi, s_lo, _PCG_MULT_HI, _PCG_MULT_LO)
    return _add128(hi, lo, inc_hi, inc_lo)


def words(entropy: int) -> np.ndarray:
    """An entropy integer in [0, 2**64) as :func:`uniform` takes it: its two 32-bit words, low first."""
    if not 0 <= entropy < 2**64:
        raise ValueError(f"entropy {entropy} must be in [0, 2**64)")
    return np.array([entropy & 0xFFFFFFFF, entropy >> 32], dtype=np.uint64)


@kernel
def uniform(entropy: np.ndarray, n: int) -> np.ndarray:
    """``np.random.default_rng(e).random(n)`` for the entropy ``e`` of :func:`words` ``entropy``."""
    # SeedSequence(e): e as 32-bit words (one word below 2**32), mixed into the pool.
    words = entropy if entropy[1] > 0 else entropy[:1]
    pool = np.zeros(_POOL, dtype=np.uint64)
    hash_const = np.array([_INIT_A])
    for i in range(_POOL):
        pool[i] = _hashmix(words[i] if i < words.shape[0] else np.uint64(0), hash_const)
    for i_src in range(_POOL):
        for i_dst in range(_POOL):
            if i_src != i_dst:
                pool[i_dst] = _mix(pool[i_dst], _hashmix(pool[i_src], hash_const))
    # generate_state(4, np.uint64): 8 words cycling through the pool, paired little-endian.
    state = np.empty(4, dtype=np.uint64)
    h = _INIT_B
    for k in range(8):
        value = pool[k % _POOL] ^ h
        h = (h * _MULT_B) & M32
        value = (value * h) & M32
        value ^= value >> np.uint64(16)
        state[k // 2] = value if k % 2 == 0 else state[k // 2] | (value << np.uint64(32))
    # PCG64: initstate = (state[0], state[1]), initseq = (state[2], state[3]) as (high, low).
    inc_hi = (state[2] << np.uint64(1)) | (state[3] >> np.uint64(63))
    inc_lo = (state[3] << np.uint64(1)) | np.uint64(1)
    s_hi, s_lo = _step(np.uint64(0), np.uint64(0), inc_hi, inc_lo)
    s_hi, s_lo = _add128(s_hi, s_lo, state[0], state[1])
    s_hi, s_lo = _step(s_hi, s_lo, inc_hi, inc_lo)
    out = np.empty(n)
    for i in range(n):
        s_hi, s_lo = _step(s_hi, s_lo, inc_hi, inc_lo)
        value, rot = s_hi ^ s_lo, s_hi >> np.uint64(58)
        bits = (value >> rot) | (value << ((np.uint64(64) - rot) & np.uint64(63)))
        out[i] = np.float64(bits >> np.uint64(11)) * (1.0 / 9007199254740992.0)
    return out


def random(entropy: int, n: int) -> np.ndarray:
    """``np.random.default_rng(entropy).random(n)`` for an integer ``0 <= entropy < 2**64``."""
    return uniform(words(entropy), n)
