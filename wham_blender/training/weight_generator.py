"""Deterministic stand-in weights for golden tests and benchmarks (no download, no licence).

The golden reference files in ``../shared/golden`` were produced by the official networks filled
with values from a counter-based SplitMix64 generator, so anyone can rebuild the exact weights
from a state dict's key names and shapes. The rule, per state-dict key ``k`` (UTF-8), element
count ``n`` and shape ``s``:

- ``seed = CRC32(k) + salt`` (zlib CRC-32, as an unsigned 64-bit integer);
- for the flat row-major index ``i = 0 … n-1`` (all arithmetic modulo 2**64):
  ``z = seed + (i + 1) * 0x9E3779B97F4A7C15``, then the SplitMix64 finaliser
  ``z ^= z >> 30; z *= 0xBF58476D1CE4E5B9; z ^= z >> 27; z *= 0x94D049BB133111EB; z ^= z >> 31``;
- ``u = (z >> 11) / 2**53`` in [0, 1); ``value = amp * (2u - 1)`` in float64, rounded to float32;
- ``amp = 1 / sqrt(s[-1])`` (1 / sqrt(fan-in)) for tensors with two or more dimensions and
  ``0.05`` for 1-D tensors. WHAM's ``mask_embedding`` (1, 1, 17, 2) also uses 0.05.

Everything is vectorised numpy on uint64 arrays (wrap-around multiplication is exact there).
"""
from __future__ import annotations

import math
import zlib
from collections.abc import Iterable, Mapping

import numpy as np

GAMMA = np.uint64(0x9E3779B97F4A7C15)
MIX1 = np.uint64(0xBF58476D1CE4E5B9)
MIX2 = np.uint64(0x94D049BB133111EB)
_MASK64 = (1 << 64) - 1
# Keys whose amplitude is 0.05 although they have more than one dimension.
WHAM_SMALL_AMPLITUDE_KEYS = frozenset({"mask_embedding"})
_CHUNK = 1 << 22  # elements generated per step, bounds the temporaries to ~100 MB


def key_seed(key: str, salt: int = 0) -> int:
    """``CRC32(key) + salt`` as an unsigned 64-bit integer."""
    return (zlib.crc32(key.encode("utf-8")) + int(salt)) & _MASK64


def default_amplitude(key: str, shape: tuple[int, ...],
                      small_keys: Iterable[str] = WHAM_SMALL_AMPLITUDE_KEYS) -> float:
    """``1/sqrt(shape[-1])`` for matrices and higher, ``0.05`` for vectors and ``small_keys``."""
    if len(shape) >= 2 and key not in set(small_keys):
        return 1.0 / math.sqrt(shape[-1])
    return 0.05


def uniform01(seed: int, n: int) -> np.ndarray:
    """The generator's ``u`` values for indices 0..n-1: (n,) float64 in [0, 1)."""
    out = np.empty(n, dtype=np.float64)
    seed64 = np.uint64(seed & _MASK64)
    with np.errstate(over="ignore"):
        for start in range(0, n, _CHUNK):
            stop = min(n, start + _CHUNK)
            z = np.arange(start + 1, stop + 1, dtype=np.uint64)
            z *= GAMMA
            z += seed64
            z ^= z >> np.uint64(30)
            z *= MIX1
            z ^= z >> np.uint64(27)
            z *= MIX2
            z ^= z >> np.uint64(31)
            z >>= np.uint64(11)
            out[start:stop] = z
    out *= 2.0 ** -53
    return out


def generate_tensor(key: str, shape: Iterable[int], salt: int = 0,
                    amplitude: float | None = None) -> np.ndarray:
    """One state-dict tensor of the golden weights: float32 array of ``shape``."""
    shape = tuple(int(s) for s in shape)
    amp = default_amplitude(key, shape) if amplitude is None else float(amplitude)
    n = int(np.prod(shape, dtype=np.int64)) if shape else 1
    values = uniform01(key_seed(key, salt), n)
    values *= 2.0
    values -= 1.0
    values *= amp
    return values.astype(np.float32).reshape(shape)


def generate_state_dict(shapes: Mapping[str, Iterable[int]], salt: int = 0,
                        overrides: Mapping[str, np.ndarray] | None = None,
                        skip_prefixes: tuple[str, ...] = ("smpl.",)) -> dict[str, np.ndarray]:
    """Fill every key of ``shapes`` (key -> shape) except those under ``skip_prefixes``.

    ``overrides`` (key -> array) replace generated values after generation, as the golden
    ``override_<key>`` entries prescribe; their shapes must match.
    """
    out = {}
    for key, shape in shapes.items():
        if key.startswith(skip_prefixes):
            continue
        out[key] = generate_tensor(key, tuple(shape), salt)
    for key, value in (overrides or {}).items():
        value = np.asarray(value, dtype=np.float32)
        if key not in out:
            raise KeyError(f"override for unknown state-dict key '{key}'")
        if value.shape != out[key].shape:
            raise ValueError(f"override for '{key}' has shape {value.shape}, expected {out[key].shape}")
        out[key] = value.copy()
    return out


def overrides_from_npz(data: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Collect the ``override_<key>`` entries of a golden file as {key: array}."""
    prefix = "override_"
    return {name[len(prefix):]: np.asarray(data[name]) for name in data.keys() if name.startswith(prefix)}
