"""Off-policy asynchronous trainer on Ray (GOPS's off_async_trainer): sampling and learning overlap.

`num_samplers` sampler actors collect batches with their own vector envs while the learner updates; a finished
batch goes straight to its sampler's buffer actor (sampler i feeds buffer i % `num_buffers`). The samplers' policy
copies are refreshed from the learner every `sampler_sync_interval` iterations. The learner is the driver's
algorithm (on the GPU with enable_cuda), which draws replay batches from the buffers in turn, four per call, the
next four requested while the current ones are used. With `num_algs > 1`, learner actors compute gradients
(`get_remote_update_info`) at the weights they were last sent, and the driver applies each as it arrives
(`remote_update`, one iteration each).

The samples-per-update ratio is the serial trainer's: every sampler gives sample_batch_size env steps per
sample_interval iterations (num_samplers * sample_batch_size / sample_interval env steps per iteration); the
samplers may run two rounds of batches ahead of that schedule (each with up to two batches queued, so none idles
waiting for the driver) and the learner one round behind it before either waits, which lets them overlap.
Evaluation runs in its own actor.
"""
from __future__ import annotations

import time
from collections import deque
from typing import Any

from gops_dsacd.trainer.ray_actors import pack_state
from gops_dsacd.trainer.ray_trainer_base import RayTrainerBase

PREFETCH_BATCHES = 4  # replay batches per call to a buffer actor: one round trip per four updates
SAMPLER_QUEUE = 2  # batches queued per sampler: it starts the next as soon as one is done


class OffAsyncTrainer(RayTrainerBase):
    trainer_name = "off_async_trainer"

    def __init__(self, alg: Any, sampler: Any, buffer: Any, evaluator: Any, **kwargs: Any):
        super().__init__(alg, sampler, buffer, evaluator, **kwargs)
        self._ready: deque[dict[str, Any]] = deque()  # replay batches at hand
        self._next_batches: tuple[Any, int] | None = None  # (ref, buffer) of the batches requested next
        self._tag = None  # iteration tag of the next gradient handed to a learner actor
        self._learner_weights: tuple[int, Any] | None = None  # (iteration, object ref) of the learners' weights

    def _step(self, start: float) -> None:
        self._feed_samplers()
        if self.learners is None:
            info = self._local_update()
        else:
            info = self._apply_learner_gradient()
        if (self.iteration + 1) % self.sync_interval == 0:
            self._publish_sampler_weights()
        self._poll_evaluation()
        self._finish_iteration(info, start)

    def _feed_samplers(self) -> None:
        """Keep the samplers near the schedule: launch batches (up to SAMPLER_QUEUE per sampler, so that a sampler
        never idles waiting for the driver) while the delivered and running ones are fewer than due plus
        SAMPLER_QUEUE rounds; store what finished; wait while the learner is a round ahead of the samples."""
        due, rounds = self._batches_due(self.iteration), self.num_samplers
        while True:
            while self._stored_batches() + self.samplers.num_in_flight < due + SAMPLER_QUEUE * rounds:
                free = self.samplers.idle(depth=SAMPLER_QUEUE)
                if not free:
                    break
                self.samplers.launch(free[0], self._sampler_weights)
            behind = self._stored_batches() < due - rounds
            if behind and not self.samplers.num_in_flight:
                time.sleep(0.05)  # every idle sampler is restarting
                continue
            self._route(self.samplers.collect(timeout=None if behind else 0))
            self.buffers.poll()
            if self._stored_batches() >= due - rounds:
                return

    def _local_update(self) -> dict[str, float]:
        if not self._ready:
            if self._next_batches is None:
                self._next_batches = self._replay_batch(self.batch_size, PREFETCH_BATCHES)
            ref, j = self._next_batches
            self._next_batches = self._replay_batch(self.batch_size, PREFETCH_BATCHES)  # drawn while these run
            self._ready.extend(self.buffers.get(ref, j))
        data = {k: v.to(self.device) for k, v in self._ready.popleft().items()}
        t0 = time.perf_counter()
        info = self.alg.local_update(data, self.iteration)
        self._window["alg_time_ms"].append(1000 * (time.perf_counter() - t0))
        return info

    def _apply_learner_gradient(self) -> dict[str, float]:
        """Every idle learner gets the current weights and a batch; the first gradient back is applied."""
        if self._tag is None:
            self._tag = self.iteration
        if self._learner_weights is None or self._learner_weights[0] != self.iteration:
            self._learner_weights = (self.iteration, self.ray.put(pack_state(self.networks)))
        for j in self.learners.idle():
            batch_ref, _ = self._replay_batch(self.batch_size)
            self.learners.compute(j, self._learner_weights[1], batch_ref, self._tag)
            self._tag += 1  # the tag sets the schedule (delayed policy steps) of that gradient
        info, update = self.learners.wait_one()
        t0 = time.perf_counter()
        self.alg.remote_update(update)
        self._window["alg_time_ms"].append(1000 * (time.perf_counter() - t0))
        return info
