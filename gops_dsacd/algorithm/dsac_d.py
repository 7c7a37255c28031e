"""DSAC-D: distributional soft actor-critic with diffusion policy (the paper; spec section 4).

Critic: twin diffusion value networks (DVN, apprfunc DIFFUSION/DiffusionValueNet), conditional diffusion models of
the return Z(s, a), with targets. With a' from the target policy (`next_action_policy="target"`; "online": the online
policy with the exploration noise, as DACER does; "target_noisy": the target policy with that noise):
  z'  = ONE sample of the full reverse chain of a target DVN at (s', a'), taken from the net whose mean is lower
        (`target_selection="lower_mean"`, the DSAC-T rule; "min_shared_noise": both chains from the same noise,
        element-wise min)
  z0  = r + gamma (1 - d) z'      (+ gamma (1 - d) alpha H_hat with `target_entropy_term="constant"`; dropped by
        default: a diffusion policy has no log pi)
  optional bounded target (`bounded_target=True`): z0 = mu(s, a) + clip(z0 - mu(s, a), -3 b, 3 b), mu the lower online
        mean, b an EMA (rate tau_b) of the target DVNs' sample spread |z' - mean'|, sqrt(pi / 2)-scaled
  L_k = the DVN's simplified noise-prediction loss on z0 (in its normalised return space), plus, for the mean head
        (the default mean estimator), MSE toward y = r + gamma (1 - d) mean'(s', a') of the selected target net
        (`value_mean_head_target="mean"`, a low-variance TD target as DSAC-T uses for its mean; "sample" uses z0)
Actor: L_pi = -mean min_k Q_k(s, a_theta(s)), Q_k = the DVN mean estimate (`value_mean_estimator`), back-propagated
through the DVN (parameters frozen) and the policy's chain. With the default mean head and head target, the chain's
samples enter only the DVN loss: nothing the chain learns reaches the actor (tests/test_dsac_d.py). Not the
paper's, selectable: `actor_loss="weighted_denoising"`, the policy's diffusion loss on Q-weighted candidates
(common_parts.weighted_denoising_loss).
Policy and Polyak targets every `delay_update` (2); alpha and exploration noise from DACER's entropy regulator
(algorithm/entropy_regulator.py). The paper's Algorithm 1 schedule (policy, entropy, alpha and targets every 10 000
updates) is delay_update = delay_alpha_update = 10000.
The DVNs' running return statistics (their normalised return space) are buffers fed from the rewards of each batch
scaled by the effective horizon (`value_norm_source="reward"`; "target" feeds them z0, which we measured to diverge
on Pendulum) and returned as stats, so a remote update stores exactly what its loss used.
"""
from __future__ import annotations

import math
import warnings
from typing import Any

import torch

from gops_dsacd.algorithm.common_parts import (DelayedActorCriticAlgorithm, StochasticActorTwinCritic,
                                               at_bound_fraction, network_role, policy_has_log_prob,
                                               refuse_actor_entropy_weight, to_floats)
from gops_dsacd.algorithm.entropy_regulator import ESTIMATE_KEYS
from gops_dsacd.utils.config import RecordingKwargs
from gops_dsacd.utils.distributional import ema_of_mean

DSACD_DEFAULTS: dict[str, Any] = {
    "value_func_type": "DIFFUSION", "value_func_name": "DiffusionValueNet", "value_hidden_activation": "mish",
    "policy_func_type": "DIFFUSION", "policy_func_name": "DiffusionNet", "policy_hidden_activation": "mish",
}
NORM_BUFFERS = ("z_mean", "z_var", "z_std", "z_count", "target_lo", "target_hi",  # the first 3: the statistics
                "spread_target_var", "spread_chain_var")
HORIZON_CAP = 1000.0  # effective horizon of the reward-based statistics at gamma = 1 without terminations
# a fixed normalisation whose training targets reach this many scales from its shift is set for other returns (a
# changed reward_scale, say); checked every FIXED_SCALE_CHECK_EVERY updates (one host sync), warned once
FIXED_SCALE_WARN_EXTENT, FIXED_SCALE_CHECK_EVERY = 200.0, 1000  # the crossroads script: 41 at 1 000 iterations


