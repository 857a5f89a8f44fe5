#!/usr/bin/env python3
"""Dump every stage of the original MC-Stereo (PyTorch) on one stereo pair.

The folder it writes is laid out like ../shared/parity/case-a, so that
`mcstereo verify --dumps DIR --weights CKPT` can compare our port with the
original on any checkpoint (for instance the released trained weights).

Requirements (Python 3.8+): torch (tested with 2.13, CPU), timm==0.5.4,
opt_einsum, scipy, numpy, pillow, and a checkout of github.com/MiaoJieF/MC-Stereo
(pass its path with --repo). Nothing of that repository is copied here: it is
imported from the checkout at run time.

Example:
    python convert/dump_reference.py --repo ~/src/MC-Stereo \
        --checkpoint sceneflow.pth --left im0.png --right im1.png \
        --out dumps/motorcycle --iters 32 [--crop TOP LEFT H W]

The architecture flags are the original's own (train_stereo.py):
--feature_extractor, --n_gru_layers and --hidden_dims (in its order: the
1/16 level first). --random-seed N draws the weights with
convert/seeded_weights.py instead of reading --checkpoint (which is then
written, if given); --float64 runs the original in float64, to find crops
where no near-tie decides a pick; --full-iters and --lean choose what is
dumped, to keep fixtures small.
"""
import argparse
import json
import os
import sys
from types import SimpleNamespace

import numpy as np
import torch


def parse_args():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--repo", required=True, help="checkout of github.com/MiaoJieF/MC-Stereo")
    p.add_argument("--checkpoint", help=".pth state dict (DataParallel keys are fine); "
                   "with --random-seed, where to save the drawn one")
    p.add_argument("--random-seed", type=int, help="draw the weights (convert/seeded_weights.py)")
    p.add_argument("--feature_extractor", choices=["convnext", "resnet"], default="convnext")
    p.add_argument("--n_gru_layers", type=int, choices=[1, 2, 3], default=3)
    p.add_argument("--hidden_dims", type=int, nargs=3, default=[128] * 3)
    p.add_argument("--float64", action="store_true", help="run the original in float64")
    p.add_argument("--full-iters", type=int, nargs="+", default=[0, 5, 6, 15, 16],
                   help="iterations whose corr/net/delta/mask are dumped (and the last one)")
    p.add_argument("--lean", action="store_true",
                   help="upsampled disparities only where the iteration is fully dumped")
    p.add_argument("--left", required=True)
    p.add_argument("--right", required=True)
    p.add_argument("--out", required=True, help="folder to write the .npy dumps into")
    p.add_argument("--iters", type=int, default=32)
    p.add_argument("--crop", type=int, nargs=4, metavar=("TOP", "LEFT", "H", "W"),
                   help="crop both images first (H and W multiples of 32)")
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--full", action="store_true",
                   help="dump net/corr/delta/mask at every iteration, not only where the stage changes")
    return p.parse_args()


def stable_topk(x, k, dim=-1, largest=True, sorted=True):
    """torch.topk with ties broken toward the lower index, as the fixtures (and our port) do."""
    values, index = torch.sort(x, dim=dim, descending=largest, stable=True)
    return values.narrow(dim, 0, k), index.narrow(dim, 0, k)


def cpu_uniform_samples(_self, min_disparity, max_disparity, number_of_samples=10):
    """The original's UniformSampler asks for `tensor.get_device()`, which is -1 on
    the CPU; this computes the same samples with the same arithmetic on any device."""
    step = (max_disparity - min_disparity) / (number_of_samples - 1)
    index = torch.arange(0, number_of_samples, 1, device=min_disparity.device).view(number_of_samples, 1, 1)
    return min_disparity + step * index


def load_image(path, crop):
    from PIL import Image
    img = np.array(Image.open(path))
    if img.ndim == 2:
        img = np.tile(img[..., None], (1, 1, 3))
    img = img[..., :3].astype(np.uint8)
    if crop:
        top, left, h, w = crop
        img = img[top:top + h, left:left + w]
    return torch.from_numpy(img).permute(2, 0, 1).float()[None]


def original_model(repo, flags=None):
    """The original MCStereo module built with `flags` (the released configuration by default)."""
    sys.path.insert(0, repo)
    sys.path.insert(0, os.path.join(repo, "core"))
    import timm
    create = timm.create_model
    # The original asks timm for ImageNet weights; the checkpoint replaces them anyway.
    timm.create_model = lambda *a, **kw: create(*a, **{**kw, "pretrained": False})
    from core.mc_stereo import MCStereo
    import core.submodule
    core.submodule.UniformSampler.forward = cpu_uniform_samples
    flags = flags or {}
    args = SimpleNamespace(hidden_dims=list(flags.get("hidden_dims", [128] * 3)),
                           n_gru_layers=flags.get("n_gru_layers", 3), n_downsample=2,
                           feature_extractor=flags.get("feature_extractor", "convnext"),
                           mixed_precision=False, corr_levels=2,
                           corr_radius=4, shared_backbone=False, slow_fast_gru=False)
    return MCStereo(args)


def random_model(repo):
    return original_model(repo).eval()


def seeded_model(repo, flags, seed):
    """The original built with `flags`, every weight drawn from `seed`."""
    import seeded_weights
    model = original_model(repo, flags)
    seeded_weights.fill(model, seed)
    return model.eval()


def build_model(repo, checkpoint, flags=None):
    model = original_model(repo, flags)
    state = torch.load(checkpoint, map_location="cpu")
    for key in ("state_dict", "model"):
        if isinstance(state, dict) and key in state and isinstance(state[key], dict):
            state = state[key]
    state = {k[len("module."):] if k.startswith("module.") else k: v for k, v in state.items()}
    model.load_state_dict(state, strict=True)
    return model.eval()


