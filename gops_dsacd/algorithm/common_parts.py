"""Pieces that SAC, TD3 and DSAC-T build the same way: twin critics with targets, a policy, the entropy coefficient,
and the delayed schedule (critics every update; policy, alpha and Polyak targets every `delay_update` updates).
"""
from __future__ import annotations

import copy
import math
import warnings
from contextlib import contextmanager
from typing import Any, Callable, Iterable, Iterator

import torch
from torch import nn

from gops_dsacd.algorithm.base import AlgorithmBase, ApproxContainerBase
from gops_dsacd.algorithm.entropy_regulator import NOISE_KEYS, EntropyRegulator
from gops_dsacd.create_pkg.create_apprfunc import (APPRFUNC_REGISTRY, create_network, network_config_keys)
from gops_dsacd.utils.act_distribution import get_distribution_cls
from gops_dsacd.utils.common import get_device, polyak_update, set_requires_grad
from gops_dsacd.utils.config import RecordingKwargs, check_mirror_signs, keys_read_by

BATCH_KEYS = ("obs", "act", "rew", "obs2", "done")


def target_copy(net: nn.Module) -> nn.Module:
    """A deep copy that only Polyak averaging changes (no gradients)."""
    target = copy.deepcopy(net)
    set_requires_grad(target.parameters(), False)
    return target


def fused_adam(params: Iterable[nn.Parameter], lr: float) -> torch.optim.Adam:
    """Adam with the fused kernel: one pass over all of a network's tensors instead of a Python loop over them
    (measured at HalfCheetah sizes, 1 thread: DSAC-T update 21.6 -> 20.1 ms, DACER 99.8 -> 95.3 ms). Same state
    dict as plain Adam, so checkpoints load either way."""
    return torch.optim.Adam(params, lr=lr, fused=True)


