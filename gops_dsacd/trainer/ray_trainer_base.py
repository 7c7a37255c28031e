"""What the two Ray trainers share: the actors, warm-up, sample routing, evaluation in its own actor, checkpoints.

It is the serial trainer with the sampler, buffer and evaluator replaced by handles of Ray actors, so the results
folder, logs, NaN guard, Ctrl-C handling and resume are the serial trainer's own code. The subclasses write `_step`.
Ray is imported only when a trainer is built; without it the error names the trainer and the install command.
"""
from __future__ import annotations

import math
import os
import time
from typing import Any

from tqdm import tqdm

from gops_dsacd.trainer.buffer.replay_buffer import NonFiniteTransitionError
from gops_dsacd.trainer.checkpoint import checkpoint_path
from gops_dsacd.trainer.evaluator.evaluator import EvaluationStopped, close_evaluator
from gops_dsacd.trainer.off_serial_trainer import OffSerialTrainer
from gops_dsacd.trainer.ray_actors import ActorLostError, pack_state, registry_snapshot, unpack_state
from gops_dsacd.utils.config import RAY_DEFAULTS, MissingDependencyError


def require_ray(trainer: str) -> Any:
    try:
        import ray
    except ImportError as exc:
        raise MissingDependencyError(
            f"trainer={trainer!r} runs on Ray, which cannot be imported here ({exc}); install it with "
            f'pip install "ray[default]>=2.9" (in a checkout: pip install -e ".[ray]"), or use '
            f'trainer="off_serial_trainer"') from exc
    return ray


