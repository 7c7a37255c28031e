"""A JAX DACER update, the peer that bench_dacer_vs_jax.py times ours against in the same run.

The DACER issue compares our update with the official DACER (JAX, whole update under jax.jit), timed once on an
earlier VM at 120 to 150 ms. That figure comes from another run at another speed of the VM, so this module rebuilds
the official update's structure in plain JAX (no haiku or optax; written here from the official algorithm's
description, not copied) so that both can be timed in one run, as ratios:
- one jitted function per update: the next action from the online policy's T-step chain plus exploration noise
  (alpha * 0.15, clipped); both target critics at (s', a'); DSAC-T's critic loss with the bounded target
  (3 x the EMA of the mean std) for both critics, with gradients; the policy loss -min(mu_1, mu_2)(s, a_theta(s))
  with its gradient through all T steps, computed every update and applied every `delay_update` (2) updates under
  lax.cond, as the official code does; Adam (1e-4) for both critics and the policy; Polyak targets (tau 0.005)
  every `delay_update` updates. The mixture entropy (every 10 000 updates, a host callback there) is left out, as
  it is in our timed updates.
- networks as the official ones: a policy MLP on [obs, x_t, time embedding], the embedding a 16-wide sinusoid
  through Linear(32), mish, Linear(16); critics [obs, act] -> MLP -> (mean, softplus std); mish everywhere (our
  DACER's critics use gelu by default); the VP schedule with x0 clipped to [-1, 1].
Only jax (`pip install "jax[cpu]"`, not a dependency of the package) is needed.
"""
from __future__ import annotations

import math
from typing import Any, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

TIME_DIM = 16


def mish(x: jax.Array) -> jax.Array:
    return x * jnp.tanh(jax.nn.softplus(x))


def init_mlp(key: jax.Array, sizes: Sequence[int]) -> list[tuple[jax.Array, jax.Array]]:
    """Uniform(-1/sqrt(fan_in), 1/sqrt(fan_in)) weights, as torch's Linear (the timing does not depend on it)."""
    params = []
    for fan_in, fan_out in zip(sizes[:-1], sizes[1:]):
        key, kw, kb = jax.random.split(key, 3)
        bound = 1.0 / math.sqrt(fan_in)
        params.append((jax.random.uniform(kw, (fan_in, fan_out), jnp.float32, -bound, bound),
                       jax.random.uniform(kb, (fan_out,), jnp.float32, -bound, bound)))
    return params


def mlp(params: list[tuple[jax.Array, jax.Array]], x: jax.Array) -> jax.Array:
    for w, b in params[:-1]:
        x = mish(x @ w + b)
    w, b = params[-1]
    return x @ w + b


def time_embedding(t: jax.Array, batch: int) -> jax.Array:
    half = TIME_DIM // 2
    freqs = jnp.exp(-math.log(10000.0) * jnp.arange(half) / half)
    angle = t * freqs
    return jnp.broadcast_to(jnp.concatenate([jnp.sin(angle), jnp.cos(angle)]), (batch, TIME_DIM))


class Schedule(NamedTuple):
    recip: jax.Array  # 1 / sqrt(alpha_bar_t)
    recipm1: jax.Array  # sqrt(1 / alpha_bar_t - 1)
    coef_x0: jax.Array  # posterior mean coefficients
    coef_xt: jax.Array
    sigma: jax.Array  # posterior standard deviation (0 at the last step)


def vp_schedule(steps: int, beta_min: float = 0.1, beta_max: float = 10.0) -> Schedule:
    t = np.arange(1, steps + 1, dtype=np.float64)
    betas = 1.0 - np.exp(-beta_min / steps - 0.5 * (beta_max - beta_min) * (2 * t - 1) / steps ** 2)
    alphas = 1.0 - betas
    ab = np.cumprod(alphas)
    ab_prev = np.append(1.0, ab[:-1])
    var = betas * (1.0 - ab_prev) / (1.0 - ab)
    f32 = lambda v: jnp.asarray(v, jnp.float32)  # noqa: E731
    return Schedule(f32(1 / np.sqrt(ab)), f32(np.sqrt(1 / ab - 1)), f32(betas * np.sqrt(ab_prev) / (1 - ab)),
                    f32((1 - ab_prev) * np.sqrt(alphas) / (1 - ab)), f32(np.sqrt(np.maximum(var, 1e-20)) * (t > 1)))