class ActorTwinCritic(ApproxContainerBase):
    """q1, q2 (value network), q1_target, q2_target, policy and optionally policy_target; Adam "q1", "q2", "policy".

    Networks come from the `value_*` and `policy_*` keys; `default_lr` is used where the learning rates are not given.
    """

    def __init__(self, kwargs: dict[str, Any], *, policy_target: bool, default_lr: float,
                 default_distribution: str) -> None:
        super().__init__()
        kwargs = RecordingKwargs.of(kwargs)
        self.defaults_read = kwargs  # its `recorded()` defaults go to config.json (DelayedActorCriticAlgorithm)
        self.q1 = create_network("value", kwargs)
        self.q2 = create_network("value", kwargs)
        self.q1_target, self.q2_target = target_copy(self.q1), target_copy(self.q2)
        self.policy = create_network("policy", kwargs)
        self.policy_target = target_copy(self.policy) if policy_target else None
        self.action_distribution_cls = get_distribution_cls(kwargs.get("policy_act_distribution", "default"),
                                                            default_distribution)
        value_lr = kwargs.get("value_learning_rate", default_lr)
        # the algorithm keys read here (the networks' own are their constructors' arguments): see AlgorithmBase
        self.keys_read = {"value_learning_rate", "policy_learning_rate"}
        self.optimizers = {"q1": fused_adam(self.q1.parameters(), value_lr),
                           "q2": fused_adam(self.q2.parameters(), value_lr),
                           "policy": fused_adam(self.policy.parameters(), kwargs.get("policy_learning_rate", default_lr))}

    def create_action_distributions(self, logits: torch.Tensor) -> Any:
        return self.action_distribution_cls(logits)

    def target_pairs(self) -> list[tuple[nn.Module, nn.Module]]:
        pairs = [(self.q1_target, self.q1), (self.q2_target, self.q2)]
        return pairs + ([(self.policy_target, self.policy)] if self.policy_target is not None else [])

    @torch.no_grad()
    def estimate_q(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """min(Q1, Q2)(obs, act), shape [B], in scaled reward units: the pessimistic value the algorithms act on
        (SAC's and DSAC-T's actor loss and every TD target take the min of the twins; TD3's actor uses Q1 alone,
        its targets the min). A distributional critic (ActionValueDistri, output [B, 2] = (mean, std)) contributes
        its mean column [..., 0]; a scalar critic (ActionValue, or DSAC-D's DiffusionValueNet, whose forward is its
        mean estimate; output [B]) its value. For SAC and DSAC-T it is the soft value (it includes the discounted
        entropy bonus of later steps) of the stochastic policy."""
        q1, q2 = self.q1(obs, act), self.q2(obs, act)
        if q1.shape != act.shape[:-1]:  # [B, 2]: (mean, std) of the return
            q1, q2 = q1[..., 0], q2[..., 0]
        return torch.min(q1, q2)

    @contextmanager
    def critics_frozen(self) -> Iterator[None]:
        """Inside: the critics' parameters take no gradient, so the actor loss leaves their .grad untouched."""
        params = [*self.q1.parameters(), *self.q2.parameters()]
        set_requires_grad(params, False)
        try:
            yield
        finally:
            set_requires_grad(params, True)


class StochasticActorTwinCritic(ActorTwinCritic):
    """ActorTwinCritic with a sampling policy and an entropy coefficient log_alpha (optimizer "alpha" if auto).

    A Gaussian policy gives log pi; a policy without a log-density (DiffusionNet, `has_log_prob = False`) gets
    DACER's entropy regulator instead: exploration noise lambda * alpha and alpha driven by the mixture entropy.
    """

    def __init__(self, kwargs: dict[str, Any], *, policy_target: bool, default_lr: float) -> None:
        kwargs = RecordingKwargs.of(kwargs)  # the reads below are recorded with those of ActorTwinCritic
        super().__init__(kwargs, policy_target=policy_target, default_lr=default_lr,
                         default_distribution="TanhGaussDistribution")
        self.policy_has_log_prob = getattr(self.policy, "has_log_prob", True)
        self.regulator = None if self.policy_has_log_prob else EntropyRegulator(kwargs)
        auto_alpha = kwargs.get("auto_alpha", True)
        # the regulator's alpha scales exploration noise: DACER starts it at 3 and moves it with a larger step
        alpha0, alpha_lr = (0.2, 3e-4) if self.policy_has_log_prob else (3.0, 3e-2)
        # A parameter even when fixed, so that state_dict has the same keys either way.
        self.log_alpha = nn.Parameter(torch.tensor(math.log(kwargs.get("alpha", alpha0))), requires_grad=auto_alpha)
        self._fixed_log_alpha = None if auto_alpha else float(self.log_alpha)
        if auto_alpha:
            self.optimizers["alpha"] = torch.optim.Adam([self.log_alpha], lr=kwargs.get("alpha_learning_rate", alpha_lr))
        self.keys_read |= {"auto_alpha", "alpha"} | ({"alpha_learning_rate"} if auto_alpha else set())
        if self.policy_has_log_prob:
            self.keys_read |= {"policy_act_distribution"}
        else:  # a fixed alpha reads only the noise scale of the regulator's keys (no estimate, no target)
            self.keys_read |= self.regulator.keys_read if auto_alpha else NOISE_KEYS

    def load_state_dict(self, state_dict: Any, strict: bool = True, assign: bool = False) -> Any:
        """nn.Module's, except that a fixed alpha (auto_alpha False) stays the configured one: networks saved by a
        run with another alpha (a resume with --alpha, ini_network_dir) must not bring theirs back."""
        result = super().load_state_dict(state_dict, strict=strict, assign=assign)
        if self._fixed_log_alpha is not None:
            with torch.no_grad():
                self.log_alpha.fill_(self._fixed_log_alpha)
        return result

    def sample_action(self, obs: torch.Tensor, policy: nn.Module | None = None,
                      noisy: bool = False) -> tuple[torch.Tensor, torch.Tensor | None]:
        """A reparameterised action and its log pi (None for a policy without a log-density; `noisy` then adds
        the regulator's exploration noise)."""
        policy = self.policy if policy is None else policy
        if self.policy_has_log_prob:
            return self.create_action_distributions(policy(obs)).rsample()
        action = policy(obs)
        return (self.regulator.add_noise(action, self.log_alpha.detach().exp()) if noisy else action), None

    @torch.no_grad()
    def act(self, obs: torch.Tensor, deterministic: bool) -> torch.Tensor:
        if not self.policy_has_log_prob:  # evaluation drops only the added noise; the chain samples as usual
            action = self.policy.act(obs)
            return action if deterministic else self.regulator.add_noise(action, self.log_alpha.exp())
        dist = self.create_action_distributions(self.policy(obs))
        action = dist.mode() if deterministic else dist.sample_action()
        return action.clamp(-1.0, 1.0)  # a no-op for tanh-Gauss; bounds a plain Gaussian


ROLES = {"deterministic_policy": ("a deterministic policy", "MLP/DetermPolicy"),  # role: (what it is, built-in)
         "stochastic_policy": ("a Gaussian policy", "MLP/StochaPolicy"),
         "diffusion_policy": ("a diffusion policy", "DIFFUSION/DiffusionNet"),
         "scalar_q": ("a scalar Q network", "MLP/ActionValue"),
         "gaussian_q": ("a Gaussian return distribution", "MLP/ActionValueDistri"),
         "diffusion_q": ("a diffusion value network", "DIFFUSION/DiffusionValueNet"),
         "state_value": ("a state-value network", "MLP/StateValue")}
LOG_PROB_DISTRIBUTIONS = ("TanhGaussDistribution", "GaussDistribution")


def require_networks(algorithm: str, kwargs: dict[str, Any], value: tuple[str, ...],
                     policy: tuple[str, ...]) -> None:
    """ValueError, before anything is built, when the value or policy network configured is not of a role (the
    class attribute `role`) the algorithm's math reads; such a run used to crash after its first evaluation with a
    shape error, or to train something else silently. A network class without a `role` (a plugin) is let through.
    A Gaussian policy also needs a distribution with a log-density. A wrong value and policy network are named
    together, a line each."""
    wrong = []
    for key, allowed in (("value", value), ("policy", policy)):
        name = f"{kwargs[key + '_func_type']}/{kwargs[key + '_func_name']}"
        role = network_role(kwargs, key)
        if role is not None and role not in allowed:
            wanted = " or ".join(f"{ROLES[r][0]} ({ROLES[r][1]})" for r in allowed)
            wrong.append(f"{algorithm} takes as {key}_func_type/{key}_func_name {wanted}; got {name!r}, "
                         f"{ROLES[role][0] if role in ROLES else role}")
    if wrong:
        raise ValueError("\n".join(wrong))
    if network_role(kwargs, "policy") == "stochastic_policy":
        dist = kwargs.get("policy_act_distribution", "default")
        dist = "TanhGaussDistribution" if dist == "default" else dist  # the stochastic actors' own default
        if dist not in LOG_PROB_DISTRIBUTIONS:
            raise ValueError(f"{algorithm} with a Gaussian policy needs policy_act_distribution in "
                             f"{', '.join(LOG_PROB_DISTRIBUTIONS)} (or default, the first); got {dist!r}")
        if dist == "GaussDistribution":
            warnings.warn(f"{algorithm} with policy_act_distribution='GaussDistribution': its samples are not "
                          "squashed, so the TD target and the actor loss evaluate the critic at actions outside "
                          "[-1, 1] (the env and the buffer get them clipped), where it only extrapolates; "
                          "'TanhGaussDistribution' (the default) keeps them inside", stacklevel=3)


def network_class(kwargs: dict[str, Any], net: str) -> type:
    """The class configured as `net` ("value" or "policy"), read off the registry without building it."""
    # the keys named in the error: half a pair given completes to a pair that may not exist
    cls, _ = APPRFUNC_REGISTRY.get(f"{kwargs[net + '_func_type']}/{kwargs[net + '_func_name']}",
                                   key_name=f"{net}_func_type/{net}_func_name")
    return cls


def network_role(kwargs: dict[str, Any], net: str) -> str | None:
    """The `role` of the class configured as `net` (None for a class without one, a plugin)."""
    return getattr(network_class(kwargs, net), "role", None)


def policy_has_log_prob(kwargs: dict[str, Any]) -> bool:
    """Whether the configured policy class has a log-density."""
    return getattr(network_class(kwargs, "policy"), "has_log_prob", True)


ACTOR_WEIGHT_SCALES = ("state", "batch")
ACTOR_LOSSES = ("reparameterised", "weighted_denoising")  # the second for diffusion policies only


def refuse_actor_entropy_weight(algorithm: str, kwargs: dict[str, Any]) -> None:
    """The kernel entropy bonus is DSACT's and DACER's (a diffusion policy under their actor loss); elsewhere a
    weight > 0 would be silently ignored, so it is an error."""
    if kwargs.get("actor_entropy_weight", 0.0) > 0:
        raise ValueError(f"actor_entropy_weight={kwargs['actor_entropy_weight']}: {algorithm} does not read it; it "
                         "is read by DSACT and DACER with a diffusion policy")


NEXT_ACTION_POLICIES = ("target", "online", "target_noisy")


class DelayedActorCriticAlgorithm(AlgorithmBase):
    """Construction, schedule and batch handling of the three algorithms; the subclass calls `setup` first."""

    networks: ActorTwinCritic

    def setup(self, container_cls: type[ActorTwinCritic], kwargs: dict[str, Any], *, delay_update: int) -> None:
        """The keys every one of them reads (gamma, tau, delay_update, policy_update_start, enable_cuda), then the
        networks. kwargs: the algorithm's RecordingKwargs, whose defaults handed out go to config.json
        (`config_defaults`; a plain dict records none of the algorithm's own)."""
        self.defaults_read = RecordingKwargs.of(kwargs)
        self.gamma = kwargs.get("gamma", 0.99)
        self.tau = kwargs.get("tau", 0.005)
        self.delay_update = kwargs.get("delay_update", delay_update)
        # critics alone before this update: an actor that follows an untrained critic's first slope can commit
        # to one mode of a multimodal task before the critic has seen both (docs/results.md)
        self.policy_update_start = kwargs.get("policy_update_start", 0)
        self.device = get_device(kwargs.get("enable_cuda", False))
        self.networks = container_cls(**kwargs).to(self.device)
        unused = {f"{key}_{arg}" for key, net in (("value", self.networks.q1), ("policy", self.networks.policy))
                  for arg in getattr(net, "unused_args", ())}  # constructor arguments without effect here
        # what the networks were built with, for config.json; not the arguments without effect, so that a resumed
        # run's config.json holds no key that the unread-key warning would name
        self.network_args = {k: v for k, v in network_config_keys(kwargs).items() if k not in unused}
        self.keys_read = {"gamma", "tau", "delay_update", "policy_update_start",
                          "enable_cuda"} | self.networks.keys_read | set(self.network_args)
        self.average_target_statistics = False  # DSAC-D: its DVNs' running statistics (utils/common.polyak_update)
        self.target_mirror = None  # (obs signs, act signs) with mirror_target_policy; see next_action
        if kwargs.get("mirror_target_policy", False):
            signs = check_mirror_signs(kwargs.get("buffer_mirror_obs_signs"), kwargs.get("buffer_mirror_act_signs"),
                                       kwargs["obsv_dim"], kwargs["action_dim"])
            if signs is None:
                raise ValueError("mirror_target_policy=True needs the symmetry: set buffer_mirror_obs_signs and "
                                 "buffer_mirror_act_signs (docs/environments.md)")
            self.target_mirror = tuple(torch.as_tensor(v, device=self.device) for v in signs)

    def config_defaults(self) -> dict[str, Any]:
        """The network arguments left to defaults, and the defaults that the algorithm and its container read for
        keys with an effect here (keys_read); a key read with two different defaults is left out."""
        read = RecordingKwargs({})
        read.absorb(self.defaults_read)
        read.absorb(getattr(self.networks, "defaults_read", RecordingKwargs({})))  # a plugin container: none
        read_here = keys_read_by(self)  # a plugin subclass's own keys count as read
        return {**{k: v for k, v in read.recorded().items() if k in read_here}, **self.network_args}

    def setup_next_action(self, kwargs: dict[str, Any], default: str) -> None:
        """`next_action_policy`, the policy that draws a' in the TD target: "target" the target policy as it is;
        "online" the online policy with the entropy regulator's exploration noise (DACER's choice); "target_noisy"
        the target policy with that noise, TD3's target smoothing at the regulator's scale lambda alpha (measured
        against DSAC-D's value overestimation, docs/results.md; a diffusion policy only: a policy with log pi
        samples its own noise)."""
        self.next_action_policy = kwargs.get("next_action_policy", default)
        self.keys_read |= {"next_action_policy", "mirror_target_policy"}  # next_action reads the mirror
        if self.next_action_policy not in NEXT_ACTION_POLICIES:
            raise ValueError(f"next_action_policy={self.next_action_policy!r}; allowed: "
                             f"{', '.join(map(repr, NEXT_ACTION_POLICIES))}")
        if self.next_action_policy == "target_noisy" and self.networks.policy_has_log_prob:
            raise ValueError("next_action_policy='target_noisy' adds the exploration noise of a policy without "
                             "log pi (DiffusionNet); this policy samples its own noise: allowed for it: 'target', "
                             "'online'")

    def td_next_action(self, obs2: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """a' (and log pi) for the TD target, from the policy and noise `next_action_policy` names."""
        online = self.next_action_policy == "online"
        policy = self.networks.policy if online else self.networks.policy_target
        return self.next_action(obs2, policy, noisy=self.next_action_policy != "target")

    def next_action(self, obs2: torch.Tensor, policy: nn.Module, noisy: bool
                    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The TD target's next action (and log pi): networks.sample_action at s', or, with `mirror_target_policy`,
        from the mirror-symmetrised policy: for a random half of the rows the mirror image M_a pi(M_s s').

        Why: with mirrored transitions alone the critic still learns Q of the policy as it is, and a policy that
        leans to one side makes that side worth more under itself (docs/results.md). Q of the symmetrised policy is
        symmetric. A reflection keeps densities, so log pi needs no correction. Not the paper's method."""
        if self.target_mirror is None:
            return self.networks.sample_action(obs2, policy, noisy=noisy)
        obs_signs, act_signs = self.target_mirror
        flip = torch.rand(obs2.shape[0], 1, device=obs2.device) < 0.5
        act2, log_prob2 = self.networks.sample_action(torch.where(flip, obs2 * obs_signs, obs2), policy, noisy=noisy)
        return torch.where(flip, act2 * act_signs, act2), log_prob2

    def setup_actor_loss(self, kwargs: dict[str, Any]) -> None:
        """`actor_loss`: "reparameterised" (the algorithm's own) or "weighted_denoising" (a diffusion policy only;
        see weighted_denoising_loss), with its keys. For DSACT, DACER and DSACD; SAC and TD3 call refuse_actor_loss."""
        self.actor_loss_kind = kwargs.get("actor_loss", "reparameterised")
        self.actor_candidates = kwargs.get("actor_candidates", 16)
        self.actor_uniform_candidates = kwargs.get("actor_uniform_candidates", 16)
        self.actor_weight_temperature = kwargs.get("actor_weight_temperature", 0.5)
        self.actor_weight_scale = kwargs.get("actor_weight_scale", "state")
        if self.actor_loss_kind not in ACTOR_LOSSES:
            raise ValueError(f"actor_loss={self.actor_loss_kind!r}; allowed: {', '.join(map(repr, ACTOR_LOSSES))}")
        if not self.networks.policy_has_log_prob:  # a Gaussian policy takes only its own actor loss
            self.keys_read.add("actor_loss")
        if self.actor_loss_kind != "weighted_denoising":
            return
        self.keys_read |= {"actor_candidates", "actor_uniform_candidates", "actor_weight_temperature",
                           "actor_weight_scale"}
        # no gradient goes through the policy's chain under this loss: how the chain's clip passes one is unread
        self.keys_read.discard("policy_clip_gradient")
        self.network_args.pop("policy_clip_gradient", None)  # config.json records only what has an effect
        if self.networks.policy_has_log_prob:
            raise ValueError("actor_loss='weighted_denoising' fits a diffusion policy (DiffusionNet) by its own "
                             "loss; a Gaussian policy has its own actor loss")
        for key in ("actor_candidates", "actor_uniform_candidates"):
            if not getattr(self, key) >= 0:
                raise ValueError(f"{key}={getattr(self, key)}; allowed: an integer >= 0")
        if not self.actor_weight_temperature > 0:
            raise ValueError(f"actor_weight_temperature={self.actor_weight_temperature}; allowed: a number > 0")
        if self.actor_weight_scale not in ACTOR_WEIGHT_SCALES:
            raise ValueError(f"actor_weight_scale={self.actor_weight_scale!r}; allowed: "
                             f"{', '.join(map(repr, ACTOR_WEIGHT_SCALES))}")
        if self.actor_candidates + self.actor_uniform_candidates < 2:
            raise ValueError(f"actor_candidates + actor_uniform_candidates = "
                             f"{self.actor_candidates + self.actor_uniform_candidates}; allowed: at least 2 (the "
                             "weights standardise Q over a state's candidates)")

    def refuse_actor_loss(self, kwargs: dict[str, Any]) -> None:
        """For the algorithms that have only their own actor loss (and their own TD target, so no
        mirror_target_policy): a request for another is an error, not ignored."""
        if kwargs.get("mirror_target_policy", False):
            raise ValueError(f"mirror_target_policy=True: {type(self).__name__} does not read it; it is read by "
                             "DSACT, DACER and DSACD")
        if kwargs.get("actor_loss", "reparameterised") != "reparameterised":
            raise ValueError(f"actor_loss={kwargs['actor_loss']!r}: {type(self).__name__} has only its own actor "
                             "loss ('reparameterised'); 'weighted_denoising' is read by DSACT, DACER and DSACD")
        refuse_actor_entropy_weight(type(self).__name__, kwargs)

    def weighted_denoising_loss(self, obs: torch.Tensor, q_fn: Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
                                ) -> tuple[torch.Tensor, torch.Tensor]:
        """The policy's own diffusion loss on candidate actions, each weighted by softmax(z / tau) over its state's
        candidates; z is q_fn (the pessimistic mean Q, [B * C]) minus its state's mean, divided by its state's
        standard deviation (`actor_weight_scale="state"`) or by one standard deviation pooled over the batch
        ("batch"), tau = `actor_weight_temperature`. Candidates: `actor_candidates` samples of the policy and
        `actor_uniform_candidates` uniform draws in the box, per state.

        "state" makes every state equally sharp, however flat its Q is: a state where the action barely matters
        (the static obstacle far ahead) then follows the critic's noise. "batch" keeps such a state's weights near
        uniform and sharpens only where Q really differs between actions (a maximum-entropy policy's logic).

        Why: a maximum-likelihood fit covers every weighted mode, where -Q through the chain lets the split between
        equally good modes drift until one is gone (docs/results.md); the uniform draws give a lost mode mass back.
        Returns (loss, the mean effective sample size 1 / sum w^2 of the weights)."""
        policy = self.networks.policy
        with torch.no_grad():
            b, m, d = obs.shape[0], self.actor_candidates, policy.act_dim
            own = policy.sample(obs, n=m).reshape(b, m, d) if m > 0 else obs.new_empty(b, 0, d)
            uniform = obs.new_empty(b, self.actor_uniform_candidates, d).uniform_(-1.0, 1.0)
            cand = torch.cat((own, uniform), dim=1)  # [B, C, d]
            c = cand.shape[1]
            flat_obs, flat_act = obs.repeat_interleave(c, dim=0), cand.reshape(b * c, d)
            q = q_fn(flat_obs, flat_act).view(b, c)
            centred = q - q.mean(1, keepdim=True)
            scale = centred.std(1, keepdim=True) if self.actor_weight_scale == "state" else centred.std()
            z = centred / (scale + 1e-6)
            weights = torch.softmax(z / self.actor_weight_temperature, dim=1)
        per_candidate = policy.loss(flat_obs, flat_act, reduction="none").view(b, c)
        return (weights * per_candidate).sum(1).mean(), (1.0 / weights.square().sum(1)).mean()

    def is_policy_step(self, iteration: int) -> bool:
        return iteration >= self.policy_update_start and self.is_target_step(iteration)

    def is_target_step(self, iteration: int) -> bool:
        return iteration % self.delay_update == 0

    def batch(self, data: dict[str, torch.Tensor]) -> tuple[torch.Tensor, ...]:
        """obs, act, rew, obs2, done on the algorithm's device. rew and done must be [B]: a [B, 1] column would
        broadcast against the critics' [B] outputs into a [B, B] target without any error."""
        obs, act, rew, obs2, done = (data[k].to(self.device) for k in BATCH_KEYS)
        b = obs.shape[0]
        if rew.shape != (b,) or done.shape != (b,):
            raise ValueError(f"batch rew {tuple(rew.shape)} and done {tuple(done.shape)} for obs {tuple(obs.shape)}; "
                             f"allowed: shape ({b},) each (a buffer's sample must give one reward and flag per row)")
        return obs, act, rew, obs2, done

    def is_alpha_step(self, iteration: int) -> bool:
        """alpha follows the policy, or the entropy regulator's own schedule for a diffusion policy; neither before
        `policy_update_start`. The regulator's schedule counts from there: its first step is at policy_update_start
        (as at update 0 without it), not at the next multiple of delay_alpha_update, up to 10 000 updates later."""
        regulator = getattr(self.networks, "regulator", None)
        if regulator is None:
            return self.is_policy_step(iteration)
        start = self.policy_update_start
        return iteration >= start and regulator.is_alpha_step(iteration - start)

    def optimizers_to_step(self, iteration: int) -> list[str]:
        names = ["q1", "q2"]
        if self.is_policy_step(iteration):
            names += [name for name in self.networks.optimizers if name not in ("q1", "q2", "alpha")]
        if "alpha" in self.networks.optimizers and self.is_alpha_step(iteration):
            names.append("alpha")
        return names

    def after_step(self, iteration: int) -> None:
        if self.is_target_step(iteration):  # the critics' targets follow them from the start
            for target, source in self.networks.target_pairs():
                polyak_update(target, source, self.tau, average_buffers=self.average_target_statistics)


def target_entropy(kwargs: dict[str, Any]) -> float:
    """H_target of the alpha loss: the `target_entropy` key, or -dim(A) when it is None or absent."""
    value = kwargs.get("target_entropy")
    return -float(kwargs["action_dim"]) if value is None else float(value)


def entropy_alpha_loss(log_alpha: torch.Tensor, log_prob: torch.Tensor, target_entropy: float) -> torch.Tensor:
    """-log_alpha * E[log pi + H_target]: alpha grows when the entropy -log pi falls below H_target."""
    return -(log_alpha * (log_prob.detach() + target_entropy)).mean()


def at_bound_fraction(action: torch.Tensor) -> torch.Tensor:
    """The fraction of action entries at the box bound (|a| >= 0.999). A diffusion chain clips its x0 prediction to
    the box, and with policy_clip_gradient="hard" no gradient comes back from outside: a policy whose actions all sit
    there stops learning (docs/results.md, DSAC-D on Hopper); this logged fraction shows it."""
    return (action.abs() >= 0.999).float().mean()


def to_floats(logs: dict[str, torch.Tensor]) -> dict[str, float]:
    """Logged scalars as floats with one device synchronisation (one .tolist()) instead of one .item() each."""
    values = torch.stack([torch.as_tensor(v, dtype=torch.float32).detach().reshape(()) for v in logs.values()])
    return dict(zip(logs, values.tolist()))
