"""Driver-side handles of the Ray trainers' actors (the worker logic is in ray_actors.py). Imports Ray: only the Ray
trainers import this module, after checking that Ray is installed.

- RemoteSamplers: the sampler actors as one sampler: launch batches, collect the finished ones, restart handling,
  states for checkpoints. A dead sampler is restarted by Ray (`max_restarts`); its lost batch is simply not counted.
- RemoteBuffers: the replay-buffer actors; any loss of one raises BufferActorLostError.
- RemoteEvaluator: the evaluation actor (restarted like a sampler; an evaluation cut short is run again).
- LearnerGroup: learner actors that compute gradients at weights sent with each call (num_algs > 1).
"""
from __future__ import annotations

import math
import os
import socket
import time
import warnings
from typing import Any, Callable

import ray
import torch
from ray.exceptions import ObjectLostError, RayActorError, RayTaskError

from gops_dsacd.trainer.buffer.replay_buffer import NonFiniteTransitionError
from gops_dsacd.trainer.ray_actors import (ActorLostError, BufferActorLostError, BufferWorker, EvaluatorWorker,
                                           LearnerActorLostError, LearnerWorker, SamplerActorLostError,
                                           SamplerWithoutWeightsError, SamplerWorker, average_updates,
                                           unpack_update)
from gops_dsacd.trainer.evaluator.evaluator import EvaluationStopped

RESTART_BACKOFF_S = 0.2  # wait before calling a restarting actor again
RESTART_TIMEOUT_S = 120.0  # an actor unreachable this long counts as lost
ACTOR_START_TIMEOUT_S = 300.0  # actors not placed by then wait for resources the cluster lacks
STOP_POLL_S = 0.2  # a blocking wait for the evaluation checks for a stop request this often


def init_ray(cfg: dict[str, Any]) -> bool:
    """Join the cluster at cfg["address"], or start a local one; True when this call started Ray (and the trainer
    should shut it down). An already initialised Ray (a test's or the user's) is used as it is."""
    if ray.is_initialized():
        ignored = [f"{k}={cfg[k]!r}" for k in ("address", "ray_num_cpus") if cfg.get(k) not in (None, "local")]
        if ignored:
            warnings.warn(f"Ray is already initialised in this process: {', '.join(ignored)} not used (the running "
                          "Ray is)")
        return False
    if starts_local_cluster(cfg):  # "local": never pick up a RAY_ADDRESS or a running `ray start` by accident
        cores = os.cpu_count() or 1
        if cfg.get("ray_num_cpus") is not None and cfg["ray_num_cpus"] > cores:  # Ray takes any number
            warnings.warn(f"ray_num_cpus={cfg['ray_num_cpus']} is more than this machine's {cores} cores: the "
                          "actors it lets start share them (each runs slower); allowed without this warning: up "
                          f"to {cores}", stacklevel=2)
        ray.init(address="local", num_cpus=cfg["ray_num_cpus"], include_dashboard=False)
        return True
    check_reachable(cfg["address"])
    try:
        ray.init(address=cfg["address"])
    except ConnectionError as exc:  # 'auto' without a cluster, a head that went away between the check and here
        from gops_dsacd.utils.config import ConfigError
        raise ConfigError(f"address={cfg['address']!r}: Ray could not join a cluster there ("
                          f"{str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__}); "
                          f"{_ADDRESS_ADVICE}") from None
    return True


_ADDRESS_ADVICE = ("start the head first (`ray start --head --port <port>`, README, \"Distributed training "
                   "(Ray)\"), or train on a local Ray with --address local (a resumed run takes the address from "
                   "its config.json: --resume <folder> --address local)")
CONNECT_TIMEOUT_S = 5.0  # a head that answers does so at once; Ray's own retries took about 14 minutes