class Recorder:
    """Forward hooks that keep what each stage saw and produced."""

    def __init__(self, model, full, full_iters=(0, 5, 6, 15, 16), levels=3, lean=False):
        self.arrays, self.itr, self.full = {}, 0, full
        self.dump_iters, self.levels, self.lean = set(full_iters), levels, lean
        model.fnet.register_forward_hook(self.on_fnet)
        model.cnet.register_forward_hook(self.on_cnet)
        for block in (model.update_block_0, model.update_block_1, model.update_block_2):
            block.register_forward_pre_hook(self.before_update)
            block.register_forward_hook(self.after_update)
        self.fmaps = []

    def put(self, name, t):
        self.arrays[name] = t.detach().cpu().numpy().copy()

    def on_fnet(self, _m, _inp, out):
        # The ResNet fnet runs once on the pair, ConvNeXt's once per image.
        for fmap in out if isinstance(out, (tuple, list)) else [out]:
            self.put("fmap_left" if not self.fmaps else "fmap_right", fmap)
            self.fmaps.append(fmap)

    def on_cnet(self, _m, _inp, out):
        # Levels past n_gru_layers (ConvNeXt's cnet makes all 3) are never read.
        for level, pair in enumerate(out[:self.levels]):
            for j, t in enumerate(pair):
                self.put(f"cnet_{level}_{j}", t)

    def wanted(self):
        return self.full or self.itr in self.dump_iters or self.itr == self.last

    def before_update(self, _m, args):
        net, _inp, corr, disp = args[0], args[1], args[2], args[3]
        self.put(f"it{self.itr:02d}_in_disp_topk", disp)
        if self.wanted():
            self.put(f"it{self.itr:02d}_in_corr", corr)
            for level, h in enumerate(net[:self.levels]):
                self.put(f"it{self.itr:02d}_in_net{level}", h)

    def after_update(self, _m, _args, out):
        net, mask, delta = out
        if self.wanted():
            for level, h in enumerate(net[:self.levels]):
                self.put(f"it{self.itr:02d}_out_net{level}", h)
            self.put(f"it{self.itr:02d}_out_delta_cost", delta)
            self.put(f"it{self.itr:02d}_out_mask", mask)
        self.itr += 1


def main():
    a = parse_args()
    if a.threads:
        torch.set_num_threads(a.threads)
    torch.topk = stable_topk
    flags = {"feature_extractor": a.feature_extractor, "n_gru_layers": a.n_gru_layers,
             "hidden_dims": a.hidden_dims}
    if a.random_seed is not None:
        model = seeded_model(a.repo, flags, a.random_seed)
        if a.checkpoint:
            torch.save(torch.nn.DataParallel(model).state_dict(), a.checkpoint)
    elif a.checkpoint:
        model = build_model(a.repo, a.checkpoint, flags)
    else:
        sys.exit("give --checkpoint or --random-seed")
    if a.float64:
        import reference_disparity
        reference_disparity.in_float64(model)
    import core.mc_stereo as mc
    rec = Recorder(model, a.full, a.full_iters, a.n_gru_layers, a.lean)
    rec.last = a.iters - 1
    build_volume = mc.build_correlation_volume

    def volume_hook(*args, **kw):
        v = build_volume(*args, **kw)
        rec.put("corr_volume", v)
        prob = torch.softmax(v.squeeze(1), dim=1)
        rec.arrays["init_topk_index"] = stable_topk(prob, 3, dim=1)[1].numpy().astype(np.int64)
        return v

    mc.build_correlation_volume = volume_hook
    dtype = torch.get_default_dtype()
    left, right = load_image(a.left, a.crop).to(dtype), load_image(a.right, a.crop).to(dtype)
    if left.shape != right.shape or left.shape[2] % 32 or left.shape[3] % 32:
        sys.exit(f"images must share one size with sides multiple of 32, got {tuple(left.shape)} and {tuple(right.shape)}")
    rec.put("image_left", left)
    rec.put("image_right", right)
    with torch.no_grad():
        predictions = model(left, right, iters=a.iters, test_mode=False)
    for i, up in enumerate(predictions):
        if not a.lean or i in rec.dump_iters or i == a.iters - 1:
            rec.put(f"it{i:02d}_disp_up", up)
    rec.put("disparity", predictions[-1])
    os.makedirs(a.out, exist_ok=True)
    manifest = {"source": "original MC-Stereo, dumped by convert/dump_reference.py", "torch": torch.__version__,
                "iters": a.iters, "crop": a.crop, "topk_ties": "lower index first",
                "checkpoint": a.checkpoint and os.path.abspath(a.checkpoint),
                "random_seed": a.random_seed, "flags": flags,
                "dtype": "float64" if a.float64 else "float32",
                "arrays": {k: {"shape": list(v.shape), "dtype": str(v.dtype)} for k, v in rec.arrays.items()}}
    for name, arr in rec.arrays.items():
        np.save(os.path.join(a.out, name + ".npy"), arr)
    with open(os.path.join(a.out, "manifest.json"), "w") as f:
        json.dump(manifest, f, indent=1)
    # Every key the original's state dict holds, as torch.save writes it from
    # nn.DataParallel: what a loader of this architecture must accept.
    with open(os.path.join(a.out, "state_dict.txt"), "w") as f:
        for key, t in model.state_dict().items():
            f.write(f"module.{key} {tuple(t.shape)} {str(t.dtype).replace('torch.', '')}\n")
    print(f"wrote {len(rec.arrays)} arrays to {a.out}")


if __name__ == "__main__":
    main()