class ApproxContainer(StochasticActorTwinCritic):
    """policy (DiffusionNet), policy_target, q1, q2 (DiffusionValueNet), their targets, log_alpha, buffer spread_ema;
    optimizers "q1", "q2", "policy", "alpha"."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(kwargs, policy_target=True, default_lr=1e-4)
        self.register_buffer("spread_ema", torch.tensor(-1.0))
        self.register_buffer("last_entropy", torch.tensor(0.0))


class DSACD(DelayedActorCriticAlgorithm):
    # how the statistics combine across the Ray trainers' learners (AlgorithmBase.merge_stale_stats)
    STAT_RULES = {"z_count": "count", "target_lo": "min", "target_hi": "max", "last_entropy": "newest"}
    STAT_UNSET = {"spread_ema": -1.0}

    def __init__(self, **kwargs: Any) -> None:
        kwargs = RecordingKwargs({**DSACD_DEFAULTS, **kwargs})  # its defaults handed out go to config.json
        wrong = []  # both named at once
        if policy_has_log_prob(kwargs):
            wrong.append(f"DSACD needs a diffusion policy (policy_func_type='DIFFUSION', policy_func_name="
                         f"'DiffusionNet'), got {kwargs['policy_func_type']}/{kwargs['policy_func_name']}")
        # by role, as require_networks: a registered subclass of the diffusion value network is one too
        if network_role(kwargs, "value") != "diffusion_q":
            wrong.append(f"DSACD's critic is the diffusion value network (value_func_type='DIFFUSION', "
                         f"value_func_name='DiffusionValueNet'), got {kwargs['value_func_type']}/"
                         f"{kwargs['value_func_name']}; for a Gaussian critic use "
                         + ("DACER" if not policy_has_log_prob(kwargs) else "DSACT (DACER with a diffusion policy)"))
        if wrong:
            raise ValueError("\n".join(wrong))
        refuse_actor_entropy_weight("DSACD", kwargs)
        self.setup(ApproxContainer, kwargs, delay_update=2)
        tau_b = kwargs.get("tau_b")
        self.tau_b = self.tau if tau_b is None else tau_b
        self.auto_alpha = kwargs.get("auto_alpha", True)
        self.setup_next_action(kwargs, default="target")
        self.target_selection = kwargs.get("target_selection", "lower_mean")
        self.bounded_target = kwargs.get("bounded_target", False)
        self.target_entropy_term = kwargs.get("target_entropy_term", "none")
        self.norm_source = kwargs.get("value_norm_source", "reward")
        self.mean_head_target = kwargs.get("value_mean_head_target", "mean")
        target_statistics = kwargs.get("value_target_statistics", "average")
        self.average_target_statistics = target_statistics == "average"
        self.network_args["value_target_statistics"] = target_statistics  # config.json: a resume keeps the rule
        if kwargs.get("value_mean_head_popart", False) and target_statistics == "copy":
            raise ValueError("value_mean_head_popart=True with value_target_statistics='copy': the copied statistics "
                             "would meet target heads that were never rescaled; allowed with 'average'")
        self.setup_actor_loss(kwargs)
        self._fixed_scale_warned = False  # _check_fixed_scale warns once per run
        self.keys_read |= {"tau_b", "target_selection", "bounded_target", "target_entropy_term",
                           "value_target_statistics"}
        q1 = self.networks.q1  # two keys act only where their part exists: an UnreadKeyWarning otherwise
        if q1.norm_mode == "running":  # fixed statistics never move
            self.keys_read.add("value_norm_source")
        if q1.mean_head is not None:  # the head's own TD target
            self.keys_read.add("value_mean_head_target")
        if self.target_entropy_term == "constant":  # estimated on the regulator's schedule, also with a fixed alpha
            self.keys_read |= ESTIMATE_KEYS
        for key, value, allowed in (("target_selection", self.target_selection, ("lower_mean", "min_shared_noise")),
                                    ("target_entropy_term", self.target_entropy_term, ("none", "constant")),
                                    ("value_norm_source", self.norm_source, ("reward", "target")),
                                    ("value_mean_head_target", self.mean_head_target, ("mean", "sample")),
                                    ("value_target_statistics", target_statistics, ("average", "copy"))):
            if value not in allowed:
                raise ValueError(f"{key}={value!r}; allowed: {', '.join(map(repr, allowed))}")

    def compute_gradients(self, data: dict[str, torch.Tensor],
                          iteration: int) -> tuple[dict[str, float], dict[str, torch.Tensor]]:
        obs, act, rew, obs2, done = self.batch(data)
        n = self.networks
        self.zero_grad()
        alpha = n.log_alpha.detach().exp()
        # the regulator's entropy estimate: for alpha, and for the "constant" target bonus (also with a fixed alpha).
        # The bonus needs one from the first update on, also when alpha's schedule starts later (policy_update_start)
        alpha_step = self.auto_alpha and self.is_alpha_step(iteration)
        bonus_step = self.target_entropy_term == "constant" and (self.is_alpha_step(iteration) or iteration == 0)
        entropy = None
        if bonus_step:  # this update's target takes it already
            entropy = n.regulator.estimate_entropy(n.policy, obs, alpha)
        z0, y_mean, spread = self.compute_target(obs, act, rew, obs2, done, alpha, entropy)
        if self.norm_source == "reward":  # statistics from rewards only: no feedback through bootstrapped samples
            # the "constant" bonus is part of every step's target: the statistics see it as part of the reward
            h = n.last_entropy if entropy is None else entropy
            bonus = self.gamma * (1.0 - done) * alpha * h if self.target_entropy_term == "constant" else 0.0
            pseudo = self.reward_scale_targets(rew + bonus, done)
            n.q1.update_statistics(pseudo)
            n.q2.update_statistics(pseudo)
        loss_q = self.critic_loss(obs, act, z0, y_mean)
        if n.q1.norm_mode == "fixed" and n.q1.chain_target == "return" and iteration % FIXED_SCALE_CHECK_EVERY == 0:
            self._check_fixed_scale()
        loss_q.backward()
        stats = {f"{q}.{b}": n.get_buffer(f"{q}.{b}") for q in ("q1", "q2") for b in NORM_BUFFERS}
        stats["spread_ema"] = spread
        logs = {"loss_critic": loss_q, "alpha": alpha, "target_q_mean": z0.mean(),
                "target_q_std": z0.std(correction=0),  # a batch of one row: 0, not the NaN that stopped the run
                "z_mean": n.q1.z_mean, "z_std": n.q1.z_std}
        if n.q1.spread_calibration:
            logs["value_spread_gain"] = n.q1.spread_gain()
        if self.is_policy_step(iteration):
            with n.critics_frozen():
                if self.actor_loss_kind == "weighted_denoising":  # not the paper's (docs/diffusion.md)
                    loss_pi, logs["actor_weight_ess"] = self.weighted_denoising_loss(obs, n.estimate_q)
                else:
                    loss_pi, q, new_act = self.reparameterised_actor_loss(obs)
                    logs["q_mean"] = q.mean()
                    logs["actor_actions_at_bound"] = at_bound_fraction(new_act)
                loss_pi.backward()
            logs["loss_actor"] = loss_pi
        if alpha_step or bonus_step:
            if entropy is None:
                entropy = n.regulator.estimate_entropy(n.policy, obs, alpha)
            if alpha_step:
                n.regulator.alpha_loss(n.log_alpha, entropy).backward()
            logs["policy_entropy"] = entropy
            stats["last_entropy"] = entropy
        return to_floats(logs), stats

    def _check_fixed_scale(self) -> None:
        """Warn once where a fixed normalisation (value_norm_shift / value_norm_scale) puts the training targets
        far outside the chain's +/- sample_clip window (a vehicle script's scale with another reward_scale, say):
        the chain then reaches them only through its widened clip window, in steps of many scales. Reads the
        window's target envelope."""
        q1 = self.networks.q1
        extent = max(abs(float(q1.target_lo)), abs(float(q1.target_hi)))
        if extent > FIXED_SCALE_WARN_EXTENT and not self._fixed_scale_warned:
            self._fixed_scale_warned = True
            lo, hi = float(q1.denormalise(q1.target_lo)), float(q1.denormalise(q1.target_hi))
            warnings.warn(f"value_norm_mode='fixed' (value_norm_shift={float(q1.z_mean):.6g}, value_norm_scale="
                          f"{float(q1.z_std):.6g}) puts training targets {extent:.0f} scales from the shift, in reward "
                          f"units {lo:.6g} to {hi:.6g} (the rewards times reward_scale, discounted): set a shift and "
                          f"scale for these returns, or value_norm_mode='running'", RuntimeWarning, stacklevel=3)

    def stats_unset(self, values: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """As the base; a DVN's return statistics are unset until its first batch (z_count 0), which sets them."""
        out = super().stats_unset(values)
        for k in out:
            q, _, name = k.rpartition(".")
            # the first batch sets the running statistics; the clip window is an envelope from 0 either way, and
            # fixed statistics (z_count 0 for good) never move
            if q and name in ("z_mean", "z_var", "z_std", "z_count") and \
                    self.networks.get_submodule(q).norm_mode == "running":
                out[k] = values[f"{q}.z_count"] == 0
        return out

    def merge_stale_stats(self, before: dict[str, torch.Tensor],
                          new: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """As the base, with each DVN's z_std recomputed from its merged z_var (as update_statistics does)."""
        out = super().merge_stale_stats(before, new)
        for q in ("q1", "q2"):
            net = self.networks.get_submodule(q)
            if f"{q}.z_var" in out and net.norm_mode == "running":  # fixed statistics never move
                def std_of(var: torch.Tensor) -> torch.Tensor:
                    return var.clamp(min=0.0).to(torch.float64).sqrt().clamp(min=net.norm_min_std).to(net.z_std.dtype)
                device = net.z_var.device  # a learner's statistics arrive on the CPU
                var, sent_var, sent_std = out[f"{q}.z_var"], new[f"{q}.z_var"].to(device), new[f"{q}.z_std"].to(device)
                # one learner's pair is consistent (its z_std came from the float64 variance: kept bit for bit); the
                # average of several learners' pairs is not (the mean of their stds is not the root of the mean
                # variance), nor is a z_var moved on by other learners in between
                sent_pair = (var == sent_var) & torch.isclose(std_of(sent_var), sent_std, rtol=1e-6, atol=0.0)
                kept = torch.where(var == net.z_var, net.z_std, std_of(var))
                out[f"{q}.z_std"] = torch.where(sent_pair, sent_std, kept)
        return out

    def apply_gradients(self, iteration: int, stats: dict[str, torch.Tensor]) -> None:
        """As the base, with the DVN heads' Pop-Art correction (value_mean_head_popart) for the statistics stored:
        a remote update's statistics reach this copy here (a no-op locally, where they were applied already)."""
        for q in ("q1", "q2"):
            net = self.networks.get_submodule(q)
            if net.mean_head_popart:  # nothing to do per update otherwise
                net.preserve_head_outputs(stats[f"{q}.z_mean"].to(net.z_mean.device),
                                          stats[f"{q}.z_std"].to(net.z_std.device))
        super().apply_gradients(iteration, stats)

    def after_step(self, iteration: int) -> None:
        """Polyak targets; a target DVN that has never had statistics (z_count 0: its initial 0 / 1 describe no data)
        takes the online ones as they are, then averages them from the next target step on. The target DVN's clip
        window is at least the online one: it bounds the bootstrapped z', and a Polyak-averaged window would reach
        a new extreme of the targets only some 1 / tau target steps after the online window has."""
        target_step = self.is_target_step(iteration)
        n = self.networks
        if self.average_target_statistics and target_step:
            with torch.no_grad():
                for target, source in ((n.q1_target, n.q1), (n.q2_target, n.q2)):
                    fresh = target.z_count == 0  # a tensor: no host sync
                    for name in NORM_BUFFERS[:3]:
                        buf = target.get_buffer(name)
                        buf.copy_(torch.where(fresh, source.get_buffer(name), buf))
        super().after_step(iteration)
        if target_step:
            with torch.no_grad():
                for target, source in ((n.q1_target, n.q1), (n.q2_target, n.q2)):
                    # the online window is in the online statistics' units: carried over in reward units
                    window = source.clip_window()  # the window in use: the envelope, at least +/- sample_clip
                    lo_o, hi_o = window if window is not None else (source.target_lo, source.target_hi)
                    lo, hi = _window_in(target, source, lo_o), _window_in(target, source, hi_o)
                    torch.minimum(target.target_lo, lo, out=target.target_lo)
                    torch.maximum(target.target_hi, hi, out=target.target_hi)

    def critic_loss(self, obs: torch.Tensor, act: torch.Tensor, z0: torch.Tensor, y_mean: torch.Tensor) -> torch.Tensor:
        """Both DVNs' noise-prediction losses on z0, with their mean heads fitted to y_mean (or to z0)."""
        n = self.networks
        update_from_targets = self.norm_source == "target"
        mean_target = y_mean if self.mean_head_target == "mean" else None
        return n.q1.loss(obs, act, z0, update_stats=update_from_targets, mean_target=mean_target) + \
            n.q2.loss(obs, act, z0, update_stats=update_from_targets, mean_target=mean_target)

    def reparameterised_actor_loss(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(-mean min_k Q_k(s, a_theta(s)), the min Q and the actions, detached); call with the critics frozen."""
        n = self.networks
        new_act, _ = n.sample_action(obs)
        q = torch.min(n.q1.mean_q(obs, new_act), n.q2.mean_q(obs, new_act))  # estimate_q is no_grad: not here
        return -q.mean(), q.detach(), new_act.detach()

    @torch.no_grad()
    def reward_scale_targets(self, rew: torch.Tensor, done: torch.Tensor) -> torch.Tensor:
        """Pseudo-returns whose mean and spread set the DVN's running statistics: rewards scaled by the effective
        horizon H = 1 / (1 - gamma (1 - P(done))) of the batch (HORIZON_CAP at gamma = 1), H E[r] + H (r - E[r]) with a
        floor of 10 % of |H E[r]| on the spread. Measured on Pendulum: statistics fed from the bootstrapped targets
        themselves blew up (an untrained chain's wide samples widen the targets, which widen the statistics, ...);
        rewards cannot."""
        # with gamma = 1 and no termination in the batch the horizon is infinite: capped there (a scale guess anyway);
        # for gamma < 1 the floor 1 - gamma is the value without terminations, so nothing changes
        floor = 1.0 - self.gamma if self.gamma < 1.0 else 1.0 / HORIZON_CAP
        horizon = 1.0 / (1.0 - self.gamma * (1.0 - done.mean())).clamp(min=floor)
        mean = rew.mean()
        spread = torch.sqrt(rew.var(unbiased=False) + (0.1 * mean) ** 2)
        centred = rew - mean
        rms = centred.pow(2).mean().sqrt()
        # zero mean, unit spread; a batch of equal rewards has no pattern of its own, so +/- 1 alternating keeps the
        # floor (else the spread would decay to norm_min_std and blow the normalised targets up)
        alternating = 1.0 - 2.0 * (torch.arange(rew.numel(), device=rew.device) % 2).to(rew.dtype).view_as(rew)
        alternating = alternating - alternating.mean()
        alternating = alternating / alternating.pow(2).mean().sqrt().clamp(min=1e-8)
        unit = torch.where(rms > 1e-8, centred / rms.clamp(min=1e-8), alternating)
        return horizon * (mean + spread * unit)

    @torch.no_grad()
    def compute_target(self, obs: torch.Tensor, act: torch.Tensor, rew: torch.Tensor, obs2: torch.Tensor,
                       done: torch.Tensor, alpha: torch.Tensor, entropy: torch.Tensor | None = None
                       ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(z0 [B], y_mean = r + gamma (1 - d) mean'(s', a') [B] for the mean head, the new EMA of the sample spread).
        entropy: this update's estimate for the "constant" bonus (None: the last one, n.last_entropy)."""
        n = self.networks
        act2, _ = self.td_next_action(obs2)
        if self.target_selection == "lower_mean":
            m1, m2 = n.q1_target.mean_q(obs2, act2), n.q2_target.mean_q(obs2, act2)  # default: the mean head
            lower = m1 < m2
            m_next = torch.where(lower, m1, m2)
            # only the selected net's chain runs for each row: one chain's cost over the batch instead of two
            z_next = torch.empty_like(m1)
            for net, rows in ((n.q1_target, lower.nonzero().squeeze(1)), (n.q2_target, (~lower).nonzero().squeeze(1))):
                if rows.numel():
                    z_next[rows] = net.sample(obs2[rows], act2[rows])
        else:  # same chain noise for both nets, element-wise min
            noise = n.q1_target.schedule.draw_noise((obs2.shape[0], 1), device=obs2.device)
            z_next = torch.min(n.q1_target.sample(obs2, act2, noise=noise), n.q2_target.sample(obs2, act2, noise=noise))
            m_next = torch.min(n.q1_target.mean_q(obs2, act2), n.q2_target.mean_q(obs2, act2))
        discount = self.gamma * (1.0 - done)
        h = n.last_entropy if entropy is None else entropy
        entropy_bonus = alpha * h if self.target_entropy_term == "constant" else 0.0
        z0 = rew + discount * (z_next + entropy_bonus)
        y_mean = rew + discount * (m_next + entropy_bonus)
        spread = ema_of_mean(n.spread_ema, (z_next - m_next).abs().mean() * math.sqrt(math.pi / 2), self.tau_b)
        if self.bounded_target:
            mu = n.estimate_q(obs, act)
            bound = 3.0 * spread.clamp(min=1e-6)
            z0 = mu + torch.clamp(z0 - mu, -bound, bound)
        return z0, y_mean, spread


def _window_in(target: torch.nn.Module, source: torch.nn.Module, x: torch.Tensor) -> torch.Tensor:
    """A chain-space value of the online DVN `source` in the chain space of `target`, through reward units: the
    two sets of statistics differ when the target averages them ("average"). A residual chain is centred on its
    own head, so only the scale carries over."""
    if source.chain_target == "return":
        return target.normalise(source.denormalise(x))
    return x * source.z_std / target.z_std