class RayTrainerBase(OffSerialTrainer):
    trainer_name = ""
    RESUME_ERRORS_AS_RAISED = (ActorLostError,)  # an actor lost on resume: not "a checkpoint that does not fit"

    def __init__(self, alg: Any, sampler: Any, buffer: Any, evaluator: Any, **kwargs: Any):
        self.ray = require_ray(self.trainer_name)
        from gops_dsacd.trainer import ray_support as rs

        self.cfg = {**RAY_DEFAULTS, **{k: kwargs[k] for k in RAY_DEFAULTS if k in kwargs}}
        self.sync_interval = self.cfg["sampler_sync_interval"]
        self.num_samplers, self.num_buffers = self.cfg["num_samplers"], self.cfg["num_buffers"]
        self.samplers = self.buffers = self.remote_evaluator = self.learners = None
        self._pending_eval: dict[str, Any] | None = None
        self._stopped_eval: dict[str, Any] | None = None  # an evaluation a stop request cut short: in the checkpoint
        self._sampler_weights: tuple[int, Any] | None = None  # (version, object ref) of the samplers' policy copy
        self._resumed_sampler_weights: Any = None
        self._batches = 0  # batches routed to the buffers since the warm-up (_stored_batches: less the lost ones)
        self._lost_at_warm_up = 0  # the buffers' lost_batches count at the end of the warm-up
        self._it0 = 0  # iteration at the end of the warm-up
        self._batch_count = 0  # replay batches drawn: picks the buffer round-robin
        self._last_log = (0, time.perf_counter(), 0)  # iteration, time and batches at the last log row
        sampler.close()  # the driver's own envs are not used: every sampler actor has its own
        close_evaluator(evaluator)  # nor its evaluator's: the evaluator actor has its own
        self._started_ray = rs.init_ray(self.cfg)
        try:
            rs.check_cluster_cpus(self.cfg)
            worker_kwargs = {k: v for k, v in kwargs.items() if k != "resume_from"}
            registries = registry_snapshot(worker_kwargs)
            self.buffers = rs.RemoteBuffers(worker_kwargs, self.cfg, registries)
            self.samplers = rs.RemoteSamplers(worker_kwargs, self.cfg, registries)
            self.remote_evaluator = rs.RemoteEvaluator(worker_kwargs, self.cfg, registries)
            if self.cfg["num_algs"] > 1:
                self.learners = rs.LearnerGroup(worker_kwargs, self.cfg, registries, self.buffers)
            rs.wait_ready(self.samplers.actors + self.buffers.actors + [self.remote_evaluator.actor]
                          + (self.learners.actors if self.learners is not None else []))
            super().__init__(alg, self.samplers, self.buffers, self.remote_evaluator, **kwargs)
        except BaseException:
            self._close_actors()
            raise

    def train(self) -> dict[str, Any]:
        try:
            return super().train()
        except ActorLostError as exc:  # the checkpoint on disk is left as it is: say which one it is
            path = checkpoint_path(self.save_folder)
            kept = (f"the last checkpoint is kept at {path} (iteration {self._checkpoint_iteration})"
                    if self._checkpoint_iteration >= 0 else "no checkpoint was written yet")
            raise type(exc)(f"{exc} at iteration {self.iteration}; {kept}{self._save_networks_of_a_lost_run()}") \
                from exc
        except NonFiniteTransitionError as exc:  # the buffers refused it: the checkpoint on disk holds none
            raise self._non_finite_transition(exc, "by") from None

    def _save_networks_of_a_lost_run(self) -> str:
        """The driver's networks outlive a lost actor: saved as apprfunc_<iteration>.pkl, so that up to
        checkpoint_interval iterations of training are not lost to example_run (a resume still starts from the
        checkpoint, whose buffers and samplers fit together). A note for the error message, or ""."""
        if self.iteration <= self._checkpoint_iteration or self._non_finite_parameter() is not None:
            return ""
        try:
            self._save_apprfunc()
        except OSError:
            return ""
        saved = f"apprfunc/apprfunc_{self.iteration}.pkl"
        way_on = ("a resume continues from the checkpoint" if self._checkpoint_iteration >= 0 else  # none to resume
                  f"there is no checkpoint to resume: a new run can start from them with ini_network_dir="
                  f"{os.path.join(self.save_folder, saved)}")
        return f"; the networks of iteration {self.iteration} are saved as {saved} (example_run runs them; {way_on})"

    # ---------------------------------------------------------------- samples
    def _publish_sampler_weights(self, packed: Any = None) -> None:
        """A new policy copy for the samplers (the current networks unless `packed` is given): each takes it with
        its next batch."""
        version = 0 if self._sampler_weights is None else self._sampler_weights[0] + 1
        self._sampler_weights = (version, self.ray.put(pack_state(self.networks) if packed is None else packed))

    def _route(self, results: list[tuple[int, Any, dict[str, Any]]]) -> None:
        """Finished batches go to their sampler's buffer without passing through the driver."""
        for i, batch_ref, info in sorted(results, key=lambda r: r[0]):  # sorted: the sync trainer is reproducible
            self.buffers.add(i % self.num_buffers, batch_ref)
            self._window["sampler_time_ms"].append(info["sampler_time_ms"])
            self._batches += 1

    def _warm_up(self, stop: Any = None) -> None:
        """Random actions until each buffer holds its share of buffer_warm_size, in rounds of one batch from every
        sampler stored in sampler order (so that a seeded sync run is reproducible); a stop request ends it between
        two rounds."""
        need = math.ceil(self.warm_size / self.num_buffers)
        self.buffers.poll(block=True)
        warmed = False
        while min(self.buffers.sizes) < need and not (stop is not None and stop.requested):
            self._sample_round(None, random_action=True)
            warmed = True
        if warmed:  # warm-up batches are not training samples (a resume past the warm-up keeps its restored window)
            self._window.pop("sampler_time_ms", None)
        self._batches, self._it0 = 0, self.iteration
        self._lost_at_warm_up = self.buffers.lost_batches
        # a resumed run acts with the policy copy its samplers had, not with the newer networks
        self._publish_sampler_weights(self._resumed_sampler_weights)
        self._resumed_sampler_weights = None
        self._last_log = (self.iteration, time.perf_counter(), self._stored_batches())

    def _sample_round(self, weights: tuple[int, Any] | None, random_action: bool = False,
                      launched: bool = False) -> None:
        """One batch from every sampler (launched here unless `launched`), stored in sampler order once all are
        in; a sampler that died is launched again once Ray has restarted it."""
        if not launched:
            for i in self.samplers.idle():
                self.samplers.launch(i, weights, random_action)
        delivered: list[tuple[int, Any, dict[str, Any]]] = []
        while True:
            delivered += self.samplers.collect(timeout=None)
            done = {r[0] for r in delivered}
            if len(done) == len(self.samplers):
                break
            for i in self.samplers.idle():
                if i not in done:
                    self.samplers.launch(i, weights, random_action)
            if not self.samplers.num_in_flight:
                time.sleep(0.05)  # the missing samplers are restarting
        self._route(delivered)
        self.buffers.poll(block=True)

    def _stored_batches(self) -> int:
        """Sampler batches stored since the warm-up: those routed, less any lost before their buffer fetched them
        (counted as delivered, they made the async schedule believe its samples-per-update ratio held)."""
        return self._batches - (self.buffers.lost_batches - self._lost_at_warm_up)

    def _batches_due(self, iteration: int) -> int:
        """Batches the serial trainer's schedule has taken by the update of `iteration`: every sampler gives
        sample_batch_size env steps every sample_interval iterations."""
        return ((iteration - self._it0) // self.sample_interval + 1) * self.num_samplers

    def _replay_batch(self, batch_size: int, count: int | None = None) -> tuple[Any, int]:
        """(object ref of a replay batch, or of `count` of them, buffer index), the buffers taken in turn."""
        j = self._batch_count % self.num_buffers
        self._batch_count += 1
        return self.buffers.sample(j, batch_size, count), j

    # ---------------------------------------------------------------- evaluation in its own actor
    def _evaluate(self, start: float) -> None:
        self._poll_evaluation(block=True)  # one at a time: rows stay in order
        if self._stop_requested():  # as the serial trainer's evaluator would stop before its first
            tqdm.write(f"evaluation at iteration {self.iteration} not started (the run is stopping); it is run "
                       "when the run resumes")  # episode; a resume at this iteration evaluates it first
            return
        weights = self.ray.put(pack_state(self.networks))
        self._pending_eval = {"job": self.remote_evaluator.submit(weights, self.iteration),
                              "weights": weights,
                              "elapsed": self._elapsed(start), "samples": self.samplers.total_steps}

    def _poll_evaluation(self, block: bool = False) -> None:
        pending = self._pending_eval
        if pending is None:
            return
        try:
            result = self.remote_evaluator.result(pending["job"], block, self._stop_requested)
        except EvaluationStopped as exc:  # the checkpoint keeps its networks; a resume runs it again first
            self._pending_eval, self._stopped_eval = None, pending
            tqdm.write(f"{exc}; it is run again when the run resumes")
            return
        if result is None:
            return
        self._pending_eval = None
        self._record_evaluation(result, pending["elapsed"], pending["samples"],
                                lambda: unpack_state(self.networks.state_dict(), self.ray.get(pending["weights"])))

    def _finish_evaluations(self) -> None:
        self._poll_evaluation(block=True)

    def _evaluated_at(self, iteration: int) -> bool:
        """Logged, or in flight: a resumed run's re-run of the evaluation a stop cut short at this iteration."""
        pending = self._pending_eval
        return super()._evaluated_at(iteration) or (pending is not None and pending["job"]["args"][1] == iteration)

    # ---------------------------------------------------------------- logs, checkpoints, shutdown
    def _speed_values(self, values: dict[str, float]) -> dict[str, float]:
        """Wall-clock iterations per second (sampling and learning overlap, so their times do not add up) and the
        sampler batches stored per iteration, both over the log window (the batches were a mean since the warm-up,
        which a resume restarted)."""
        it0, t0, b0 = self._last_log
        now = time.perf_counter()
        self._last_log = (self.iteration, now, self._stored_batches())
        out = {"sampler_restarts": float(self.samplers.restarts)}
        if now > t0 and self.iteration > it0:
            out["iterations_per_s"] = (self.iteration - it0) / (now - t0)
            out["batches_per_iteration"] = (self._stored_batches() - b0) / (self.iteration - it0)
        return out

    def _quiesce(self) -> None:
        """Every batch in flight delivered and stored, the evaluation in flight logged: a consistent state."""
        self._route(self.samplers.wait_until_idle())
        self.buffers.poll(block=True)
        self._poll_evaluation(block=True)

    def state(self, start: float) -> dict[str, Any]:
        self._quiesce()
        state = super().state(start)
        state["trainer"] = self.trainer_name
        state["learners"] = self.learners.state_dict() if self.learners is not None else None
        state["batch_count"] = self._batch_count
        state["sampler_weights"] = None if self._sampler_weights is None else self.ray.get(self._sampler_weights[1])
        cut = self._stopped_eval  # the evaluator keeps no state: each evaluation seeds its own RNG
        state["stopped_evaluation"] = None if cut is None else {
            "iteration": cut["job"]["args"][1], "weights": self.ray.get(
                cut["weights"]), "elapsed": cut["elapsed"], "samples": cut["samples"]}
        return state

    def _remember_good_state(self) -> None:
        super()._remember_good_state()
        self._good_state["sampler_weights"] = self._sampler_weights  # the samplers' copy at that point

    def _good_state_extras(self, good: dict[str, Any]) -> dict[str, Any]:
        """The samplers' policy copy of the good point: the current one may already hold the diverged networks
        (it is published before the iteration's NaN check), and a resume would hand those to the samplers."""
        ref = good.get("sampler_weights")
        return {"sampler_weights": None if ref is None else self.ray.get(ref[1])}

    def load_state(self, state: dict[str, Any]) -> None:
        super().load_state(state)
        self._batch_count = state.get("batch_count", 0)
        self._resumed_sampler_weights = state.get("sampler_weights")
        if self.learners is not None and state.get("learners") is not None:
            self.learners.load_state_dict(state["learners"])
        # state["evaluator"] (the evaluator actor's RNGs, 2026-12-20 to 12-24) is no longer read: each evaluation
        # seeds its own RNG by (seed, iteration) now
        cut = state.get("stopped_evaluation")  # absent before 2026-12-23
        if cut is not None:  # first: its row comes out as the uninterrupted run's
            weights = self.ray.put(cut["weights"])
            self._pending_eval = {"job": self.remote_evaluator.submit(weights, cut["iteration"]),
                                  "weights": weights, "elapsed": cut["elapsed"], "samples": cut["samples"]}

    def _close_actors(self) -> None:
        for group in (self.samplers, self.learners, self.buffers, self.remote_evaluator):
            if group is not None:
                group.close()
        if getattr(self, "_started_ray", False) and self.ray.is_initialized():
            self.ray.shutdown()

    def _close(self) -> None:
        self._close_actors()