def check_reachable(address: str) -> None:
    """A host:port where nothing answers stops in seconds with one line (Ray retried silently for about 14
    minutes, then raised ConnectionError naming an address the user never typed). 'auto' and ray:// addresses are
    left to Ray."""
    from gops_dsacd.utils.config import ConfigError

    if address == "auto" or "://" in address or ":" not in address:
        return
    if address.count(":") > 1 and not address.startswith("["):  # a bare IPv6 address: where its port is, is Ray's
        return
    host, _, port = address.rpartition(":")
    if not port.isdigit():
        return
    try:
        socket.getaddrinfo(host.strip("[]"), int(port))
    except socket.gaierror as exc:  # a typo in the name: not a head to start
        raise ConfigError(f"address={address!r}: the host {host!r} does not resolve ({exc.strerror}); allowed: "
                          "a head's host:port, 'auto', or 'local'") from None
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=CONNECT_TIMEOUT_S).close()
    except OSError as exc:
        why = (f"no answer within {CONNECT_TIMEOUT_S:g} s" if isinstance(exc, socket.timeout) else
               (exc.strerror or type(exc).__name__).lower())
        raise ConfigError(f"address={address!r}: nothing answers there ({why}); "
                          f"{_ADDRESS_ADVICE}") from None


def starts_local_cluster(cfg: dict[str, Any]) -> bool:
    return cfg["address"] in (None, "local")


def check_cluster_cpus(cfg: dict[str, Any]) -> None:
    """Actors reserving more CPUs than the cluster has would wait forever: stop (a local cluster, the run's own or
    one already started in this process) or warn (a joined cluster may grow: autoscaling, machines still joining;
    wait_ready stops the run if its actors are not placed in ACTOR_START_TIMEOUT_S)."""
    need = cfg["num_samplers"] * cfg["sampler_num_cpus"]
    terms = f"num_samplers * sampler_num_cpus = {cfg['num_samplers']} * {cfg['sampler_num_cpus']:g}"
    if cfg["num_algs"] > 1:  # one learner is the driver itself, which reserves nothing
        need += cfg["num_algs"] * cfg["learner_num_cpus"]
        terms += f" + num_algs * learner_num_cpus = {cfg['num_algs']} * {cfg['learner_num_cpus']:g}"
    have = ray.cluster_resources().get("CPU", 0.0)
    if need <= have + 1e-9:
        return
    msg = (f"the actors reserve {terms} = {need:g} CPUs but the Ray cluster has {have:g}; lower num_samplers, or "
           "sampler_num_cpus" + (" / learner_num_cpus" if cfg["num_algs"] > 1 else "")
           + " (fractions are allowed), or add machines")
    if starts_local_cluster(cfg):
        from gops_dsacd.utils.config import ConfigError
        raise ConfigError(msg)
    warnings.warn(msg + "; actors wait until the cluster has them")


def wait_ready(actors: list[Any], timeout_s: float = ACTOR_START_TIMEOUT_S) -> None:
    """Block until every actor is constructed; an actor that failed to build raises its error here, and actors
    still unplaced after `timeout_s` (their CPU reservations exceed what the cluster offers) stop the run."""
    refs = [a.__ray_ready__.remote() for a in actors]
    ready, pending = ray.wait(refs, num_returns=len(refs), timeout=timeout_s)
    ray.get(ready)  # raises the construction error of an actor that failed
    if pending:
        raise RuntimeError(f"{len(pending)} of {len(refs)} actors did not start within {timeout_s:g} s: the cluster "
                           f"lacks the CPUs (or GPUs) they reserve; lower sampler_num_cpus / learner_num_cpus or add "
                           f"machines (ray status shows the resources)")


def _kill(actors: list[Any]) -> None:
    for actor in actors:
        try:
            ray.kill(actor)
        except Exception:  # already gone: nothing to free
            pass


