"""What the PI model's Pallas kernels share: where they run and Triton's shape rule.

:mod:`mpjax.pi.recurrence_kernel` and :mod:`mpjax.pi.decoder_kernel` compile with
Triton on a GPU and run in Pallas' interpreter elsewhere (CPU tests). Triton tensors
must have power-of-two sizes, so unit axes are padded to one (zero weights and masks
keep padded units exactly zero).
"""

from __future__ import annotations

import jax


def interpret() -> bool:
    """Run the kernels in Pallas' interpreter (every backend but GPU)."""
    return jax.default_backend() != "gpu"


def units_padded(n_units: int) -> int:
    """The power of two >= max(16, n_units) a unit axis is padded to."""
    return max(16, 1 << (n_units - 1).bit_length())


def round_up(n: int, multiple: int) -> int:
    """``n`` rounded up to a multiple of ``multiple``."""
    return -(-n // multiple) * multiple
