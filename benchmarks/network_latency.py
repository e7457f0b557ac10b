"""Latency of the Y-network on this machine: one inference (E+T on the image and E+S on a
masked copy, batched as B = 2), E+T alone, and one TTT step (the same forward in train mode,
L_uss + 1e-3 · smoothness, backward through E, T and S, an Adam step) with fused and for-loop
Adam; B = 1, 64 × 224, two torch threads, the median of 200 calls after 20 warm-up calls.

Usage: ``python benchmarks/network_latency.py`` (no options; ``--help`` prints this)
"""

import argparse
import time

import torch

from ut3_gym.model import (
    ModelConfig,
    UT3Net,
    apply_mask,
    patch_normalize,
    random_patch_mask,
    smoothness_loss,
    uss_loss,
)


def main(argv=None):
    argparse.ArgumentParser(
        prog="python benchmarks/network_latency.py",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    ).parse_args(argv)
    torch.set_num_threads(2)
    torch.manual_seed(0)
    cfg = ModelConfig()
    net = UT3Net(cfg)
    g, x = torch.Generator().manual_seed(0), torch.rand(1, 3, 64, 224)

    def ttt_step(opt):
        net.train()
        mask = random_patch_mask(1, 64, 224, cfg.mask_ratio, cfg.mask_patch, g)
        feats = net.encode(torch.cat([x, apply_mask(x, mask)]))  # clean and masked as B = 2
        depth = net.predict_depth([f[:1] for f in feats])
        rec = net.reconstruct([f[1:] for f in feats])
        target = patch_normalize(x, cfg.norm_patch)
        loss = uss_loss(rec.mu, rec.sigma, target, mask) + 1e-3 * smoothness_loss(depth.disp, x)
        opt.zero_grad()
        loss.backward()
        opt.step()

    @torch.inference_mode()
    def inference():
        net.eval()
        mask = random_patch_mask(1, 64, 224, cfg.mask_ratio, cfg.mask_patch, g)
        feats = net.encode(torch.cat([x, apply_mask(x, mask)]))
        net.predict_depth([f[:1] for f in feats])
        net.reconstruct([f[1:] for f in feats])

    @torch.inference_mode()
    def depth_only():
        net.eval()
        net(x)

    fused = torch.optim.Adam(net.parameters(), lr=1e-4, fused=True)
    plain = torch.optim.Adam(net.parameters(), lr=1e-4)
    print(f"inference {ms(inference):.1f} ms, E+T only {ms(depth_only):.1f} ms")
    print(f"TTT step, fused Adam {ms(lambda: ttt_step(fused)):.1f} ms")
    print(f"TTT step, default Adam {ms(lambda: ttt_step(plain)):.1f} ms")


def ms(fn, n=200):
    """[ms] The median of ``n`` calls of ``fn`` after 20 warm-up calls."""
    for _ in range(20):
        fn()
    ts = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return 1e3 * sorted(ts)[n // 2]  # median


if __name__ == "__main__":
    main()