class RemoteSamplers:
    def __init__(self, kwargs: dict[str, Any], cfg: dict[str, Any], registries: dict[str, Any]):
        cpus = cfg["sampler_num_cpus"]
        self.max_restarts = cfg["sampler_max_restarts"]
        cls = ray.remote(num_cpus=cpus, max_restarts=self.max_restarts, max_task_retries=0)(SamplerWorker)
        # one torch thread whatever the reservation: acting on a few envs gains nothing from more, and spinning
        # threads on shared cores cost a lot
        self.actors = [cls.remote(kwargs, i, registries, 1) for i in range(cfg["num_samplers"])]
        self.in_flight: dict[Any, tuple[int, Any]] = {}  # info ref -> (sampler index, batch ref)
        self.version = [-1] * len(self.actors)  # version of the weights each sampler holds (-1: its own initial)
        self.broken_since: list[float | None] = [None] * len(self.actors)
        self.retry_at = [0.0] * len(self.actors)
        self.restarts = 0  # of all samplers (logged as sampler_restarts)
        self.restarts_of = [0] * len(self.actors)
        self.total_steps = 0
        self.finished_returns: list[float] = []

    def __len__(self) -> int:
        return len(self.actors)

    @property
    def num_in_flight(self) -> int:
        return len(self.in_flight)

    def idle(self, depth: int = 1) -> list[int]:
        """Samplers with fewer than `depth` batches in flight (not waiting out a restart), least busy first."""
        busy = [0] * len(self.actors)
        for i, _ in self.in_flight.values():
            busy[i] += 1
        now = time.monotonic()
        free = [i for i in range(len(self.actors)) if busy[i] < depth and now >= self.retry_at[i]]
        return sorted(free, key=lambda i: busy[i])

    def launch(self, i: int, weights: tuple[int, Any] | None, random_action: bool = False) -> None:
        """Start one batch on sampler i; the weights (version, object ref) travel only if it lacks that version."""
        ref = None
        if weights is not None and self.version[i] != weights[0]:
            ref = weights[1]
            self.version[i] = weights[0]
        batch_ref, info_ref = self.actors[i].sample.options(num_returns=2).remote(ref, random_action)
        self.in_flight[info_ref] = (i, batch_ref)

    def collect(self, timeout: float | None) -> list[tuple[int, Any, dict[str, Any]]]:
        """(index, batch ref, info) of the finished batches: waits up to `timeout` s (None: until one finishes)."""
        if not self.in_flight:
            return []
        refs = list(self.in_flight)
        ready, rest = ray.wait(refs, num_returns=1, timeout=timeout)
        if ready and rest:
            ready += ray.wait(rest, num_returns=len(rest), timeout=0)[0]
        out = []
        for ref in ready:
            i, batch_ref = self.in_flight.pop(ref)
            try:
                info = ray.get(ref)
            except (RayActorError, SamplerWithoutWeightsError) as exc:  # died in the task, or between two tasks
                self._failed(i, exc)
                continue
            self.broken_since[i] = None
            self.total_steps += info["steps"]
            self.finished_returns += info.pop("finished_returns")
            out.append((i, batch_ref, info))
        return out

    def _failed(self, i: int, exc: Exception) -> None:
        """Sampler i died (Ray restarts it) or is still restarting: it gets the weights again and is retried soon."""
        now = time.monotonic()
        if self.broken_since[i] is None:
            self.broken_since[i] = now
            self.restarts += 1
            self.restarts_of[i] += 1
            warnings.warn(f"sampler actor {i} died ({type(exc).__name__}); Ray restarts it "
                          f"(its restart {self.restarts_of[i]}, {self.restarts} of this run)")
        # Ray's max_restarts counts per actor: so does this check
        if self.restarts_of[i] > self.max_restarts or now - self.broken_since[i] > RESTART_TIMEOUT_S:
            raise SamplerActorLostError(f"sampler actor {i} died and could not be restarted "
                                        f"(sampler_max_restarts={self.max_restarts}): {exc}") from exc
        self.version[i] = -1
        self.retry_at[i] = now + RESTART_BACKOFF_S

    def wait_until_idle(self) -> list[tuple[int, Any, dict[str, Any]]]:
        out = []
        while self.in_flight:
            out += self.collect(timeout=None)
        return out

    def pop_finished_returns(self) -> list[float]:
        returns, self.finished_returns = self.finished_returns, []
        return returns

    def state_dict(self) -> dict[str, Any]:
        self.wait_until_idle()  # the caller routes nothing here: it drained the samplers before
        states = [_get_retrying(lambda a=a: a.state_dict.remote(), f"sampler actor {i}", SamplerActorLostError,
                                self.max_restarts > 0) for i, a in enumerate(self.actors)]
        return {"samplers": states, "total_steps": self.total_steps, "restarts": self.restarts,
                "finished_returns": list(self.finished_returns)}  # ended since the last log row: the next one's

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if "samplers" not in state:
            raise ValueError("this checkpoint was written by off_serial_trainer; the Ray trainers resume only their "
                             "own checkpoints (one sampler state per sampler actor)")
        if len(state["samplers"]) != len(self.actors):
            raise ValueError(f"the checkpoint holds {len(state['samplers'])} sampler states but num_samplers="
                             f"{len(self.actors)}; resume with the num_samplers of that run")
        ray.get([a.load_state_dict.remote(s) for a, s in zip(self.actors, state["samplers"])])
        self.total_steps = state["total_steps"]
        # the run's count goes on (logged as sampler_restarts); each new actor has Ray's full restart budget again
        self.restarts = state.get("restarts", 0)  # absent before 2026-12-23
        self.finished_returns = list(state.get("finished_returns", []))  # absent before 2026-12-20

    def close(self) -> None:
        """Close the envs first (an async vector env has worker processes of its own), then end the actors."""
        refs = []
        for a in self.actors:
            try:
                refs.append(a.close.remote())
            except Exception:  # a dead actor has nothing to close
                pass
        try:
            ray.wait(refs, num_returns=len(refs), timeout=10)
        except Exception:
            pass
        _kill(self.actors)


