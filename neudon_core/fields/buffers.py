"""Reused CPU buffers for the hash-grid kernels' per-step arrays.

Why: a paper-size step makes ~100 MB of short-lived arrays (the corner rows and weights kept for the
backward, the sparse gradient's rows and values). glibc serves allocations that large with a fresh mmap, so
every step paid page faults on first touch and a munmap on free (~25 ms of a ~0.1 s step, issue 2). A pooled
buffer is handed out again only when nothing but the pool references its storage, so a gradient or an
output a caller still holds is never overwritten.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

_use_count = getattr(torch._C, "_storage_Use_Count", None)


def _refs(t: Tensor) -> int:
    return int(_use_count(t.untyped_storage()._cdata))


def _alias(buf: Tensor, shape: tuple[int, ...]) -> Tensor:
    """A tensor of `shape` on the start of buf's storage that is not an autograd view of buf (a view made
    without grad would refuse in-place ops of the caller)."""
    return torch.empty((0,), dtype=buf.dtype).set_(buf.untyped_storage(), 0, shape)


class BufferPool:
    """A few flat tensors, handed out (as tensors of the asked shape on their storage) when no one else holds them."""

    def __init__(self, max_buffers: int = 16, headroom: float = 1.25, max_bytes: int = 512 << 20) -> None:
        self.max_buffers = max_buffers
        self.headroom = headroom
        self.max_bytes = max_bytes  # larger requests are not kept: a one-off huge batch must not pin its memory
        self._bufs: list[tuple[Tensor, int]] = []  # (buffer, its storage's use count when only the pool holds it)

    def take(self, shape: tuple[int, ...], dtype: torch.dtype) -> Tensor:
        """An uninitialised contiguous tensor of `shape`, reusing a free pooled buffer where one fits."""
        numel = math.prod(shape)
        too_big = numel * torch.empty((), dtype=dtype).element_size() > self.max_bytes
        if _use_count is None or too_big:  # (no way to tell whether a buffer is free: never reuse)
            return torch.empty(shape, dtype=dtype)
        free = [i for i, (b, idle) in enumerate(self._bufs) if _refs(b) <= idle]
        fits = [i for i in free if self._bufs[i][0].dtype == dtype and self._bufs[i][0].numel() >= numel]
        if fits:
            i = min(fits, key=lambda j: self._bufs[j][0].numel())
            return _alias(self._bufs[i][0], shape)
        if len(self._bufs) >= self.max_buffers:
            if not free:  # everything is in use: an ordinary, unpooled tensor
                return torch.empty(shape, dtype=dtype)
            del self._bufs[min(free, key=lambda j: self._bufs[j][0].numel())]
        buf = torch.empty(max(1, int(numel * self.headroom)), dtype=dtype)
        self._bufs.append((buf, _refs(buf)))
        return _alias(buf, shape)
