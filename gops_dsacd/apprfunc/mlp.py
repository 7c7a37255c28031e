"""Multi-layer perceptron approximate functions (GOPS `apprfunc/mlp.py` names and outputs).

Actions are always in [-1, 1]: the env wrapper scales them to the task's box, so no network needs action limits.
"""
from __future__ import annotations

import numbers
from typing import Sequence

import torch
from torch import nn
from torch.nn import functional as F

from gops_dsacd.apprfunc.activation import Mish

ACTIVATIONS: dict[str, type[nn.Module]] = {
    "relu": nn.ReLU, "gelu": nn.GELU, "mish": Mish, "tanh": nn.Tanh, "elu": nn.ELU,
    "linear": nn.Identity, "sigmoid": nn.Sigmoid, "softplus": nn.Softplus,
}


def get_activation(name: str, key: str = "hidden_activation") -> type[nn.Module]:
    """The activation module class for a config name ("relu", "gelu", ...); `key` names the argument in errors."""
    try:
        return ACTIVATIONS[name]
    except (KeyError, TypeError):
        raise ValueError(f"{key}={name!r}; allowed: {', '.join(map(repr, ACTIVATIONS))}") from None


def check_layer_sizes(sizes: Sequence[int], key: str = "hidden_sizes") -> None:
    """Each size an integer >= 1, else a ValueError naming `key` (a one-element list is shown as its value where
    the key is a single size, such as time_hidden)."""
    if any(isinstance(v, bool) or not isinstance(v, numbers.Integral) or v < 1 for v in sizes):
        shown = list(sizes) if key.endswith("sizes") else sizes[0]
        raise ValueError(f"{key}={shown!r}; allowed: " + ("integers >= 1" if key.endswith("sizes") else
                                                          "an integer >= 1"))


def mlp(sizes: Sequence[int], hidden_activation: str, output_activation: str = "linear",
        hidden_key: str = "hidden_sizes") -> nn.Sequential:
    """Linear layers sizes[0] -> ... -> sizes[-1], hidden_activation between them, output_activation at the end.
    hidden_key names the hidden sizes in the error for a size below 1 (0 built a network of constant output)."""
    check_layer_sizes(list(sizes[1:-1]), hidden_key)
    layers: list[nn.Module] = []
    for j in range(len(sizes) - 1):
        act = hidden_activation if j < len(sizes) - 2 else output_activation
        key = "hidden_activation" if j < len(sizes) - 2 else "output_activation"
        layers += [nn.Linear(sizes[j], sizes[j + 1]), get_activation(act, key)()]
    return nn.Sequential(*layers)


class DetermPolicy(nn.Module):
    """obs -> action in [-1, 1] (tanh on the output)."""
    role = "deterministic_policy"  # what algorithms check it against (common_parts.require_networks)

    def __init__(self, *, obs_dim: int, act_dim: int, hidden_sizes: Sequence[int] = (256, 256, 256),
                 hidden_activation: str = "gelu",
                 output_activation: str = "linear") -> None:
        super().__init__()
        self.pi = mlp([obs_dim, *hidden_sizes, act_dim], hidden_activation, output_activation)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.pi(obs))


class StochaPolicy(nn.Module):
    """obs -> logits = cat(mean, std), std = exp(clamp(log_std, min_log_std, max_log_std)).

    std_type: "mlp_shared" (one MLP with a 2*act_dim head), "mlp_separated" (a mean MLP and a log-std MLP),
    "parameter" (a state-independent log-std parameter).
    """
    role = "stochastic_policy"  # what algorithms check it against (common_parts.require_networks)

    STD_TYPES = ("mlp_shared", "mlp_separated", "parameter")

    def __init__(self, *, obs_dim: int, act_dim: int, hidden_sizes: Sequence[int] = (256, 256, 256),
                 hidden_activation: str = "gelu",
                 output_activation: str = "linear", std_type: str = "mlp_shared",
                 min_log_std: float = -20.0, max_log_std: float = 0.5) -> None:
        super().__init__()
        if std_type not in self.STD_TYPES:
            raise ValueError(f"unknown std_type {std_type!r}; allowed: {', '.join(self.STD_TYPES)}")
        if not min_log_std < max_log_std:  # else clamp returns max_log_std everywhere: a constant std, no gradient
            raise ValueError(f"min_log_std={min_log_std} must be below max_log_std={max_log_std} (a run's "
                             f"policy_min_log_std / policy_max_log_std; the defaults are -20 and 0.5)")
        self.std_type, self.act_dim = std_type, act_dim
        self.min_log_std, self.max_log_std = min_log_std, max_log_std
        sizes = [obs_dim, *hidden_sizes]
        if std_type == "mlp_shared":
            self.policy = mlp([*sizes, 2 * act_dim], hidden_activation, output_activation)
        else:
            self.mean = mlp([*sizes, act_dim], hidden_activation, output_activation)
            if std_type == "mlp_separated":
                self.log_std = mlp([*sizes, act_dim], hidden_activation, output_activation)
            else:
                self.log_std_param = nn.Parameter(torch.zeros(1, act_dim))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        if self.std_type == "mlp_shared":
            mean, log_std = torch.chunk(self.policy(obs), 2, dim=-1)
        else:
            mean = self.mean(obs)
            # view(-1): the [1, d] parameter expands to one unbatched observation's [d] too
            log_std = self.log_std(obs) if self.std_type == "mlp_separated" else \
                self.log_std_param.view(-1).expand_as(mean)
        std = torch.clamp(log_std, self.min_log_std, self.max_log_std).exp()
        return torch.cat((mean, std), dim=-1)


class ActionValue(nn.Module):
    """(obs, act) -> Q, shape [B]."""
    role = "scalar_q"  # what algorithms check it against (common_parts.require_networks)

    def __init__(self, *, obs_dim: int, act_dim: int, hidden_sizes: Sequence[int] = (256, 256, 256),
                 hidden_activation: str = "gelu",
                 output_activation: str = "linear") -> None:
        super().__init__()
        self.q = mlp([obs_dim + act_dim, *hidden_sizes, 1], hidden_activation, output_activation)

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        return self.q(torch.cat((obs, act), dim=-1)).squeeze(-1)


class ActionValueDistri(nn.Module):
    """(obs, act) -> [B, 2] = (mean, std) of the return, std = softplus(raw) (DSAC-T)."""
    role = "gaussian_q"  # what algorithms check it against (common_parts.require_networks)

    def __init__(self, *, obs_dim: int, act_dim: int, hidden_sizes: Sequence[int] = (256, 256, 256),
                 hidden_activation: str = "gelu",
                 output_activation: str = "linear") -> None:
        super().__init__()
        self.q = mlp([obs_dim + act_dim, *hidden_sizes, 2], hidden_activation, output_activation)

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        mean, raw_std = torch.chunk(self.q(torch.cat((obs, act), dim=-1)), 2, dim=-1)
        return torch.cat((mean, F.softplus(raw_std)), dim=-1)


class StateValue(nn.Module):
    """obs -> V, shape [B]."""
    role = "state_value"  # what algorithms check it against (common_parts.require_networks)

    def __init__(self, *, obs_dim: int, act_dim: int, hidden_sizes: Sequence[int] = (256, 256, 256),
                 hidden_activation: str = "gelu",
                 output_activation: str = "linear") -> None:
        super().__init__()
        self.v = mlp([obs_dim, *hidden_sizes, 1], hidden_activation, output_activation)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.v(obs).squeeze(-1)