class RemoteBuffers:
    def __init__(self, kwargs: dict[str, Any], cfg: dict[str, Any], registries: dict[str, Any]):
        n = cfg["num_buffers"]
        # the buffers share buffer_max_size: more buffers hold the same number of transitions in all
        self.capacity = math.ceil(kwargs["buffer_max_size"] / n)
        self.buffer_max_size = kwargs["buffer_max_size"]
        per_buffer = {**kwargs, "buffer_max_size": self.capacity}
        cls = ray.remote(num_cpus=0, max_restarts=0)(BufferWorker)
        self.actors = [cls.remote(per_buffer, j, registries) for j in range(n)]
        self.sizes = [0] * n
        self.pending: dict[Any, int] = {}  # add_batch ref -> buffer index
        self.lost_batches = 0  # sampler batches lost before their buffer fetched them (the samplers make them up)

    def _lost(self, j: int, exc: Exception) -> BufferActorLostError:
        return BufferActorLostError(f"replay-buffer actor {j} was lost ({type(exc).__name__}): its transitions are "
                                    f"gone, training stops")

    def add(self, j: int, batch_ref: Any) -> None:
        self.pending[self.actors[j].add_batch.remote(batch_ref)] = j

    def poll(self, block: bool = False) -> None:
        """Take in the sizes reported by finished adds (all of them when `block`)."""
        if not self.pending:
            return
        refs = list(self.pending)
        ready = refs if block else ray.wait(refs, num_returns=len(refs), timeout=0)[0]
        for ref in ready:
            j = self.pending.pop(ref)
            try:
                self.sizes[j] = ray.get(ref)
            except RayActorError as exc:
                raise self._lost(j, exc) from exc
            except NonFiniteTransitionError as exc:  # Ray's error is also of its cause's class: its message alone
                cause = exc.cause if isinstance(getattr(exc, "cause", None), Exception) else exc
                raise NonFiniteTransitionError(f"replay-buffer actor {j} refused a batch: {cause}") from None
            except ObjectLostError as exc:  # the batch died with its sampler's node before the buffer fetched it
                self.lost_batches += 1
                warnings.warn(f"a sampler batch for replay-buffer actor {j} was lost ({type(exc).__name__}); "
                              "training goes on without it (it does not count as stored)")

    def sample(self, j: int, batch_size: int, count: int | None = None) -> Any:
        """Object ref of one replay batch, or of a list of `count` batches."""
        if count is None:
            return self.actors[j].sample_batch.remote(batch_size)
        return self.actors[j].sample_batches.remote(batch_size, count)

    def get(self, ref: Any, j: int) -> Any:
        try:
            return ray.get(ref)
        except RayActorError as exc:
            raise self._lost(j, exc) from exc

    def check_alive(self) -> None:
        for j, a in enumerate(self.actors):
            self.get(a.size.remote(), j)

    def __len__(self) -> int:
        self.poll()
        return sum(self.sizes)

    def state_dict(self) -> dict[str, Any]:
        """Every buffer's rows as tensors over the read-only arrays that ray.get maps from the object store: the
        checkpoint writes them without a copy in the driver (one copy of each buffer sits in the store meanwhile)."""
        self.poll(block=True)
        states = [self.get(a.state_dict.remote(), j) for j, a in enumerate(self.actors)]
        with warnings.catch_warnings():  # torch warns that the arrays are not writable: they are only read
            warnings.simplefilter("ignore", UserWarning)
            for state in states:
                state["data"] = {k: torch.from_numpy(v) for k, v in state["data"].items()}
        return {"buffers": states}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if "buffers" not in state:
            raise ValueError("this checkpoint was written by off_serial_trainer; the Ray trainers resume only their "
                             "own checkpoints (one buffer state per buffer actor)")
        if len(state["buffers"]) != len(self.actors):
            raise ValueError(f"the checkpoint holds {len(state['buffers'])} buffer states but num_buffers="
                             f"{len(self.actors)}; resume with the num_buffers of that run")
        sizes = [s["size"] for s in state["buffers"]]
        if max(sizes) > self.capacity:  # checked here: an actor's own error reaches the driver inside Ray's traceback
            raise ValueError(f"the checkpoint's replay buffers hold {sum(sizes)} transitions ({max(sizes)} in one of "
                             f"its {len(sizes)}), more than buffer_max_size={self.buffer_max_size} gives each of "
                             f"num_buffers={len(sizes)} (ceil(buffer_max_size / num_buffers) = {self.capacity}); "
                             f"allowed: buffer_max_size >= {max(sizes) * len(sizes)}")
        ray.get([a.load_state_dict.remote(s) for a, s in zip(self.actors, state["buffers"])])
        self.sizes = [s["size"] for s in state["buffers"]]

    def close(self) -> None:
        _kill(self.actors)


