"""Colour network phi_c with Lipschitz-normalised layers (PermutoSDF, supp. eqs. 6-7), appearance codes and
an optional per-image exposure (ours)."""

from __future__ import annotations

import math

import torch
from torch import nn

from .draw_tail import draw_tail

CHUNKED_DEVICES = ("cpu",)  # where forward_draws runs its tail in cache-sized chunks (fields/draw_tail.py)


def frequency_encoding(d: torch.Tensor, n_freq: int) -> torch.Tensor:
    """[d, sin(2^k pi d), cos(2^k pi d)] for k < n_freq (view directions)."""
    out = [d]
    for k in range(n_freq):
        out += [torch.sin((2.0**k) * math.pi * d), torch.cos((2.0**k) * math.pi * d)]
    return torch.cat(out, dim=-1)


def dir_enc_dim(n_freq: int) -> int:
    return 3 + 6 * n_freq


class LipschitzLinear(nn.Module):
    """y = W_hat x + b with each row of W rescaled so its absolute sum is <= softplus(kappa) (supp. eq. 6)."""

    def __init__(self, n_in: int, n_out: int):
        super().__init__()
        self.lin = nn.Linear(n_in, n_out)
        with torch.no_grad():
            c = self.lin.weight.abs().sum(1).max().item()
        self.kappa = nn.Parameter(torch.tensor(math.log(math.expm1(c))))

    def bound(self) -> torch.Tensor:
        return nn.functional.softplus(self.kappa)

    def weight_hat(self) -> torch.Tensor:
        w = self.lin.weight
        return w * torch.clamp(self.bound() / w.abs().sum(1), max=1.0)[:, None]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return nn.functional.linear(x, self.weight_hat(), self.lin.bias)


class ColorNet(nn.Module):
    def __init__(self, z_dim: int, n_images: int, hidden: int = 256, layers: int = 4, appearance_dim: int = 32,
                 dir_freq: int = 4, exposure: bool = False):
        super().__init__()
        self.dir_freq = dir_freq
        # ours: a gain (as its log) and an offset per image and channel on the colour. Unlike a code fed to the
        # network it cannot paint one view's detail, only the camera's exposure and white balance; at held-out
        # views and for mesh colours the images' mean is used, as for the code (examples/benchmarks.md)
        self.exposure = nn.Parameter(torch.zeros(max(n_images, 1), 6)) if exposure else None
        self.appearance = nn.Embedding(max(n_images, 1), appearance_dim) if appearance_dim > 0 else None
        if self.appearance is not None:
            nn.init.normal_(self.appearance.weight, 0.0, 1e-2)
        n_in = 3 + z_dim + 3 + dir_enc_dim(dir_freq) + appearance_dim
        dims = [n_in] + [hidden] * layers + [3]
        self.layers = nn.ModuleList(LipschitzLinear(a, b) for a, b in zip(dims[:-1], dims[1:]))

    def mean_embedding(self) -> torch.Tensor | None:
        return None if self.appearance is None else self.appearance.weight.mean(0)

    def _inputs(self, x, z, normal, view_dir, image_ids: torch.Tensor | None) -> torch.Tensor:
        parts = [x, z, normal, frequency_encoding(view_dir, self.dir_freq)]
        if self.appearance is not None:
            if image_ids is None:
                parts.append(self.mean_embedding()[None].expand(x.shape[0], -1))
            else:
                parts.append(self.appearance(image_ids))
        return torch.cat(parts, dim=-1)

    def _tail_params(self, frozen: bool) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """(W_hat, b) of every layer after the first; frozen: detached (no gradient to them)."""
        wb = [(layer.weight_hat(), layer.lin.bias) for layer in self.layers[1:]]
        return [(w.detach(), b.detach()) for w, b in wb] if frozen else wb

    def _tail(self, h: torch.Tensor, frozen: bool = False) -> torch.Tensor:
        """Every layer after the first (whose output h is, pre-activation)."""
        for w, b in self._tail_params(frozen):
            h = nn.functional.linear(torch.relu(h), w, b)
        return torch.sigmoid(h)

    def _expose(self, rgb: torch.Tensor, image_ids: torch.Tensor | None, frozen: bool = False) -> torch.Tensor:
        """rgb (N, 3) or (N, D, 3) -> gain x rgb + offset of each point's image (the images' mean for None)."""
        if self.exposure is None:
            return rgb
        ex = self.exposure.detach() if frozen else self.exposure
        e = ex.mean(0)[None].expand(rgb.shape[0], -1) if image_ids is None else ex[image_ids]
        if rgb.dim() == 3:
            e = e[:, None]
        return rgb * torch.exp(e[..., :3]) + e[..., 3:]

    def forward(self, x, z, normal, view_dir, image_ids: torch.Tensor | None) -> torch.Tensor:
        """image_ids (N,) long, or None for the mean appearance embedding (evaluation, mesh colours)."""
        return self._expose(self._tail(self.layers[0](self._inputs(x, z, normal, view_dir, image_ids))), image_ids)

    def forward_draws(self, x, z, normal, normals_n, view_dir, image_ids: torch.Tensor | None,
                      frozen: bool = False) -> torch.Tensor:
        """Colours for several normals per point: normals_n (N, D, 3) -> (N, D, 3); the rest as in forward.
        frozen: the network's parameters and the mean-normal inputs get no gradient (only normals_n does).

        The first layer is linear in its input, so it runs once at the mean normal and each draw adds only
        W_normal (n_d - n): the same values as D full forwards, with the widest matmul done once; the layers
        after it run in cache-sized chunks (fields/draw_tail.py)."""
        keep = (lambda t: t.detach()) if frozen else (lambda t: t)
        first = self.layers[0]
        w_hat = keep(first.weight_hat())
        with torch.set_grad_enabled(torch.is_grad_enabled() and not frozen):
            h0 = nn.functional.linear(self._inputs(x, z, normal, view_dir, image_ids), w_hat, first.lin.bias)
        i = x.shape[-1] + z.shape[-1]
        dn = normals_n - keep(normal)[:, None]
        if h0.device.type not in CHUNKED_DEVICES:  # a GPU is not memory-bound here; chunks would only add launches
            rgb = self._tail(h0[:, None] + torch.einsum("ndk,hk->ndh", dn, w_hat[:, i : i + 3]), frozen)
        else:
            tail = self._tail_params(frozen)
            rgb = draw_tail(h0, dn, w_hat[:, i : i + 3], [w for w, _ in tail], [b for _, b in tail])
        return self._expose(rgb, image_ids, frozen)

    def lipschitz_loss(self) -> torch.Tensor:
        """prod_i softplus(kappa_i) (supp. eq. 7)."""
        out = torch.ones((), device=self.layers[0].kappa.device)
        for layer in self.layers:
            out = out * layer.bound()
        return out
