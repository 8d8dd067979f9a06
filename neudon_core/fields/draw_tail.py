"""The colour network's layers after the first, run for every Monte Carlo draw of a sample, in chunks.

Why: per-draw colours (paper sec. 3.2) push (points x draws) rows through the colour MLP; at the cpu profile
on DTU that is ~150k rows of 64 features per step, and autograd keeps every ReLU input and output of that
size for the backward. On a CPU those tensors do not fit the cache, so the step is bound by memory traffic
(the ReLU backward alone took 40 ms a call; the per-draw colours 65 % of a stage-1 step). This function keeps
only the inputs, runs chunks small enough to stay in cache, and recomputes a chunk's activations in the
backward: the same values and gradients as the plain layers, with a fraction of the traffic.
"""

from __future__ import annotations

import torch
from torch import Tensor

ROWS_PER_CHUNK = 4096  # (points x draws) rows per chunk: 4096 x 64 floats = 1 MiB per activation


def _chunks(n_points: int, n_draws: int) -> list[slice]:
    step = max(1, ROWS_PER_CHUNK // max(n_draws, 1))
    return [slice(a, a + step) for a in range(0, n_points, step)]


def _forward_chunk(h0: Tensor, dn: Tensor, wn: Tensor, ws: list[Tensor], bs: list[Tensor], keep: bool):
    """Each layer's input (after its ReLU; kept only when `keep`) for one chunk and the sigmoid output."""
    C, N = dn.shape[:2]
    h = (dn.reshape(C * N, 3) @ wn.t()).reshape(C, N, -1).add_(h0[:, None, :])  # (C, N, H)
    acts = []
    for w, b in zip(ws, bs):
        act = torch.relu(h)
        if keep:
            acts.append(act)
        h = torch.addmm(b, act.reshape(-1, act.shape[-1]), w.t()).reshape(*act.shape[:-1], -1)
    return acts, torch.sigmoid(h)


class DrawTail(torch.autograd.Function):
    """out (P, N, 3) = sigmoid(L_k(relu(... L_1(relu(h0 + dn W_n^T))))) for a first-layer output h0 (P, H),
    normal offsets dn (P, N, 3), the first layer's normal columns W_n (H, 3), and the tail's weights."""

    @staticmethod
    def forward(ctx, h0: Tensor, dn: Tensor, wn: Tensor, *wb: Tensor) -> Tensor:
        ws, bs = list(wb[0::2]), list(wb[1::2])
        P, N = dn.shape[:2]
        out = h0.new_empty(P, N, ws[-1].shape[0])
        with torch.no_grad():
            for sl in _chunks(P, N):
                out[sl] = _forward_chunk(h0[sl], dn[sl], wn, ws, bs, keep=False)[1]
        ctx.save_for_backward(h0, dn, wn, out, *wb)
        return out

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, g_out: Tensor):
        h0, dn, wn, out, *wb = ctx.saved_tensors
        ws, bs = list(wb[0::2]), list(wb[1::2])
        P, N = dn.shape[:2]
        g_h0 = torch.empty_like(h0)
        g_dn = torch.empty_like(dn)
        wn_t = wn.t().contiguous()  # (3, H): products with a side of 3 run several times faster this way round
        g_wn_t = torch.zeros_like(wn_t)
        g_ws = [torch.zeros_like(w) for w in ws]
        g_bs = [torch.zeros_like(b) for b in bs]
        for sl in _chunks(P, N):
            acts, _ = _forward_chunk(h0[sl], dn[sl], wn, ws, bs, keep=True)
            o = out[sl]
            g = (g_out[sl] * o * (1.0 - o)).reshape(-1, o.shape[-1])  # (C*N, 3) through the sigmoid
            for k in range(len(ws) - 1, -1, -1):
                act = acts[k].reshape(-1, acts[k].shape[-1])
                g_ws[k] += g.t() @ act
                g_bs[k] += g.sum(0)
                g = torch.ops.aten.threshold_backward(g @ ws[k], act, 0.0)  # relu(h) > 0 exactly where h > 0
            g_h0[sl] = g.reshape(-1, N, g.shape[-1]).sum(1)  # the first layer's output gradient, over the draws
            g_dn[sl] = (g @ wn_t.t()).reshape(-1, N, 3)
            g_wn_t += dn[sl].reshape(-1, 3).t() @ g
        grads: list[Tensor | None] = [g_h0, g_dn, g_wn_t.t()]
        for gw, gb in zip(g_ws, g_bs):
            grads += [gw, gb]
        return tuple(grads)


def draw_tail(h0: Tensor, dn: Tensor, wn: Tensor, weights: list[Tensor], biases: list[Tensor]) -> Tensor:
    wb: list[Tensor] = []
    for w, b in zip(weights, biases):
        wb += [w, b]
    return DrawTail.apply(h0.contiguous(), dn.contiguous(), wn, *wb)
