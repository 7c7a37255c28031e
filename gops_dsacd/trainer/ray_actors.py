"""What runs inside the Ray trainers' actors, as plain classes: `ray.remote` wraps them when a trainer starts, so this
module imports without Ray and each worker's logic can be tested in one process.

- SamplerWorker: its own vector envs (the registered sampler) and a policy copy that the learner refreshes;
- BufferWorker: one replay buffer (the registered buffer);
- EvaluatorWorker: the registered evaluator and its own copy of the networks;
- LearnerWorker: a copy of the algorithm that computes gradients (`get_remote_update_info`) at weights it is sent.
`average_updates` combines the gradients of several learners into one update for `remote_update`.
Every worker first restores the driver's registries, so names registered at run time in the driver resolve there too.
"""
from __future__ import annotations

import hashlib
import math
import os
import pickle
import signal
import threading
import time
import warnings
from typing import Any

import numpy as np
import torch

from gops_dsacd.trainer.checkpoint import rng_states, set_rng_states
from gops_dsacd.utils.common import set_seed


def stream_seed(role: str, seed: int) -> int:
    """A 32-bit seed for an actor's random streams (torch, numpy, python), derived from the run seed and the actor's
    role: the driver seeds its own streams with `seed` itself (init_args), and an actor seeded the same would draw
    the learner's noise again (the first sampler's exploration noise equal to the learner's reparameterisation)."""
    return int.from_bytes(hashlib.sha256(f"{role}:{seed}".encode()).digest()[:4], "little")


SAMPLER_SEED_STRIDE = 100_000  # sampler i seeds its envs from seed + i * stride: no overlap with other samplers


class ActorLostError(RuntimeError):
    """An actor the run cannot do without died; training stopped."""


class SamplerWithoutWeightsError(RuntimeError):
    """A sampler asked to act with the weights it holds has none: Ray restarted it between two batches (its own
    initial networks are random). The driver counts the restart and sends the weights again."""


class BufferActorLostError(ActorLostError):
    """A replay-buffer actor died: its transitions are gone, so training stops with the last checkpoint kept."""


class SamplerActorLostError(ActorLostError):
    """A sampler actor died more often than `sampler_max_restarts`."""


class LearnerActorLostError(ActorLostError):
    """A learner actor (num_algs > 1) died."""


def registry_snapshot(kwargs: dict[str, Any] | None = None) -> dict[str, dict[str, Any]]:
    """The entries of every registry an actor builds from, without those that cannot be pickled (with a warning).
    With kwargs, only the entries this run names (its algorithm, env, networks, buffer, sampler, evaluator): an
    entry registered elsewhere in the driver (a test module, a notebook) may not be importable in a worker."""
    from ray import cloudpickle  # Ray's own copy; it pickles functions defined in scripts by value

    from gops_dsacd.create_pkg.create_alg import ALG_REGISTRY
    from gops_dsacd.create_pkg.create_apprfunc import APPRFUNC_REGISTRY
    from gops_dsacd.create_pkg.create_buffer import BUFFER_REGISTRY
    from gops_dsacd.create_pkg.create_env import ENV_REGISTRY
    from gops_dsacd.create_pkg.create_evaluator import EVALUATOR_REGISTRY
    from gops_dsacd.create_pkg.create_sampler import SAMPLER_REGISTRY

    used = None
    if kwargs is not None:
        used = {v for v in kwargs.values() if isinstance(v, str)}
        used |= {f"{kwargs.get(k + '_func_type')}/{kwargs.get(k + '_func_name')}" for k in ("policy", "value")}
    out: dict[str, dict[str, Any]] = {}
    for reg in (ALG_REGISTRY, APPRFUNC_REGISTRY, BUFFER_REGISTRY, ENV_REGISTRY, EVALUATOR_REGISTRY, SAMPLER_REGISTRY):
        kept = {}
        for name, entry in reg.snapshot().items():
            if used is not None and name not in used:
                continue
            try:
                cloudpickle.dumps(entry)
            except (pickle.PicklingError, TypeError, AttributeError) as exc:
                warnings.warn(f"{reg.kind} {name!r} cannot be sent to the Ray actors ({exc}); they will not know it")
                continue
            kept[name] = entry
        out[reg.kind] = kept
    return out


