"""Free space in front of a plain backdrop (objects without masks): which pixels are claimed, and the term."""

from __future__ import annotations

import json

import numpy as np
import torch

from neudon_core.method.config import resolve_config
from neudon_core.train import losses as L
from neudon_core.train.backgrounds import backdrop_mask


def test_backdrop_is_what_connects_to_the_border_in_its_colour():
    img = np.ones((40, 50, 3))
    img[10:30, 15:35] = (0.8, 0.2, 0.1)  # the object
    img[15:25, 20:30] = 1.0  # a white part inside it: not reached from the border
    img[0:3, 40:50] = (0.97, 0.96, 0.98)  # the backdrop's noise within the tolerance
    m = backdrop_mask(img)
    assert m[0, 0] and m[1, 45] and m[39, 49]
    assert not m[10:30, 15:35].any()
    assert m.sum() == 40 * 50 - 20 * 20


def test_free_space_term_is_zero_on_empty_rays_and_grows_with_opacity():
    assert float(L.free_space(torch.zeros(8))) == 0.0
    leaf = torch.tensor([0.1, 0.5, 0.9], requires_grad=True)
    v = L.free_space(leaf)
    v.backward()
    assert float(v) > 0 and bool((leaf.grad > 0).all())


def test_fit_of_an_unmasked_object_logs_the_backdrop_term(tmp_path):
    from neudon_core.synthetic.scenes import generate_scene
    from neudon_core.train import fit

    generate_scene(tmp_path / "s", "object", n_views=6, width=32, height=32, spp=1, progress=False, masks=False)
    cfg = resolve_config("baseline", "cpu", iters=4, overrides=["loss.backdrop=0.1", "train.eval_views=0", "train.rays=128"])
    assert fit(tmp_path / "s", tmp_path / "run", cfg, show_progress=False).status == "done"
    logs = [json.loads(line) for line in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    assert any(np.isfinite(rec.get("backdrop", np.nan)) for rec in logs)
