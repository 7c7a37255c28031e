"""How well a DiffusionValueNet's reverse chain keeps the location of its return samples, at several fixed
normalisations, and what bootstrapping makes of the error.

Synthetic conditional returns z ~ N(f(s), 1) with f(s) = -17.5 + 12.5 tanh(w.s) in [-30, -5] (the crossroads'
range of returns); the DVN is trained on them directly (no bootstrapping), then the mean of 64 chain samples per
state is regressed on f(s). A slope k != 1 shrinks (k < 1) or stretches samples about the normalisation centre c.
DSAC-D's target z0 = r + gamma z' with such samples has the fixed point z* = (r + gamma (1 - k) c) / (1 - gamma k):
the weight on the centre, gamma (1 - k) / (1 - gamma k), is 0.73 for k = 0.973 at gamma = 0.99.

    python benchmarks/dvn_location_slope.py [--steps 3000] [--seeds 0,1] [--norms=-60:40,-20:10,-17.5:7.5]
        [--chain-targets return,residual]

--chain-targets: the DVN's chain_target ("return", the paper's model of z; "residual", the chain centred on the
mean head). For "residual" the chain slope measures head + residual samples.

Prints a markdown table (one row per normalisation and seed).
"""
from __future__ import annotations

import argparse
import os
import sys
import time

import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from gops_dsacd.apprfunc.diffusion_value_net import DiffusionValueNet  # noqa: E402

W = torch.tensor([1.0, -0.5, 0.3])


def true_mean(s: torch.Tensor) -> torch.Tensor:
    return -17.5 + 12.5 * torch.tanh(s @ W)


def fit_and_measure(shift: float, scale: float, steps: int, seed: int, hidden: int = 128,
                    num_steps: int = 10, chain_target: str = "return") -> dict[str, float]:
    """Train on synthetic returns, then the slope and error of the chain's sample means and of the mean head."""
    torch.manual_seed(seed)
    net = DiffusionValueNet(3, 1, hidden_sizes=(hidden, hidden), num_steps=num_steps, norm_mode="fixed",
                            norm_shift=shift, norm_scale=scale, mean_estimator="mean_head", sample_clip=12.0,
                            chain_target=chain_target)
    opt = torch.optim.Adam(net.parameters(), lr=3e-4)
    for _ in range(steps):
        s, a = torch.randn(256, 3), torch.rand(256, 1) * 2 - 1
        loss = net.loss(s, a, true_mean(s) + torch.randn(256))
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        s, a = torch.randn(512, 3), torch.rand(512, 1) * 2 - 1
        chain, head, truth = net.sample(s, a, n=64).mean(1), net.mean_q(s, a), true_mean(s)

    def slope(x: torch.Tensor) -> float:
        return float(torch.cov(torch.stack([x, truth]))[0, 1] / truth.var())

    return {"chain_slope": slope(chain), "chain_abs_err": float((chain - truth).abs().mean()),
            "head_slope": slope(head), "head_abs_err": float((head - truth).abs().mean())}


def centre_weight(k: float, gamma: float = 0.99) -> float:
    """Weight of the normalisation centre in the bootstrapped fixed point with chain slope k."""
    return gamma * (1.0 - k) / (1.0 - gamma * k)


def main(argv: list[str] | None = None) -> str:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--seeds", default="0")
    p.add_argument("--norms", default="-60:40,-20:10,-17.5:7.5", help="shift:scale pairs (use --norms=...)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--chain-targets", default="return", help="comma list of return, residual")
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)
    lines = ["| chain target | shift / scale | seed | chain slope | centre weight at gamma 0.99 | "
             "chain mean abs error | "
             "head slope | head abs error | s |", "|---|---|---|---|---|---|---|---|---|"]
    for chain_target, pair in ((c, p) for c in a.chain_targets.split(",") for p in a.norms.split(",")):
        shift, scale = (float(v) for v in pair.split(":"))
        for seed in (int(v) for v in a.seeds.split(",")):
            t0 = time.perf_counter()
            r = fit_and_measure(shift, scale, a.steps, seed, chain_target=chain_target)
            lines.append(f"| {chain_target} | {shift:g} / {scale:g} | {seed} | {r['chain_slope']:.3f} | "
                         f"{centre_weight(r['chain_slope']):+.2f} | {r['chain_abs_err']:.2f} | "
                         f"{r['head_slope']:.3f} | {r['head_abs_err']:.2f} | {time.perf_counter() - t0:.0f} |")
            print(lines[-1], flush=True)
    return "\n".join(lines)


if __name__ == "__main__":
    print(main())
