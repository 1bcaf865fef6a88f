"""Standard-normal noise of one member's step, from its key and step number.

Every random process of a step (Dryden gusts, correlated wind error) draws from
:func:`step_normals`: ``n`` independent N(0, 1) numbers that depend only on the member's
key (``Params.key``, uint32[2]) and the step counter, so a member gets the same noise
whatever the chunking or the device count (randomness is explicit).

Why not ``jax.random.normal(jax.random.fold_in(key, step), ...)``: on CPU, jax lowers its
Threefry hash as a rolled loop (a ``while`` of five rounds over the whole vector per call),
and the fold-in plus the draw made two such loops per step; in an ensemble chunk these
loops and their memory round trips cost about two thirds of a constant-rate step
(``benchmarks/PROFILE.md``). Here the same hash, Threefry-2x32 with 20 rounds (Salmon et
al. 2011, the counter-based generator jax uses), is written out unrolled on the counter
``(step, j)``, so XLA fuses it into the step's other elementwise work. Each 32-bit word
gives a uniform number in (0, 1) from its top 23 bits, turned into a normal by the
inverse error function as ``jax.random.normal`` does (tails to about 5.3 sigma).
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np
from jax import Array, lax
from jax.typing import DTypeLike

__all__ = ["threefry2x32", "step_normals"]

_ROTATIONS = ((13, 15, 26, 6), (17, 29, 16, 24))
_KS_PARITY = np.uint32(0x1BD11BDA)  # Threefry key-schedule constant


def _rotl(x: Array, r: int) -> Array:
    return lax.shift_left(x, np.uint32(r)) | lax.shift_right_logical(x, np.uint32(32 - r))


def threefry2x32(k0: Array, k1: Array, x0: Array, x1: Array) -> tuple[Array, Array]:
    """Threefry-2x32-20 of the counter ``(x0, x1)`` under the key ``(k0, k1)`` (uint32).

    Bit-identical to the hash behind ``jax.random`` (tested), written out unrolled.
    """
    ks = (k0, k1, k0 ^ k1 ^ _KS_PARITY)
    x0, x1 = x0 + ks[0], x1 + ks[1]
    for i in range(5):
        for r in _ROTATIONS[i % 2]:
            x0 = x0 + x1
            x1 = _rotl(x1, r) ^ x0
        x0 = x0 + ks[(i + 1) % 3]
        x1 = x1 + ks[(i + 2) % 3] + np.uint32(i + 1)
    return x0, x1


def step_normals(key: Array, step: Array, n: int, dtype: DTypeLike, stream: int = 0) -> Array:
    """``n`` standard-normal numbers (shape ``(n,)``, ``dtype``) of step ``step``.

    ``key``: the member's uint32[2] key; ``step``: the int32 step counter; ``stream``
    (static) tells the processes of one step apart: counters ``(step, stream + j)`` for
    ``j < ceil(n / 2)``, two numbers per hash, so a process of ``n`` numbers owns
    ``ceil(n / 2)`` streams from ``stream`` on.
    """
    k = jnp.asarray(key, jnp.uint32)
    m = -(-n // 2)
    x0 = jnp.broadcast_to(lax.convert_element_type(step, jnp.uint32), (m,))
    x1 = jnp.arange(stream, stream + m, dtype=jnp.uint32)
    h0, h1 = threefry2x32(k[0], k[1], x0, x1)
    bits = jnp.stack([h0, h1], axis=-1).reshape(-1)[:n]
    # Top 23 bits -> (0, 1) open, centred in its bin: never 0 or 1, so erf_inv is finite.
    u = (lax.shift_right_logical(bits, np.uint32(9)).astype(dtype) + 0.5) * (2.0**-23)
    return (math.sqrt(2.0) * lax.erf_inv(2.0 * u - 1.0)).astype(dtype)