def restore_registries(snapshot: dict[str, dict[str, Any]] | None) -> None:
    if not snapshot:
        return
    from gops_dsacd.create_pkg import (create_alg, create_apprfunc, create_buffer, create_env, create_evaluator,
                                       create_sampler)

    registries = {r.kind: r for r in (create_alg.ALG_REGISTRY, create_apprfunc.APPRFUNC_REGISTRY,
                                      create_buffer.BUFFER_REGISTRY, create_env.ENV_REGISTRY,
                                      create_evaluator.EVALUATOR_REGISTRY, create_sampler.SAMPLER_REGISTRY)}
    for kind, entries in snapshot.items():
        registries[kind].restore(entries)


def _setup_process(registries: dict[str, dict[str, Any]] | None, num_threads: int, plugins: Any = None) -> None:
    # the run's plugins first, as in every new process (their config keys, and names that the snapshot of the
    # names in the kwargs misses: a plugin algorithm's own default network), then the shipped entries over them
    from gops_dsacd.utils.config import import_plugins

    import_plugins(plugins)
    restore_registries(registries)
    torch.set_num_threads(max(1, num_threads))  # small networks: more threads than reserved CPUs only contend
    # A SIGTERM sent to every process of the job (`pkill`, a scheduler that signals each process) ended the actors
    # while the driver, which got it too, was finishing its iteration to checkpoint: the driver ends them itself
    # (ray.kill). Ray's own raylet and GCS still stop on it; README.md says how to signal the driver only.
    try:
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
    except ValueError:  # not the actor's main thread (a threaded actor): Ray's handler stays
        pass


def _build_networks(kwargs: dict[str, Any]) -> Any:
    """A CPU copy of the algorithm's networks (acting and evaluation run on CPU, as in GOPS)."""
    from gops_dsacd.create_pkg.create_alg import create_alg

    return create_alg(**{**kwargs, "enable_cuda": False}).networks


Packed = dict[str, np.ndarray]  # a state dict as one flat array per dtype, in state-dict order


def pack_state(networks: torch.nn.Module) -> Packed:
    """The networks' state dict as one flat numpy array per dtype: Ray stores such arrays without pickling each
    tensor (about ten times faster to send than the dict itself)."""
    groups: dict[str, list[torch.Tensor]] = {}
    for value in networks.state_dict().values():
        groups.setdefault(str(value.dtype), []).append(value.detach().reshape(-1))
    return {dtype: torch.cat(values).cpu().numpy() for dtype, values in groups.items()}


def unpack_state(template: dict[str, torch.Tensor], packed: Packed) -> dict[str, torch.Tensor]:
    """A state dict shaped like `template` (the receiver's own, same architecture) from packed arrays."""
    offsets = dict.fromkeys(packed, 0)
    out = {}
    with warnings.catch_warnings():  # arrays from Ray's object store are read-only; they are only read here
        warnings.simplefilter("ignore", UserWarning)
        for key, value in template.items():
            dtype, n = str(value.dtype), value.numel()
            flat = torch.from_numpy(packed[dtype][offsets[dtype]:offsets[dtype] + n])
            out[key] = flat.view(value.shape).clone()
            offsets[dtype] += n
    if any(offsets[d] != len(a) for d, a in packed.items()):
        raise ValueError("packed weights do not match the receiving networks (another architecture?)")
    return out


def _load_weights(networks: Any, weights: Packed | None) -> None:
    """Copy packed weights straight into the networks' parameters and buffers (no intermediate state dict)."""
    if weights is None:
        return
    offsets = dict.fromkeys(weights, 0)
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # read-only arrays from the object store, only read
        for value in networks.state_dict().values():  # state-dict tensors alias the live ones
            dtype, n = str(value.dtype), value.numel()
            value.copy_(torch.from_numpy(weights[dtype][offsets[dtype]:offsets[dtype] + n]).view(value.shape))
            offsets[dtype] += n
    if any(offsets[d] != len(a) for d, a in weights.items()):
        raise ValueError("packed weights do not match the receiving networks (another architecture?)")


def pack_update(update: dict[str, Any]) -> dict[str, Any]:
    """An update_info with each optimizer's gradients as one flat array (cheap to send), None entries noted."""
    grads = {}
    for name, gs in update["grads"].items():
        present = [g for g in gs if g is not None]
        flat = torch.cat([g.detach().reshape(-1) for g in present]).cpu().numpy() if present else None
        grads[name] = {"flat": flat, "shapes": [None if g is None else tuple(g.shape) for g in gs]}
    packed = {**update, "grads": grads, "stats": {k: v.detach().cpu() for k, v in update["stats"].items()}}
    if "stats_before" in update:
        packed["stats_before"] = {k: v.detach().cpu() for k, v in update["stats_before"].items()}
    return packed


