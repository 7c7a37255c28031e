"""What every off-policy algorithm shares: a gradient step split into *compute* and *apply*.

`local_update(data, iteration)` = `compute_gradients` then `apply_gradients`. The distributed trainers call the two
halves in different processes: `get_remote_update_info` returns the gradients (plain tensors, picklable) and any
statistics the step updates; `remote_update` applies them. Both paths run the same code, so a gradient computed in one
process and applied in another yields the same parameters as a local update.

A subclass defines, in its own file, only its math:
- `__init__(**kwargs)`: builds `self.networks` (an ApproxContainer holding networks, targets and `optimizers`);
- `compute_gradients(data, iteration) -> (info, stats)`: zero grads, backward the losses so that `.grad` is set on
  the parameters of every optimizer that steps at this iteration; `info` is a dict of floats for logging, `stats` a
  dict of tensors (running statistics) to store on apply;
- `optimizers_to_step(iteration) -> list[str]`: names in `self.networks.optimizers` to step;
- `after_step(iteration)`: Polyak targets etc.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

import torch
from torch import nn

Batch = dict[str, torch.Tensor]


class ApproxContainerBase(nn.Module):
    """Networks, target networks, entropy coefficient and running statistics (as buffers) of one algorithm.

    `optimizers` is a plain dict (not part of `state_dict`); the algorithm's `checkpoint_state` saves them.
    """

    def __init__(self) -> None:
        super().__init__()
        self.optimizers: dict[str, torch.optim.Optimizer] = {}

    @abstractmethod
    def act(self, obs: torch.Tensor, deterministic: bool) -> torch.Tensor:
        """Actions in [-1, 1] for a batch of observations: exploration when not deterministic."""

    def estimate_q(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """The critic's estimate of E[return] at (obs, act), shape [B], in SCALED reward units (the units of the
        rewards the critic was trained on: raw reward * reward_scale). The evaluator's value-bias check divides it
        by reward_scale and compares it with the Monte-Carlo return of the unscaled rewards."""
        raise NotImplementedError(
            f"{type(self).__name__} does not implement estimate_q(obs, act) (the critic's estimate of E[return] "
            f"in scaled reward units, shape [B]) that the evaluator's value-bias check needs; implement it in the "
            f"container or set record_value_bias=False")

    def optimized_parameters(self, name: str) -> list[nn.Parameter]:
        return [p for group in self.optimizers[name].param_groups for p in group["params"]]


STAT_RULE_NAMES = ("ema", "count", "min", "max", "newest")


class AlgorithmBase(ABC):
    networks: ApproxContainerBase
    # The algorithm keys (config.KEYS with algorithm_key) that this instance and its networks read and that have an
    # effect with the choices made (a network lists its arguments without effect in `unused_args`); train.build warns
    # about the given keys outside it. None: not declared (a plugin), no check.
    keys_read: set[str] | None = None
    # How each statistic that compute_gradients returns combines when its update was computed in another process
    # (the Ray trainers' learners), by buffer name (the part after the last dot): "ema" (a running estimate: the
    # default), "count", "min" / "max" (the two sides of an envelope) or "newest" (a value kept for logging).
    # STAT_UNSET: the value that means "no estimate yet" (the first batch sets it).
    STAT_RULES: dict[str, str] = {}
    STAT_UNSET: dict[str, float] = {}

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        bad = {k: v for k, v in cls.STAT_RULES.items() if v not in STAT_RULE_NAMES}
        if bad:  # an unknown rule fell back to "ema" silently
            raise TypeError(f"{cls.__name__}.STAT_RULES {bad}; allowed rules: {', '.join(STAT_RULE_NAMES)}")

    @abstractmethod
    def compute_gradients(self, data: Batch, iteration: int) -> tuple[dict[str, float], dict[str, torch.Tensor]]:
        ...

    @abstractmethod
    def optimizers_to_step(self, iteration: int) -> list[str]:
        ...

    def after_step(self, iteration: int) -> None:
        """Hook after the optimizer steps (target networks); default: nothing."""

    def config_defaults(self) -> dict[str, Any]:
        """Keys left to defaults that config.json records beside the given ones, so that the run rebuilds (and
        resumes) as it was built even if a default changes later: here the network arguments (`network_args`)."""
        return dict(getattr(self, "network_args", {}))

    # ---- the shared compute / apply machinery ----
    def zero_grad(self) -> None:
        for opt in self.networks.optimizers.values():
            opt.zero_grad(set_to_none=True)

    def apply_gradients(self, iteration: int, stats: dict[str, torch.Tensor]) -> None:
        with torch.no_grad():
            for name, value in stats.items():  # buffer names, dotted for nested ones ("q1.z_mean")
                self.networks.get_buffer(name).copy_(value)
        for name in self.optimizers_to_step(iteration):
            self.networks.optimizers[name].step()
        self.after_step(iteration)

    def local_update(self, data: Batch, iteration: int) -> dict[str, float]:
        info, stats = self.compute_gradients(data, iteration)
        self.apply_gradients(iteration, stats)
        return info

    def get_remote_update_info(self, data: Batch, iteration: int) -> tuple[dict[str, float], dict[str, Any]]:
        before = {k: v.detach().clone() for k, v in self.networks.named_buffers()}  # the step changes them in place
        info, stats = self.compute_gradients(data, iteration)
        grads = {
            name: [None if p.grad is None else p.grad.detach().clone() for p in self.networks.optimized_parameters(name)]
            for name in self.optimizers_to_step(iteration)
        }
        update_info = {"iteration": iteration, "grads": grads,
                       "stats": {k: v.detach().clone() for k, v in stats.items()},
                       "stats_before": {k: before[k] for k in stats}}
        return info, update_info

    def remote_update(self, update_info: dict[str, Any]) -> None:
        self.zero_grad()
        for name, grads in update_info["grads"].items():
            for p, g in zip(self.networks.optimized_parameters(name), grads, strict=True):
                p.grad = None if g is None else g.to(p.device).clone()
        stats = update_info["stats"]
        if "stats_before" in update_info:
            stats = self.merge_stale_stats(update_info["stats_before"], stats)
        self.apply_gradients(update_info["iteration"], stats)

    def stats_unset(self, values: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Per statistic in `values`, whether it holds no estimate yet (STAT_UNSET), as a bool tensor."""
        out = {}
        for k, v in values.items():
            unset = self.STAT_UNSET.get(k.rsplit(".", 1)[-1])
            out[k] = torch.zeros((), dtype=torch.bool, device=v.device) if unset is None else v == unset
        return out

    def merge_stale_stats(self, before: dict[str, torch.Tensor],
                          new: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """The statistics of an update computed elsewhere, moved onto this copy's current ones. A learner changed
        them from `before` (the values in the weights it was sent) to `new`; the async trainer's other learners may
        have moved them on since, and storing `new` as it is would undo their steps. So its change is added to the
        current value ("ema", "count"); an envelope takes a new extreme as it is ("min", "max"); "newest" is kept as
        sent. A statistic the learner started unset (its first batch set it) keeps the current value where that is
        set already. Where nothing moved on in between (the serial and sync cases) this returns `new`."""
        current = {k: self.networks.get_buffer(k).detach() for k in new}
        was_unset, is_unset = self.stats_unset(before), self.stats_unset(current)
        out = {}
        for k, v in new.items():
            cur = current[k]
            v, b = v.to(cur.device), before[k].to(cur.device)
            rule = self.STAT_RULES.get(k.rsplit(".", 1)[-1], "ema")
            step = torch.where(cur == b, v, cur + (v - b))  # exactly `new` where nothing moved in between
            if rule == "min":
                step = torch.where(v < b, torch.minimum(cur, v), step)
            elif rule == "max":
                step = torch.where(v > b, torch.maximum(cur, v), step)
            elif rule == "newest":
                step = v
            out[k] = torch.where(was_unset[k].to(cur.device), torch.where(is_unset[k], v, cur), step).to(cur.dtype)
        return out

    # ---- checkpointing: everything needed to resume exactly ----
    def checkpoint_state(self) -> dict[str, Any]:
        return {"networks": self.networks.state_dict(),
                "optimizers": {k: opt.state_dict() for k, opt in self.networks.optimizers.items()}}

    def load_checkpoint_state(self, state: dict[str, Any]) -> None:
        """Networks and optimizer moments from a checkpoint. The learning rates stay those this algorithm was built
        with: a resumed run's config (with its command-line overrides) says which rates it uses, and Adam's
        load_state_dict would otherwise bring back the checkpoint's."""
        saved, built = sorted(state["optimizers"]), sorted(self.networks.optimizers)
        if saved != built:  # e.g. auto_alpha changed: alpha's optimizer (and its learned log alpha) in one, not both
            raise ValueError(f"the checkpoint holds the optimizers {saved} but this config builds {built} (was "
                             f"auto_alpha changed? a resume keeps the run's auto_alpha)")
        self.networks.load_state_dict(state["networks"])
        for k, opt in self.networks.optimizers.items():
            rates = [group["lr"] for group in opt.param_groups]
            opt.load_state_dict(state["optimizers"][k])
            for group, lr in zip(opt.param_groups, rates):
                group["lr"] = lr