class Params(NamedTuple):
    q1: Any
    q2: Any
    target_q1: Any
    target_q2: Any
    policy: Any
    log_alpha: jax.Array


def init_params(key: jax.Array, obs: int, act: int, hidden: Sequence[int]) -> Params:
    k1, k2, k3, k4 = jax.random.split(key, 4)
    q1, q2 = init_mlp(k1, [obs + act, *hidden, 2]), init_mlp(k2, [obs + act, *hidden, 2])
    policy = {"time": init_mlp(k3, [TIME_DIM, 2 * TIME_DIM, TIME_DIM]),
              "net": init_mlp(k4, [obs + act + TIME_DIM, *hidden, act])}
    return Params(q1, q2, q1, q2, policy, jnp.asarray(math.log(3.0), jnp.float32))


def policy_eps(policy: Any, obs: jax.Array, x: jax.Array, t: jax.Array) -> jax.Array:
    te = mlp(policy["time"], time_embedding(t.astype(jnp.float32), obs.shape[0]))
    return mlp(policy["net"], jnp.concatenate([obs, x, te], -1))


def sample_action(key: jax.Array, policy: Any, log_alpha: jax.Array, obs: jax.Array, sched: Schedule,
                  act: int, noise_scale: float = 0.15) -> jax.Array:
    """DDPM ancestral sampling over all T steps (lax.scan, differentiable), then alpha * noise_scale * N(0, I)."""
    steps = sched.recip.shape[0]
    k0, kn, ke = jax.random.split(key, 3)
    noises = jax.random.normal(kn, (steps, obs.shape[0], act))

    def step(x: jax.Array, inp: tuple[jax.Array, jax.Array]) -> tuple[jax.Array, None]:
        i, z = inp
        x0 = jnp.clip(sched.recip[i] * x - sched.recipm1[i] * policy_eps(policy, obs, x, i), -1.0, 1.0)
        return sched.coef_x0[i] * x0 + sched.coef_xt[i] * x + sched.sigma[i] * z, None

    x, _ = jax.lax.scan(step, jax.random.normal(k0, (obs.shape[0], act)), (jnp.arange(steps)[::-1], noises))
    return jnp.clip(x + jax.random.normal(ke, x.shape) * jnp.exp(log_alpha) * noise_scale, -1.0, 1.0)


def critic(q: Any, obs: jax.Array, act: jax.Array) -> tuple[jax.Array, jax.Array]:
    out = mlp(q, jnp.concatenate([obs, act], -1))
    return out[:, 0], jax.nn.softplus(out[:, 1])


def adam_init(params: Any) -> tuple[Any, Any, jax.Array]:
    zeros = jax.tree_util.tree_map(jnp.zeros_like, params)
    return zeros, zeros, jnp.zeros((), jnp.int32)


def adam_step(params: Any, grads: Any, state: tuple[Any, Any, jax.Array], lr: float) -> tuple[Any, Any]:
    m, v, n = state
    n = n + 1
    m = jax.tree_util.tree_map(lambda a, g: 0.9 * a + 0.1 * g, m, grads)
    v = jax.tree_util.tree_map(lambda a, g: 0.999 * a + 0.001 * g * g, v, grads)
    c1, c2 = 1 - 0.9 ** n, 1 - 0.999 ** n
    params = jax.tree_util.tree_map(lambda p, a, b: p - lr * (a / c1) / (jnp.sqrt(b / c2) + 1e-8), params, m, v)
    return params, (m, v, n)


class TrainState(NamedTuple):
    params: Params
    opt: tuple[Any, Any, Any]
    step: jax.Array
    mean_std: jax.Array  # [2] EMA of each critic's mean std, -1 before the first update