class RemoteEvaluator:
    def __init__(self, kwargs: dict[str, Any], cfg: dict[str, Any], registries: dict[str, Any]):
        # two threads: request_stop reaches the actor while an evaluation runs (they are never two evaluations)
        cls = ray.remote(num_cpus=0, max_restarts=cfg["sampler_max_restarts"], max_task_retries=0,
                         max_concurrency=2)(EvaluatorWorker)
        self.actor = cls.remote(kwargs, registries)
        self.restarts = cfg["sampler_max_restarts"] > 0

    def submit(self, weights_ref: Any, iteration: int) -> dict[str, Any]:
        args = (weights_ref, iteration)
        return {"ref": self.actor.evaluate.remote(*args), "args": args}

    def result(self, job: dict[str, Any], block: bool,
               stop: Callable[[], bool] | None = None) -> dict[str, float] | None:
        """The evaluation's result, or None while it runs (block=False); a restarted evaluator runs it again.
        Blocking, it waits in short steps and, once `stop()` says so, asks the actor to stop: the evaluation then
        ends before its next episode and EvaluationStopped is raised here."""
        if not block and not ray.wait([job["ref"]], timeout=0)[0]:
            return None
        while block and not ray.wait([job["ref"]], timeout=STOP_POLL_S)[0]:
            if stop is not None and not job.get("stop_sent") and stop():
                self.actor.request_stop.remote()
                job["stop_sent"] = True
        try:
            return ray.get(job["ref"])
        except RayTaskError as exc:
            if isinstance(getattr(exc, "cause", None), EvaluationStopped):
                raise exc.cause from None
            raise
        except RayActorError:
            return _get_retrying(lambda: self.actor.evaluate.remote(*job["args"]), "the evaluator actor",
                                 ActorLostError, self.restarts)

    def close(self) -> None:
        _kill([self.actor])


