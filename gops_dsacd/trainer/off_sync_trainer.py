"""Off-policy synchronous trainer on Ray (GOPS's off_sync_trainer): the async trainer's pieces in lock-step.

Every sample_interval iterations all `num_samplers` samplers collect one batch each (acting with the policy copy
refreshed every `sampler_sync_interval` iterations) while the update of that iteration is computed; the iteration
ends when every batch is stored (in sampler order, so a seeded run is reproducible). The update: with
`num_algs = 1` the driver's `local_update` on replay_batch_size transitions; with `num_algs > 1` each learner actor
computes the gradients of its replay_batch_size / num_algs transitions at the same weights, and the driver applies
their average with `remote_update`. For losses that are batch means (SAC, TD3) that is the update of one learner on
the concatenated batch; a batch statistic inside a loss (DSAC-T's b, DSAC-D's return statistics) makes it close to it.
"""
from __future__ import annotations

import time

from gops_dsacd.trainer.ray_trainer_base import RayTrainerBase


class OffSyncTrainer(RayTrainerBase):
    trainer_name = "off_sync_trainer"

    def _step(self, start: float) -> None:
        it = self.iteration
        sampling = it % self.sample_interval == 0
        if sampling:  # launched first: the samplers run while the update is computed
            for i in self.samplers.idle():
                self.samplers.launch(i, self._sampler_weights)
        t0 = time.perf_counter()
        info = self._update(it)
        self._window["alg_time_ms"].append(1000 * (time.perf_counter() - t0))
        if sampling:
            self._sample_round(self._sampler_weights, launched=True)
        if (it + 1) % self.sync_interval == 0:
            self._publish_sampler_weights()
        self._poll_evaluation()
        self._finish_iteration(info, start)

    def _update(self, it: int) -> dict[str, float]:
        if self.learners is None:
            ref, j = self._replay_batch(self.batch_size)
            data = {k: v.to(self.device) for k, v in self.buffers.get(ref, j).items()}
            return self.alg.local_update(data, it)
        share = self.batch_size // len(self.learners)  # validated: replay_batch_size % num_algs == 0
        batches = [self._replay_batch(share)[0] for _ in range(len(self.learners))]
        return self.learners.sync_update(self.alg, batches, it)