def init_state(key: jax.Array, obs: int, act: int, hidden: Sequence[int]) -> TrainState:
    p = init_params(key, obs, act, hidden)
    return TrainState(p, (adam_init(p.q1), adam_init(p.q2), adam_init(p.policy)), jnp.zeros((), jnp.int32),
                      -jnp.ones(2, jnp.float32))


def make_update(act: int, steps: int, gamma: float = 0.99, lr: float = 1e-4, tau: float = 0.005,
                delay_update: int = 2) -> Any:
    sched = vp_schedule(steps)

    def q_loss(q: Any, mean_std: jax.Array, obs, action, y, y_sample):
        mu, std = critic(q, obs, action)
        new = jnp.mean(std)
        mean_std = jax.lax.stop_gradient(jnp.where(mean_std < 0, new, tau * new + (1 - tau) * mean_std))
        bounded = jax.lax.stop_gradient(mu + jnp.clip(y_sample - mu, -3 * mean_std, 3 * mean_std))
        std_d = jax.lax.stop_gradient(jnp.maximum(std, 0.0))
        eps = 0.1
        loss = -(mean_std ** 2 + eps) * jnp.mean(
            mu * jax.lax.stop_gradient(y - mu) / (std_d ** 2 + eps)
            + std * ((jax.lax.stop_gradient(mu) - bounded) ** 2 - std_d ** 2) / (std_d ** 3 + eps))
        return loss, mean_std

    @jax.jit
    def update(key: jax.Array, s: TrainState, batch: dict[str, jax.Array]) -> tuple[TrainState, jax.Array]:
        obs, action, rew, obs2, done = (batch[k] for k in ("obs", "act", "rew", "obs2", "done"))
        p = s.params
        k_next, k_new, k1, k2 = jax.random.split(jax.random.fold_in(key, s.step), 4)
        a2 = sample_action(k_next, p.policy, p.log_alpha, obs2, sched, act)
        m1, s1 = critic(p.target_q1, obs2, a2)
        m2, s2 = critic(p.target_q2, obs2, a2)
        z1 = m1 + s1 * jnp.clip(jax.random.normal(k1, m1.shape), -3, 3)
        z2 = m2 + s2 * jnp.clip(jax.random.normal(k2, m2.shape), -3, 3)
        y = rew + (1 - done) * gamma * jnp.minimum(m1, m2)
        y_sample = rew + (1 - done) * gamma * jnp.where(m1 < m2, z1, z2)
        (l1, ms1), g1 = jax.value_and_grad(q_loss, has_aux=True)(p.q1, s.mean_std[0], obs, action, y, y_sample)
        (l2, ms2), g2 = jax.value_and_grad(q_loss, has_aux=True)(p.q2, s.mean_std[1], obs, action, y, y_sample)

        def policy_loss(policy: Any) -> jax.Array:
            a = sample_action(k_new, policy, p.log_alpha, obs, sched, act)
            return -jnp.mean(jnp.minimum(critic(p.q1, obs, a)[0], critic(p.q2, obs, a)[0]))

        lp, gp = jax.value_and_grad(policy_loss)(p.policy)  # every update, applied every delay_update
        q1, o1 = adam_step(p.q1, g1, s.opt[0], lr)
        q2, o2 = adam_step(p.q2, g2, s.opt[1], lr)
        delayed = s.step % delay_update == 0
        policy, op = jax.lax.cond(delayed, lambda: adam_step(p.policy, gp, s.opt[2], lr),
                                  lambda: (p.policy, s.opt[2]))
        polyak = lambda new, old: jax.tree_util.tree_map(lambda a, b: tau * a + (1 - tau) * b, new, old)  # noqa
        t1, t2 = jax.lax.cond(delayed, lambda: (polyak(q1, p.target_q1), polyak(q2, p.target_q2)),
                              lambda: (p.target_q1, p.target_q2))
        new = TrainState(Params(q1, q2, t1, t2, policy, p.log_alpha), (o1, o2, op), s.step + 1,
                         jnp.stack([ms1, ms2]))
        return new, jnp.stack([l1, l2, lp])

    return update