def unpack_update(update: dict[str, Any]) -> dict[str, Any]:
    """The inverse of pack_update: gradients as lists of tensors again, for average_updates / remote_update."""
    grads = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # read-only arrays: remote_update copies them
        for name, packed in update["grads"].items():
            out, offset = [], 0
            for shape in packed["shapes"]:
                if shape is None:
                    out.append(None)
                    continue
                n = math.prod(shape)
                out.append(torch.from_numpy(packed["flat"][offset:offset + n]).view(shape))
                offset += n
            grads[name] = out
    return {**update, "grads": grads}


class SamplerWorker:
    def __init__(self, kwargs: dict[str, Any], index: int, registries: dict[str, dict[str, Any]] | None = None,
                 num_threads: int = 1):
        from gops_dsacd.create_pkg.create_sampler import create_sampler

        _setup_process(registries, num_threads, kwargs.get("plugins"))
        self.index = index
        seed = kwargs["seed"] + index * SAMPLER_SEED_STRIDE
        if _actor_restarted():  # a restarted sampler must not replay the transitions it gave before
            seed += 1 + os.getpid() % 9973
        set_seed(stream_seed("sampler", seed))  # the policy's exploration noise: not the driver's stream
        self.sampler = create_sampler(**{**kwargs, "seed": seed})
        self.networks = _build_networks(kwargs)
        self.holds_weights = False

    def sample(self, weights: Packed | None = None,
               random_action: bool = False) -> tuple[dict[str, Any], dict[str, Any]]:
        """One batch of sample_batch_size env steps, acting with `weights` when given (else the last ones)."""
        if weights is None and not random_action and not self.holds_weights:
            raise SamplerWithoutWeightsError(f"sampler actor {self.index} holds no learner weights (restarted)")
        _load_weights(self.networks, weights)
        self.holds_weights = self.holds_weights or weights is not None
        batch, info = self.sampler.sample(None if random_action else self.networks, random_action=random_action)
        info = {**info, "index": self.index, "steps": len(batch["obs"]),
                "finished_returns": self.sampler.pop_finished_returns()}
        return batch, info

    def state_dict(self) -> dict[str, Any]:
        return {"sampler": self.sampler.state_dict(), "rng": rng_states()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.sampler.load_state_dict(state["sampler"])
        set_rng_states(state["rng"])

    def close(self) -> None:
        self.sampler.close()


class BufferWorker:
    def __init__(self, kwargs: dict[str, Any], index: int, registries: dict[str, dict[str, Any]] | None = None):
        from gops_dsacd.create_pkg.create_buffer import create_buffer

        _setup_process(registries, 1, kwargs.get("plugins"))
        self.buffer = create_buffer(**{**kwargs, "seed": kwargs["seed"] + index})

    def add_batch(self, batch: dict[str, Any]) -> int:
        self.buffer.add_batch(batch)
        return len(self.buffer)

    def sample_batch(self, batch_size: int) -> dict[str, torch.Tensor]:
        return self.buffer.sample_batch(batch_size, "cpu")

    def sample_batches(self, batch_size: int, count: int) -> list[dict[str, torch.Tensor]]:
        """Several batches in one call: the learner pays one round trip per `count` updates."""
        return [self.buffer.sample_batch(batch_size, "cpu") for _ in range(count)]

    def size(self) -> int:
        return len(self.buffer)

    def state_dict(self) -> dict[str, Any]:
        """The filled rows as numpy views: Ray puts them in its object store as they are and the driver maps them
        from there without a copy (a torch tensor is pickled: a copy in the store and another in the driver)."""
        state = self.buffer.state_dict()
        state["data"] = {k: v.numpy() for k, v in state["data"].items()}
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.buffer.load_state_dict(state)


class EvaluatorWorker:
    def __init__(self, kwargs: dict[str, Any], registries: dict[str, dict[str, Any]] | None = None,
                 num_threads: int = 1):
        from gops_dsacd.create_pkg.create_evaluator import create_evaluator
        from gops_dsacd.trainer.evaluator.evaluator import takes_stop

        _setup_process(registries, num_threads, kwargs.get("plugins"))
        set_seed(stream_seed("evaluator", kwargs["seed"]))  # not the driver's streams (each evaluation seeds its own)
        self.seed = kwargs["seed"]
        self.evaluator = create_evaluator(**kwargs)
        self.networks = _build_networks(kwargs)
        self._stop = threading.Event()
        self._takes_stop = takes_stop(self.evaluator)

    def request_stop(self) -> None:
        """The run is stopping (Ctrl-C, SIGTERM): the evaluation in progress ends before its next episode. The actor
        has two threads (RemoteEvaluator), so this runs while `evaluate` does."""
        self._stop.set()

    def evaluate(self, weights: Packed, iteration: int) -> dict[str, float]:
        """As the serial trainer evaluates: on an RNG seeded by (seed, iteration), so that the same networks give
        the same returns under either trainer, whatever was evaluated before (a diffusion policy's chains draw
        noise). A stop request raises EvaluationStopped; the resumed run evaluates these networks again."""
        from gops_dsacd.trainer.evaluator.evaluator import run_seeded_evaluation

        _load_weights(self.networks, weights)
        extra = {"stop": self._stop.is_set} if self._takes_stop else {}
        return run_seeded_evaluation(self.evaluator, self.networks, iteration, self.seed, "cpu", **extra)


class LearnerWorker:
    def __init__(self, kwargs: dict[str, Any], index: int, registries: dict[str, dict[str, Any]] | None = None,
                 num_threads: int = 1):
        from gops_dsacd.create_pkg.create_alg import create_alg

        _setup_process(registries, num_threads, kwargs.get("plugins"))
        set_seed(stream_seed(f"learner{index}", kwargs["seed"]))
        self.alg = create_alg(**kwargs)

    def compute(self, weights: Packed, data: dict[str, torch.Tensor],
                iteration: int) -> tuple[dict[str, float], dict[str, Any]]:
        """Gradients of the update of `iteration` at `weights` on `data`, packed (pack_update) for the trip back."""
        t0 = time.perf_counter()
        _load_weights(self.alg.networks, weights)
        info, update = self.alg.get_remote_update_info(data, iteration)
        info["learner_time_ms"] = 1000 * (time.perf_counter() - t0)  # in the actor: compare with the driver's rate
        return info, pack_update(update)

    def state_dict(self) -> dict[str, Any]:
        return {"rng": rng_states()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        set_rng_states(state["rng"])


def _actor_restarted() -> bool:
    try:
        import ray

        with warnings.catch_warnings():  # Ray warns about an attribute it reads internally
            warnings.simplefilter("ignore")
            return bool(ray.is_initialized() and ray.get_runtime_context().was_current_actor_reconstructed)
    except (ImportError, AttributeError, RuntimeError, AssertionError):  # not inside an actor
        return False


def average_updates(results: list[tuple[dict[str, float], dict[str, Any]]],
                    rules: dict[str, str] | None = None) -> tuple[dict[str, float], dict[str, Any]]:
    """One update from the (info, update_info) of learners that computed at the same weights and iteration on
    batches of equal size: gradients and floating statistics averaged, integer statistics (counters) taken from the
    first, envelopes (the algorithm's STAT_RULES "min" / "max", passed as `rules`) their extreme, logged floats
    averaged. For a loss that is a batch mean of per-sample terms this is the update on the
    concatenated batch; a batch statistic inside the loss (DSAC-T's b, DSAC-D's return statistics) makes it close,
    not equal."""
    infos, updates = [r[0] for r in results], [r[1] for r in results]
    iterations = {u["iteration"] for u in updates}
    if len(iterations) != 1:
        raise ValueError(f"updates of different iterations {sorted(iterations)} cannot be averaged")
    grads: dict[str, list[torch.Tensor | None]] = {}
    for name in updates[0]["grads"]:
        columns = zip(*(u["grads"][name] for u in updates))
        grads[name] = [None if all(g is None for g in col)
                       else torch.stack([torch.zeros_like(_first(col)) if g is None else g for g in col]).mean(0)
                       for col in columns]
    stats = {}
    rules = rules or {}
    for key, value in updates[0]["stats"].items():
        column = torch.stack([u["stats"][key] for u in updates])
        rule = rules.get(key.rsplit(".", 1)[-1])
        if rule in ("min", "max"):  # an envelope of the concatenated batch: the extreme of the shares'
            stats[key] = column.amin(0) if rule == "min" else column.amax(0)
        else:
            stats[key] = column.mean(0) if value.is_floating_point() else value
    keys = {k for i in infos for k in i}
    info = {k: sum(i[k] for i in infos if k in i) / sum(1 for i in infos if k in i) for k in keys}
    out = {"iteration": iterations.pop(), "grads": grads, "stats": stats}
    if "stats_before" in updates[0]:  # the same weights for all: the first's
        out["stats_before"] = updates[0]["stats_before"]
    return info, out


def _first(column: tuple[torch.Tensor | None, ...]) -> torch.Tensor:
    return next(g for g in column if g is not None)