class LearnerGroup:
    """num_algs learner actors; the driver's algorithm is the central learner that applies what they compute."""

    def __init__(self, kwargs: dict[str, Any], cfg: dict[str, Any], registries: dict[str, Any],
                 buffers: RemoteBuffers | None = None):
        cpus = cfg["learner_num_cpus"]
        gpus = 1.0 / cfg["num_algs"] if kwargs.get("enable_cuda") else 0  # they share the GPU (fractions)
        cls = ray.remote(num_cpus=cpus, num_gpus=gpus, max_restarts=0)(LearnerWorker)
        self.actors = [cls.remote(kwargs, j, registries, max(1, int(cpus))) for j in range(cfg["num_algs"])]
        self.buffers = buffers
        self.in_flight: dict[Any, int] = {}  # compute ref -> learner index

    def __len__(self) -> int:
        return len(self.actors)

    def compute(self, j: int, weights_ref: Any, data: Any, iteration: int) -> Any:
        ref = self.actors[j].compute.remote(weights_ref, data, iteration)
        self.in_flight[ref] = j
        return ref

    def idle(self) -> list[int]:
        busy = set(self.in_flight.values())
        return [j for j in range(len(self.actors)) if j not in busy]

    def get(self, ref: Any) -> tuple[dict[str, float], dict[str, Any]]:
        j = self.in_flight.pop(ref)
        try:
            info, update = ray.get(ref)
            return info, unpack_update(update)
        except RayActorError as exc:
            if self.buffers is not None:  # a learner's batch comes from a buffer: name the buffer if it died
                self.buffers.check_alive()
            raise LearnerActorLostError(f"learner actor {j} was lost ({type(exc).__name__}); training stops") from exc

    def wait_one(self) -> tuple[dict[str, float], dict[str, Any]]:
        """The first finished gradient of those in flight."""
        ready, _ = ray.wait(list(self.in_flight), num_returns=1)
        return self.get(ready[0])

    def sync_update(self, alg: Any, data: list[Any], iteration: int,
                    weights_ref: Any | None = None) -> dict[str, float]:
        """The learners compute at alg's current weights on data[j] (batches or object refs, equal sizes); their
        average is applied to alg with remote_update. Returns the averaged logged values."""
        from gops_dsacd.trainer.ray_actors import pack_state

        if len(data) != len(self.actors):
            raise ValueError(f"{len(data)} batches for {len(self.actors)} learners")
        weights_ref = weights_ref if weights_ref is not None else ray.put(pack_state(alg.networks))
        refs = [self.compute(j, weights_ref, d, iteration) for j, d in enumerate(data)]
        info, update = average_updates([self.get(r) for r in refs], alg.STAT_RULES)
        alg.remote_update(update)
        return info

    def state_dict(self) -> list[dict[str, Any]]:
        return ray.get([a.state_dict.remote() for a in self.actors])

    def load_state_dict(self, states: list[dict[str, Any]]) -> None:
        if len(states) != len(self.actors):
            raise ValueError(f"the checkpoint holds {len(states)} learner states but num_algs={len(self.actors)}")
        ray.get([a.load_state_dict.remote(s) for a, s in zip(self.actors, states)])

    def close(self) -> None:
        _kill(self.actors)


def _get_retrying(call: Callable[[], Any], what: str, error: type[Exception], restarts: bool = True) -> Any:
    """ray.get(call()), calling again while the actor restarts, up to RESTART_TIMEOUT_S (not at all for an actor
    that Ray does not restart, `restarts` False: waiting would only delay the error)."""
    deadline = time.monotonic() + RESTART_TIMEOUT_S
    while True:
        try:
            return ray.get(call())
        except RayActorError as exc:
            if not restarts or time.monotonic() > deadline:
                raise error(f"{what} is unreachable: {exc}") from exc
            time.sleep(RESTART_BACKOFF_S)
