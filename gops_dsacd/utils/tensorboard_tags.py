"""GOPS's TensorBoard tag names, keyed by the short names the algorithms and the trainer report."""
from __future__ import annotations

TB_TAGS: dict[str, str] = {
    "TAR": "Evaluation/1. TAR-RL iter",
    "TAR_time": "Evaluation/2. TAR-Total time [s]",
    "TAR_samples": "Evaluation/3. TAR-Collected samples",
    "TAR_std": "Evaluation/4. TAR std-RL iter",
    "value_bias": "Evaluation/5. Value bias-RL iter",
    "value_relative_bias": "Evaluation/6. Relative value bias-RL iter",
    "failed_episodes": "Evaluation/7. Failed episodes-RL iter",
    "loss_actor": "Loss/Actor loss-RL iter",
    "loss_critic": "Loss/Critic loss-RL iter",
    "loss_alpha": "Loss/Alpha loss-RL iter",
    "alpha": "Train/Entropy coefficient alpha-RL iter",
    "policy_entropy": "Train/Policy entropy-RL iter",
    "q_mean": "Train/Q mean-RL iter",
    "q_std": "Train/Q std-RL iter",
    "target_q_mean": "Train/Target Q mean-RL iter",
    "train_return": "Train/Episode return (unscaled)-RL iter",
    "buffer_size": "Train/Buffer size-RL iter",
    "alg_time_ms": "Time/Algorithm time [ms]-RL iter",
    "sampler_time_ms": "Time/Sampler time [ms]-RL iter",
    "iterations_per_s": "Time/Iterations per second-RL iter",
}


def tb_tag(name: str) -> str:
    if name not in TB_TAGS and name.endswith("_episodes"):  # an eval_failure_keys count: collision_episodes
        return f"Evaluation/Episodes with {name[:-len('_episodes')]}-RL iter"
    return TB_TAGS.get(name, f"Train/{name}-RL iter")
