"""SAC, TD3 and DSAC-T gradients against a hand-written reference of each paper's update (spec section 5).

Each reference is written from the formulas, not from the package's helpers, and draws its noise in the same
order as the algorithm from the same seed, so the gradients agree to float32 rounding. A changed sign, a missing
entropy term, the wrong twin, an online network in place of a target (the targets are moved apart from the online
networks first) or an unfrozen critic moves them far more than the tolerance.
"""
from __future__ import annotations

import copy

import torch

from tests.test_algorithms import make_alg, make_batch

GAMMA = 0.99


def _grads(module: torch.nn.Module) -> list[torch.Tensor]:
    return [p.grad.clone() for p in module.parameters()]


def _close(got: list[torch.Tensor], want: tuple[torch.Tensor, ...], tol: float = 1e-5) -> float:
    err = max(float((g - w).abs().max()) for g, w in zip(got, want))
    scale = max(float(w.abs().max()) for w in want)
    assert err <= tol * max(scale, 1.0), (err, scale)
    return err


def _tanh_gauss(policy: torch.nn.Module, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    mean, std = policy(obs).chunk(2, -1)
    u = mean + std * torch.randn_like(mean)
    a = torch.tanh(u)
    log_prob = (torch.distributions.Normal(mean, std).log_prob(u) - torch.log(1 - a ** 2 + 1e-12)).sum(-1)
    return a, log_prob


def _update_and_reference(algorithm: str) -> tuple:
    """The algorithm after one compute_gradients on a fixed batch, an untouched copy of its networks for the
    reference, and the batch; torch is reseeded so that the reference draws the update's noise again."""
    alg, batch = make_alg(algorithm), make_batch(0)
    with torch.no_grad():  # targets apart from the online nets (they start as copies): the wrong one shows
        g = torch.Generator().manual_seed(7)
        for name in ("q1_target", "q2_target", "policy_target"):
            net = getattr(alg.networks, name, None)  # SAC has no target policy
            for p in net.parameters() if net is not None else ():
                p.add_(0.05 * torch.randn(p.shape, generator=g))
    ref = copy.deepcopy(alg.networks)
    torch.manual_seed(1)
    alg.compute_gradients(batch, 0)
    torch.manual_seed(1)
    return alg, ref, tuple(batch[k] for k in ("obs", "act", "rew", "obs2", "done"))


def test_sac_critic_actor_and_alpha_gradients_match_the_reference():
    alg, ref, (obs, act, rew, obs2, done) = _update_and_reference("SAC")
    alpha = ref.log_alpha.exp().detach()
    with torch.no_grad():  # y = r + gamma (1 - d) (min_k Q'_k(s', a') - alpha log pi(a'|s')), a' from the policy
        a2, log_prob2 = _tanh_gauss(ref.policy, obs2)
        y = rew + GAMMA * (1 - done) * (torch.min(ref.q1_target(obs2, a2), ref.q2_target(obs2, a2)) - alpha * log_prob2)
    critic_loss = ((ref.q1(obs, act) - y) ** 2).mean() + ((ref.q2(obs, act) - y) ** 2).mean()
    _close(_grads(alg.networks.q1), torch.autograd.grad(critic_loss, list(ref.q1.parameters())))
    a, log_prob = _tanh_gauss(ref.policy, obs)
    actor_loss = (alpha * log_prob - torch.min(ref.q1(obs, a), ref.q2(obs, a))).mean()
    _close(_grads(alg.networks.policy), torch.autograd.grad(actor_loss, list(ref.policy.parameters())))
    target_entropy = -float(act.shape[1])
    alpha_loss = -(ref.log_alpha * (log_prob.detach() + target_entropy)).mean()
    _close([alg.networks.log_alpha.grad], torch.autograd.grad(alpha_loss, [ref.log_alpha]))


def test_td3_smoothed_clipped_double_q_target_and_actor_gradients_match_the_reference():
    alg, ref, (obs, act, rew, obs2, done) = _update_and_reference("TD3")
    with torch.no_grad():  # target policy smoothing: noise N(0, 0.2) clipped to 0.5, the action to the box
        a2 = ref.policy_target(obs2)
        a2 = (a2 + (0.2 * torch.randn_like(a2)).clamp(-0.5, 0.5)).clamp(-1, 1)
        y = rew + GAMMA * (1 - done) * torch.min(ref.q1_target(obs2, a2), ref.q2_target(obs2, a2))
    critic_loss = ((ref.q1(obs, act) - y) ** 2).mean() + ((ref.q2(obs, act) - y) ** 2).mean()
    _close(_grads(alg.networks.q2), torch.autograd.grad(critic_loss, list(ref.q2.parameters())))
    actor_loss = -ref.q1(obs, ref.policy(obs)).mean()
    _close(_grads(alg.networks.policy), torch.autograd.grad(actor_loss, list(ref.policy.parameters())))


def test_dsact_distributional_critic_and_actor_gradients_match_the_reference():
    alg, ref, (obs, act, rew, obs2, done) = _update_and_reference("DSACT")
    alpha = ref.log_alpha.exp().detach()
    (mu1, std1), (mu2, std2) = ref.q1(obs, act).unbind(-1), ref.q2(obs, act).unbind(-1)
    b1, b2 = std1.mean().detach(), std2.mean().detach()  # the first batch sets the moving std averages
    with torch.no_grad():
        a2, log_prob2 = _tanh_gauss(ref.policy_target, obs2)
        t1, t2 = ref.q1_target(obs2, a2), ref.q2_target(obs2, a2)
        lower = torch.where((t1[:, 0] < t2[:, 0])[:, None], t1, t2)  # the twin with the lower mean
        z = lower[:, 0] + lower[:, 1] * torch.randn_like(lower[:, 0]).clamp(-3, 3)
        y_mean = rew + GAMMA * (1 - done) * (torch.min(t1[:, 0], t2[:, 0]) - alpha * log_prob2)
        y_sample = rew + GAMMA * (1 - done) * (z - alpha * log_prob2)

    def loss(mu: torch.Tensor, std: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        bounded = mu.detach() + (y_sample - mu.detach()).clamp(-3 * b, 3 * b)
        s = std.detach()
        return (b ** 2 + 0.1) * torch.mean(-(y_mean - mu).detach() / (s ** 2 + 0.1) * mu
                                           - ((mu.detach() - bounded) ** 2 - s ** 2) / (s ** 3 + 0.1) * std)

    critic_loss = loss(mu1, std1, b1) + loss(mu2, std2, b2)
    _close(_grads(alg.networks.q1), torch.autograd.grad(critic_loss, list(ref.q1.parameters())))
    a, log_prob = _tanh_gauss(ref.policy, obs)
    actor_loss = (alpha * log_prob - torch.min(ref.q1(obs, a)[:, 0], ref.q2(obs, a)[:, 0])).mean()
    _close(_grads(alg.networks.policy), torch.autograd.grad(actor_loss, list(ref.policy.parameters())))


def test_td3_polyak_step_moves_the_target_a_tau_share_toward_the_online_policy():
    alg = make_alg("TD3", delay_update=2)
    before = [p.detach().clone() for p in alg.networks.policy_target.parameters()]
    alg.local_update(make_batch(0), 0)  # update 0: the delayed policy and target step
    online = list(alg.networks.policy.parameters())
    for old, new, target in zip(before, online, alg.networks.policy_target.parameters()):
        assert torch.allclose(target, 0.995 * old + 0.005 * new.detach(), atol=1e-6)
