"""The mixture entropy of clipped noisy actions against the noise's std: what the entropy regulator sees.

    python benchmarks/clipped_noise_entropy.py            # d = 1 and 6, policy means 0, 0.95 and 1

The regulator fits its mixture to clip(a + lambda alpha N(0, I), -1, 1). Samples clipped onto a bound form a
component of variance reg_covar (1e-6), worth about -5.5 nats per dimension, so the estimate is not monotone in the
noise: where no noise std reaches the target, alpha grows at every alpha step (docs/results.md, "Entropy-estimate
interval and alpha").
"""
from __future__ import annotations

import argparse

import torch

from gops_dsacd.utils.gmm_entropy import gmm_entropy


def main(argv: list[str] | None = None) -> list[dict[str, float]]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--dims", type=int, nargs="+", default=[1, 6])
    p.add_argument("--means", type=float, nargs="+", default=[0.0, 0.95, 1.0])
    p.add_argument("--stds", type=float, nargs="+", default=[0.01, 0.03, 0.1, 0.3, 1.0, 3.0])
    p.add_argument("--states", type=int, default=64)
    p.add_argument("--samples", type=int, default=200)
    a = p.parse_args(argv)
    g = torch.Generator().manual_seed(0)
    rows = []
    print(f"| d | policy mean | H at noise std {' / '.join(f'{s:g}' for s in a.stds)} | target -0.9 d |")
    print("| --- | --- | --- | --- |")
    for d in a.dims:
        for mean in a.means:
            hs = []
            for std in a.stds:
                actions = (mean + std * torch.randn(a.states, a.samples, d, generator=g)).clamp(-1.0, 1.0)
                hs.append(float(gmm_entropy(actions, 3).mean()))
            rows.append({"d": d, "mean": mean, **{f"H_{s:g}": h for s, h in zip(a.stds, hs)}})
            print(f"| {d} | {mean:g} | {' / '.join(f'{h:.2f}' for h in hs)} | {-0.9 * d:.1f} |")
    return rows


if __name__ == "__main__":
    main()
