"""Off-policy serial trainer: random warm-up, then per iteration sample (every `sample_interval`), store, one update.

Every `eval_interval` a deterministic evaluation on its own env, every `log_save_interval` TensorBoard and CSV logs,
every `apprfunc_save_interval` the networks, every `checkpoint_interval` a complete checkpoint (networks, targets,
optimizers, running statistics, replay buffer, env states, RNG states, counters) from which `--resume` continues
exactly. Ctrl-C stops at the end of the iteration and saves a checkpoint there; a non-finite loss or parameter,
or an error in the update with non-finite parameters, stops with an error after saving the last good state.
Nothing is written outside `save_folder`.
"""
from __future__ import annotations

import copy
import glob
import math
import os
import signal
import sys
import threading
import time
import warnings
from collections import defaultdict
from typing import Any, Callable

import torch
from tqdm import tqdm

from gops_dsacd.trainer.buffer.replay_buffer import NonFiniteTransitionError
from gops_dsacd.trainer.checkpoint import (checkpoint_path, cpu_state_dict, load_checkpoint, rng_states,
                                           save_checkpoint, set_rng_states, torch_save_atomic)
from gops_dsacd.trainer.evaluator.evaluator import (EvaluationStopped, close_evaluator, run_seeded_evaluation,
                                                    takes_stop)
from gops_dsacd.trainer.run_log import CsvTable, RunLog
from gops_dsacd.utils.common import get_device
from gops_dsacd.utils.config import ConfigError
from gops_dsacd.utils.plot import plot_learning_curve


class StopRequest:
    """SIGINT (or SIGTERM) during training: the first asks the loop to stop at the end of the current iteration,
    where the trainer saves a checkpoint that an uninterrupted run passes through (a checkpoint taken mid-step held
    the new samples under the old iteration number, and the resumed run diverged); a second stops at once (a
    SIGTERM within REPEAT_SIGTERM_S of the first SIGTERM counts as the same request).
    Outside the main thread (no signal handlers there) both keep Python's default."""

    # a SIGTERM this soon after the first is the same request: `timeout` sends it to the process and then to its
    # process group, a scheduler or `pkill` may signal each process of the job; a stop "at once" lost the checkpoint
    REPEAT_SIGTERM_S = 2.0

    def __init__(self) -> None:
        self.presses = 0
        self.signum = signal.SIGINT  # the first stop request's signal
        self._first_at = 0.0
        self._old: Any = None

    @property
    def name(self) -> str:
        return "Ctrl-C" if self.signum == signal.SIGINT else signal.Signals(self.signum).name

    @property
    def requested(self) -> bool:
        return self.presses > 0

    def _handle(self, signum: int, frame: Any) -> None:
        if (self.presses and signum == signal.SIGTERM == self.signum
                and time.monotonic() - self._first_at < self.REPEAT_SIGTERM_S):
            return
        self.presses += 1
        if self.presses > 1:
            raise training_stopped(self.signum)
        self.signum, self._first_at = signum, time.monotonic()
        print(f"\n{self.name}: stopping after the current iteration, warm-up batch or evaluation episode, with a "
              f"checkpoint (again: at once, without)", file=sys.stderr, flush=True)

    def __enter__(self) -> "StopRequest":
        # SIGTERM too: what a job scheduler or `timeout` sends when a time limit is up
        if threading.current_thread() is threading.main_thread():
            self._old = {sig: signal.signal(sig, self._handle) for sig in (signal.SIGINT, signal.SIGTERM)}
        return self

    def __exit__(self, *exc: Any) -> None:
        if self._old is not None:
            for sig, old in self._old.items():
                signal.signal(sig, old)


def training_stopped(signum: int = signal.SIGINT) -> KeyboardInterrupt:
    """The KeyboardInterrupt of training stopped by a signal (Ctrl-C, or SIGTERM from a scheduler or `timeout`),
    with `signum` saying which, so that train.main can exit with 128 + signum as for a process the signal killed.
    A plain KeyboardInterrupt, not a subclass: uncaught, Python exits 130 for it, and 1 with a traceback for a
    subclass."""
    exc = KeyboardInterrupt(signal.Signals(signum).name)
    exc.signum = int(signum)  # type: ignore[attr-defined]
    return exc


class _LineWriter:
    """tqdm's output to a log file: each redraw as its own line (tqdm starts a redraw with a carriage return, so a
    log file held the whole run's progress on one line that `tail` could not follow)."""

    def __init__(self, stream: Any) -> None:
        self.stream = stream
        self._last = ""

    def write(self, text: str) -> None:
        text = text.replace("\r", "").strip("\n")
        if text and text != self._last:  # close() redraws the last state: once in the file is enough
            self.stream.write(text + "\n")
            self._last = text

    def flush(self) -> None:
        self.stream.flush()


def progress_bar(total: int, initial: int, title: str, tty: bool, disable: bool = False) -> tqdm:
    """The training bar on stderr: redrawn in place on a terminal; in a log file a line per 30 s (maxinterval too:
    tqdm's monitor thread otherwise forces a redraw after its default 10 s, a line every 10 to 20 s)."""
    every = 0.1 if tty else 30.0
    return tqdm(total=total, initial=initial, disable=disable, desc=title, dynamic_ncols=True, smoothing=0.05,
                mininterval=every, maxinterval=max(every, 10.0), file=sys.stderr if tty else _LineWriter(sys.stderr))


class NonFiniteError(FloatingPointError):
    """A loss, a parameter, a running statistic, an optimizer state or a sampled transition became NaN or
    infinite."""


class RunFinished(Exception):
    """--resume of a run that reached its max_iteration and evaluated its last networks: nothing to do. Raised before
    anything in the folder changes (its logs, event files, config.json); `result` is what train() would return."""

    def __init__(self, message: str, result: dict[str, Any]):
        super().__init__(message)
        self.result = result


class OffSerialTrainer:
    def __init__(self, alg: Any, sampler: Any, buffer: Any, evaluator: Any, **kwargs: Any):
        self.alg, self.sampler, self.buffer, self.evaluator = alg, sampler, buffer, evaluator
        self.networks = alg.networks
        self.max_iteration = kwargs["max_iteration"]
        self.warm_size = kwargs["buffer_warm_size"]
        self.batch_size = kwargs["replay_batch_size"]
        self.sample_interval = kwargs["sample_interval"]
        self.log_interval = kwargs["log_save_interval"]
        self.eval_interval = kwargs["eval_interval"]
        self.save_interval = kwargs["apprfunc_save_interval"]
        self.checkpoint_interval = kwargs["checkpoint_interval"] or self.save_interval
        self.save_buffer = kwargs.get("save_buffer_in_checkpoint", True)
        self.save_folder = kwargs["save_folder"]
        self.show_progress = kwargs.get("progress_bar", True)
        self.title = f"{kwargs['algorithm']} on {kwargs['env_id']}"
        self.device = get_device(kwargs.get("enable_cuda", False))
        self.seed = int(kwargs.get("seed", 0))
        self.iteration = 0
        self.best_tar = -math.inf  # the return of the best evaluation (by best_network_criterion)
        self.best_failures: float | None = None  # its failed episodes, under "fewest_failures"
        self.fewest_failures = kwargs.get("best_network_criterion", "return") == "fewest_failures"
        self._evaluator_name, self._uncounted_warned = kwargs.get("evaluator_name", "evaluator"), False
        self.last_tar: float | None = None
        self.elapsed_before = 0.0  # training seconds of earlier sessions of a resumed run
        self._window: dict[str, list[float]] = defaultdict(list)
        self._good_state: dict[str, Any] | None = None
        self._checkpoint_iteration = -1  # iteration of the checkpoint on disk
        self._evaluator_takes_stop = takes_stop(evaluator)
        if kwargs.get("ini_network_dir") and not kwargs.get("resume_from"):  # a resume takes the checkpoint's
            self.networks.load_state_dict(torch.load(kwargs["ini_network_dir"], map_location=self.device))
        if kwargs.get("resume_from"):
            self._resume(kwargs["resume_from"])
        self.log = RunLog(self.save_folder, self.iteration, resumed=bool(kwargs.get("resume_from")))
        if kwargs.get("resume_from"):  # the log dropped the evaluations after the checkpoint: their best files go too
            self._prune_best_files(discard_after=self.iteration)

    # errors of load_state that say what happened themselves (the Ray trainers: an actor lost while it loaded its
    # state is no checkpoint that does not fit); the others are reported as a checkpoint that does not fit
    RESUME_ERRORS_AS_RAISED: tuple[type[BaseException], ...] = ()

    def _resume(self, folder: str) -> None:
        """Load the checkpoint of `folder`; a checkpoint that does not fit this config, or a max_iteration below its
        iteration, stops with a ConfigError before anything in the folder is touched (the logs are opened later)."""
        state = load_checkpoint(folder)
        self._refuse_to_redo_a_finished_run(folder, state)
        try:
            self.load_state(state)
        except self.RESUME_ERRORS_AS_RAISED:
            raise
        except (RuntimeError, KeyError, ValueError) as exc:  # shapes, networks or envs that are not the run's
            cause = getattr(exc, "cause", None)  # a Ray actor's error: its own, not Ray's traceback preamble
            exc = cause if isinstance(cause, Exception) else exc
            detail = " ".join(str(exc).split())[:300]
            raise ConfigError(f"--resume {folder!r}: its checkpoint does not load into what this config builds: "
                              f"{type(exc).__name__}: {detail}") from None
        if self.max_iteration < self.iteration:  # config.json must not record a budget the run is past
            raise ConfigError(f"max_iteration={self.max_iteration} is below the iteration of the checkpoint "
                              f"({self.iteration}); allowed: {self.iteration} or more")
        self._checkpoint_iteration = self.iteration

    def _refuse_to_redo_a_finished_run(self, folder: str, state: dict[str, Any]) -> None:
        """RunFinished where the checkpoint is at max_iteration and its evaluation is logged. Resumed, such a run
        used to rewrite config.json (with any overrides), the event files and the checkpoint, and to record a
        session, all to train no iteration. A run stopped during that last evaluation still resumes: it re-runs it."""
        it = int(state["iteration"])
        if it != self.max_iteration or not any(r["iteration"] == it for r in
                                                CsvTable(os.path.join(folder, "evaluation.csv")).rows):
            return
        result = {"iteration": it, "best_TAR": state["best_tar"], "best_failed_episodes": state.get("best_failures"),
                  "last_TAR": state["last_tar"], "save_folder": self.save_folder}
        raise RunFinished(f"{self.title}: the run in {self.save_folder} is at iteration {it} already (max_iteration "
                          f"{self.max_iteration}) and finished; nothing was changed. Pass a larger --max_iteration "
                          "to continue it", result)

    # ---------------------------------------------------------------- main loop
    def train(self) -> dict[str, Any]:
        start = self._start = time.perf_counter()
        print(f"{self.title}: results in {self.save_folder}", flush=True)  # --resume and example_run take it
        if self._checkpoint_iteration >= 0:
            print(f"{self.title}: resumed at iteration {self.iteration} from {checkpoint_path(self.save_folder)}",
                  flush=True)
        sparse = self._intervals_past_the_budget()
        if sparse:  # a script's budget cut on the command line: a learning curve of two points, without a word
            print(f"{self.title}: no {' and no '.join(sparse)} between iteration {self.iteration} and the end, "
                  f"max_iteration {self.max_iteration}; lower the interval for more", flush=True)
        if self.iteration == 0 and self.log_interval > self.max_iteration:  # nor at the end: no file at all
            print(f"{self.title}: no training-log row (log_save_interval {self.log_interval} > max_iteration "
                  f"{self.max_iteration}): train_log.csv and the TensorBoard losses stay empty; lower "
                  "log_save_interval for some", flush=True)
        if self.iteration >= self.max_iteration:
            print(f"{self.title}: the run is at iteration {self.iteration} already (max_iteration "
                  f"{self.max_iteration}); only its last evaluation, which a stop cut short, is left to run",
                  file=sys.stderr)
        bar = None
        stop = self._stop = StopRequest()
        try:
            with stop:
                if len(self.buffer) < self.warm_size:  # silent for up to minutes otherwise (the bar comes after)
                    print(f"{self.title}: warm-up, {self.warm_size - len(self.buffer)} random-action transitions",
                          flush=True)
                self._warm_up(stop)
                # iteration 0, or an iteration whose evaluation a stop request cut short before its checkpoint
                if self.iteration % self.eval_interval == 0 and not stop.requested \
                        and not self._evaluated_at(self.iteration):
                    print(f"{self.title}: evaluating the networks of iteration {self.iteration}", flush=True)
                    self._evaluate(start)
                self._remember_good_state()
                # made after the warm-up and the first evaluation: its rate and ETA are those of the iterations
                tty = sys.stderr.isatty()
                nothing_to_do = stop.requested or self.iteration >= self.max_iteration  # no bar drawn twice
                if not nothing_to_do and self._compiled_parts():  # the bar's first minutes read as hours otherwise
                    print(f"{self.title}: the first updates compile {' and '.join(self._compiled_parts())} "
                          "(torch.compile: a minute or more on a CPU, less where this machine compiled them "
                          "before); the rate and ETA of the bar settle after", flush=True)
                bar = progress_bar(self.max_iteration, self.iteration, self.title, tty,
                                   disable=not self.show_progress or nothing_to_do)
                shown = None
                while self.iteration < self.max_iteration and not stop.requested:
                    try:
                        self._step(start)
                    except (RuntimeError, ValueError) as exc:  # e.g. torch.normal refusing a NaN std
                        self._raise_if_diverged(exc)
                        raise
                    if self.last_tar is not None and self._bar_postfix() != shown:  # a new evaluation
                        shown = self._bar_postfix()  # refresh=False: mininterval paces the redraws
                        bar.set_postfix(shown, refresh=False)
                    bar.update(1)
                if stop.requested:  # between two iterations: the state an uninterrupted run passes through
                    self._stop_with_checkpoint(stop, start)
                if self.iteration % self.eval_interval and not self._evaluated_at(self.iteration):
                    self._evaluate(start)  # off the schedule: the run's last networks (once: not on a re-run)
                self._finish_evaluations()
                if stop.requested and not self._evaluated_at(self.iteration):
                    # the last evaluation was cut short: a stop, not a finished run (exit status, resume line)
                    self._stop_with_checkpoint(stop, start)
                if self.last_tar is not None:  # None: a Ray run whose every evaluation a stop cut short
                    bar.set_postfix(self._bar_postfix(), refresh=False)  # the final bar: close() draws it
                self._save_apprfunc()
                self._save_checkpoint(start)
        except KeyboardInterrupt:
            if not stop.requested or stop.presses > 1:
                tqdm.write(f"stopped at once at iteration {self.iteration}; the checkpoint on disk is from iteration "
                           f"{self._checkpoint_iteration}" if self._checkpoint_iteration >= 0 else
                           f"stopped at once at iteration {self.iteration}; no checkpoint was written")
            raise
        finally:
            if bar is not None:
                bar.close()
            try:
                self.log.close()
                plot_learning_curve(self.log.evaluation.path, os.path.join(self.save_folder, "learning_curve.png"),
                                    self.title)
            except OSError as exc:  # a full disk: say so, without hiding the error that ended training
                warnings.warn(f"could not write the logs or learning_curve.png in {self.save_folder}: {exc}",
                              RuntimeWarning, stacklevel=2)
            finally:
                try:
                    self._close()
                finally:  # the folder is free for a resume once the run has ended (train.build took the lock)
                    lock = getattr(self, "run_folder_lock", None)
                    if lock is not None:
                        lock.release()
        failed = "" if self.best_failures is None else f" (of the fewest failed episodes: {self.best_failures:g})"
        print(f"{self.title}: finished at iteration {self.iteration}, best evaluation return {self.best_tar:.4g}"
              f"{failed}; results in {self.save_folder}", flush=True)
        return {"iteration": self.iteration, "best_TAR": self.best_tar, "best_failed_episodes": self.best_failures,
                "last_TAR": self.last_tar, "save_folder": self.save_folder}

    def _stop_with_checkpoint(self, stop: StopRequest, start: float) -> None:
        self._save_apprfunc()  # the networks of the stop too: example_run's "last" finds them
        path = self._save_checkpoint(start)
        tqdm.write(f"stopped by {stop.name} at iteration {self.iteration}; checkpoint saved to {path}; "
                   f"continue with --resume {self.save_folder}")
        raise training_stopped(stop.signum)

    def _finish_evaluations(self) -> None:
        """Hook: wait for evaluations still running elsewhere (the Ray trainers' evaluator actor)."""

    def _intervals_past_the_budget(self) -> list[str]:
        """'evaluations (eval_interval 5000)' etc. for the evaluations and saved networks that no iteration of a new
        run reaches before its end (it still evaluates and saves there)."""
        if self.iteration > 0:  # a resumed run: its curve has its points already (said on nearly every resume)
            return []
        return [f"{what} ({name} {every})" for name, every, what in (
            ("eval_interval", self.eval_interval, "evaluations"),
            ("apprfunc_save_interval", self.save_interval, "saved networks"))
            if (self.iteration // every + 1) * every >= self.max_iteration]  # the next one is the end, or past it

    def _compiled_parts(self) -> list[str]:
        """What this run's networks compile on first use, as each says (`compiled_parts(rows)`: a flag that is
        on, a batch large enough, a compiler that works here), named once each for the message."""
        parts: list[str] = []
        for module in self.networks.modules():
            says = getattr(module, "compiled_parts", None)
            parts += [p for p in (says(self.batch_size) if callable(says) else []) if p not in parts]
        return parts

    def _close(self) -> None:
        self.sampler.close()
        close_evaluator(self.evaluator)

    def _warm_up(self, stop: StopRequest | None = None) -> None:
        """Random-action transitions until the buffer holds warm_size; a stop request ends it between two batches
        (a 300 000-sample warm-up outlasted the grace period of a SIGTERM), and the run's checkpoint resumes it."""
        while len(self.buffer) < self.warm_size and not (stop is not None and stop.requested):
            batch, _ = self.sampler.sample(random_action=True)
            self._store(batch)

    def _step(self, start: float) -> None:
        it = self.iteration
        if it % self.sample_interval == 0:
            batch, sample_info = self.sampler.sample(self.networks, device=self.device)
            self._store(batch)
            self._window["sampler_time_ms"].append(sample_info["sampler_time_ms"])
        data = self.buffer.sample_batch(self.batch_size, self.device)
        t0 = time.perf_counter()
        info = self.alg.local_update(data, it)
        self._window["alg_time_ms"].append(1000 * (time.perf_counter() - t0))
        self._finish_iteration(info, start)

    def _store(self, batch: dict[str, Any]) -> None:
        """The sampled transitions into the buffer. A non-finite one (the env returned NaN or inf) stops the run
        with the last checkpoint kept: its buffer holds no such transition, while the current sampler state (its
        envs' last observations) may carry the value on."""
        try:
            self.buffer.add_batch(batch)
        except NonFiniteTransitionError as exc:
            raise self._non_finite_transition(exc, "at") from None

    def _non_finite_transition(self, exc: NonFiniteTransitionError, when: str) -> NonFiniteError:
        """The stop for a transition the buffer refused (here, or in the Ray trainers' buffer actors): the last
        checkpoint is kept as it is, with the best files of the evaluations a resume keeps."""
        path = checkpoint_path(self.save_folder)
        if self._checkpoint_iteration >= 0:
            self._prune_best_files(discard_after=self._checkpoint_iteration)  # a resume drops later evaluations
            where = f"last checkpoint kept at {path} (iteration {self._checkpoint_iteration})"
        else:
            where = f"no checkpoint was written yet ({path})"
        return NonFiniteError(f"the env returned a non-finite transition {when} iteration {self.iteration}: {exc}; "
                              f"{where}; a resume meets it again unless the env changes")

    def _finish_iteration(self, info: dict[str, float], start: float) -> None:
        """After the update of iteration self.iteration: NaN guard, log window, counters, periodic work."""
        self._check_finite(info, self.iteration)
        for k, v in info.items():
            self._window[k].append(v)
        self.iteration += 1
        n = self.iteration
        if n % self.log_interval == 0:
            self._log(start)
            self._remember_good_state()
        if n % self.eval_interval == 0:
            self._evaluate(start)
        if n % self.save_interval == 0:
            self._save_apprfunc()
        if n % self.checkpoint_interval == 0:
            self._save_checkpoint(start)

    # ---------------------------------------------------------------- logs, evaluation, saving
    def _log(self, start: float) -> None:
        values = {k: sum(v) / len(v) for k, v in self._window.items() if v}
        returns = self.sampler.pop_finished_returns()
        if returns:
            values["train_return"] = sum(returns) / len(returns)
        values["buffer_size"] = len(self.buffer)
        values.update(self._speed_values(values))
        self.log.log_train(self.iteration, values)
        self._window.clear()

    def _speed_values(self, values: dict[str, float]) -> dict[str, float]:
        """iterations_per_s of the window: one update plus a share of a sampling, back to back."""
        if not values.get("alg_time_ms"):
            return {}
        return {"iterations_per_s": 1000.0 / (values["alg_time_ms"] + values.get("sampler_time_ms", 0.0)
                                              / self.sample_interval)}

    def _evaluate(self, start: float) -> None:
        extra = {"stop": self._stop_requested} if self._evaluator_takes_stop else {}
        try:  # on an RNG of its own, seeded by (seed, iteration)
            result = run_seeded_evaluation(self.evaluator, self.networks, self.iteration, self.seed, self.device,
                                           **extra)
        except EvaluationStopped as exc:  # the checkpoint follows; a resume evaluates this iteration first
            tqdm.write(f"{exc}; it is run again when the run resumes")
            return
        self._record_evaluation(result, self._elapsed(start), self.sampler.total_steps, self.networks.state_dict)

    def _stop_requested(self) -> bool:
        """A stop request (Ctrl-C, SIGTERM) has arrived in train() (False outside it)."""
        stop = getattr(self, "_stop", None)
        return stop is not None and stop.requested

    def _evaluated_at(self, iteration: int) -> bool:
        """An evaluation row at `iteration` is in the log already (a finished run started again)."""
        return any(r["iteration"] == iteration for r in self.log.evaluation.rows)

    def _record_evaluation(self, result: dict[str, float], elapsed_s: float, samples: int,
                           weights: Callable[[], dict[str, Any]]) -> None:
        """Log an evaluation of the networks of iteration result["iteration"]; `weights` gives their state dict,
        saved as the best networks when the return is the best so far."""
        iteration = int(result["iteration"])
        if not math.isfinite(result["TAR"]):  # training's own NaN guard does not see the evaluation episodes
            warnings.warn(f"evaluation at iteration {iteration}: the average return is {result['TAR']} (a non-finite "
                          f"reward or a diverged policy in the evaluation episodes)", RuntimeWarning, stacklevel=2)
        if self.fewest_failures and "failed_episodes" not in result and not self._uncounted_warned:
            self._uncounted_warned = True  # a plugin evaluator's result: ranked by return, said once
            warnings.warn(f"best_network_criterion='fewest_failures', but the evaluation at iteration {iteration} "
                          f"counts no failed_episodes (evaluator_name={self._evaluator_name!r}): the best networks "
                          f"are those of the highest return among such evaluations", RuntimeWarning, stacklevel=2)
        self.last_tar = result["TAR"]
        self.log.log_evaluation(iteration, result, elapsed_s, samples)
        if self._is_better(result, self.best_tar, self.best_failures):
            self.best_tar, self.best_failures = result["TAR"], self._failures_of(result)
            best = os.path.join(self.save_folder, "apprfunc", f"apprfunc_{iteration}_opt.pkl")
            torch_save_atomic(cpu_state_dict(weights()), best)  # first: a failed write keeps the previous best
            self._prune_best_files()

    def _bar_postfix(self) -> dict[str, str]:
        """The progress bar's last and best evaluation returns, and the best one's failed episodes where they rank."""
        failed = "" if self.best_failures is None else f" ({self.best_failures:g} failed)"
        return {"TAR": f"{self.last_tar:.1f}", "best": f"{self.best_tar:.1f}{failed}"}

    def _is_better(self, result: dict[str, Any], best_tar: float, best_failures: float | None) -> bool:
        """Whether an evaluation beats the best (best_tar, best_failures): by return, or under "fewest_failures" by
        fewer failed episodes first (a NaN return is never better: NaN compares False)."""
        failed = self._failures_of(result)
        if failed is not None and best_failures is not None and failed != best_failures:
            return failed < best_failures and not math.isnan(result["TAR"])
        return result["TAR"] > best_tar

    def _failures_of(self, result: dict[str, Any]) -> float | None:
        failed = result.get("failed_episodes") if self.fewest_failures else None
        return None if failed is None or math.isnan(failed) else float(failed)

    def _best_of(self, rows: list[dict[str, Any]]) -> tuple[float, float | None]:
        """(best_tar, best_failures) of logged evaluation rows, as _record_evaluation ranks them one by one."""
        best: tuple[float, float | None] = (-math.inf, None)
        for row in rows:
            if self._is_better(row, *best):
                best = (row["TAR"], self._failures_of(row))
        return best

    def _prune_best_files(self, discard_after: int | None = None) -> None:
        """Keep the best-network files a resume can need: the last one up to the checkpoint on disk (the best of the
        evaluations a resume keeps) and every later one (a NaN stop saves a good state between the checkpoint and
        now, and keeps the evaluations up to it). Bests only rise, so the newest file is the run's best.
        discard_after: delete the files of later iterations (their evaluations were dropped)."""
        files = {}
        for path in glob.glob(os.path.join(self.save_folder, "apprfunc", "apprfunc_*_opt.pkl")):
            stem = os.path.basename(path)[len("apprfunc_"):-len("_opt.pkl")]
            if stem.isdigit():
                files[int(stem)] = path
        # the dropped evaluations' files go only where a kept one remains (a folder written before files were kept
        # across checkpoints may hold one newer file only: it stays, the run's only best networks)
        if discard_after is not None and any(i <= discard_after for i in files):
            for it in [i for i in files if i > discard_after]:
                os.remove(files.pop(it))
        committed = [i for i in files if i <= self._checkpoint_iteration]
        for it in committed:
            if it != max(committed):
                os.remove(files[it])

    def _save_apprfunc(self) -> None:
        torch_save_atomic(cpu_state_dict(self.networks.state_dict()),
                          os.path.join(self.save_folder, "apprfunc", f"apprfunc_{self.iteration}.pkl"))

    def _elapsed(self, start: float) -> float:
        return self.elapsed_before + time.perf_counter() - start

    def state(self, start: float) -> dict[str, Any]:
        return {"iteration": self.iteration, "best_tar": self.best_tar, "best_failures": self.best_failures,
                "last_tar": self.last_tar, "elapsed_s": self._elapsed(start), "alg": self.alg.checkpoint_state(),
                "buffer": self.buffer.state_dict() if self.save_buffer else None,
                "sampler": self.sampler.state_dict(), "rng": rng_states(),
                "log_window": {k: list(v) for k, v in self._window.items()}}  # the averages of the next log row

    def load_state(self, state: dict[str, Any]) -> None:
        self.iteration, self.best_tar, self.last_tar = state["iteration"], state["best_tar"], state["last_tar"]
        # None under "return"; the criterion and the failure keys cannot change on resume (cli.RESUME_FIXED_KEYS),
        # except in runs from before 2026-12-25, whose config.json lacks them: resumed with "fewest_failures",
        # those rank by failures from the first evaluation that beats their best return
        self.best_failures = state.get("best_failures") if self.fewest_failures else None
        self.elapsed_before = state["elapsed_s"]
        self.alg.load_checkpoint_state(state["alg"])
        if state["buffer"] is not None:
            self.buffer.load_state_dict(state["buffer"])
        else:
            warnings.warn("the checkpoint holds no replay buffer (save_buffer_in_checkpoint was false): the resumed "
                          f"run refills it with {self.warm_size} random-action transitions before it updates again, "
                          "so it does not continue the interrupted run exactly", stacklevel=2)
        self.sampler.load_state_dict(state["sampler"])
        set_rng_states(state["rng"])
        self._window = defaultdict(list, {k: list(v) for k, v in state.get("log_window", {}).items()})

    def _save_checkpoint(self, start: float) -> str:
        self._check_finite_buffers()
        path = save_checkpoint(self.save_folder, self.state(start))
        self._checkpoint_iteration = self.iteration  # only once it is on disk (state() can fail: a lost actor)
        self._prune_best_files()
        return path

    # ---------------------------------------------------------------- NaN guard
    def _remember_good_state(self) -> None:
        """A copy of the algorithm state from a finite point, to save if training later diverges."""
        self._check_finite_buffers()
        self._good_state = {"iteration": self.iteration, "alg": copy.deepcopy(self.alg.checkpoint_state()),
                            "log_window": {k: list(v) for k, v in self._window.items()}}

    def _good_state_extras(self, good: dict[str, Any]) -> dict[str, Any]:
        """Hook: more entries of the last good state's checkpoint (the Ray trainers' sampler weights)."""
        return {}

    def _check_finite(self, info: dict[str, float], iteration: int) -> None:
        bad = [k for k, v in info.items() if not math.isfinite(v)]
        if not bad:
            param = self._non_finite_parameter()
            bad = [] if param is None else [param]
        if not bad:
            return
        where = self._save_last_good_state()
        raise NonFiniteError(f"non-finite {', '.join(bad)} at iteration {iteration} "
                             f"(value {info.get(bad[0], 'nan')}); {where}")

    def _non_finite_parameter(self) -> str | None:
        params = [p.detach() for p in self.networks.parameters()]
        norms = torch.stack(torch._foreach_norm(params)) if params else torch.zeros(1)
        if bool(torch.isfinite(norms).all()):
            return None
        names = [n for n, p in self.networks.named_parameters() if not torch.isfinite(p).all()]
        return f"parameter {names[0]}" if names else "parameter"

    def _check_finite_buffers(self) -> None:
        """Before a state is kept (the good state, a checkpoint): its floating buffers, running statistics such as
        DSAC-T's mean_std or the DVN's z_std, must be finite, else the kept state could not resume. Checked here,
        where a state is kept, not after every update: it doubled the per-step cost of the parameter check."""
        bad = [f"buffer {n}" for n, b in self.networks.named_buffers()
               if b.is_floating_point() and not torch.isfinite(b).all()]
        bad += self._non_finite_optimizer_states()
        if bad:
            where = self._save_last_good_state()
            raise NonFiniteError(f"non-finite {bad[0]} at iteration {self.iteration}; {where}")

    def _non_finite_optimizer_states(self) -> list[str]:
        """The optimizers whose state (Adam's moments) holds inf or NaN. A gradient above about 1.8e19 overflows
        exp_avg_sq to inf while the loss and the parameters stay finite; the parameters it touches then stop
        moving for good. The largest magnitude is checked, not a norm, which would overflow on finite values."""
        bad = []
        for name, opt in self.networks.optimizers.items():
            tensors = [v for s in opt.state.values() for v in s.values()
                       if isinstance(v, torch.Tensor) and v.is_floating_point() and v.numel()]
            if tensors and not bool(torch.isfinite(torch.stack(torch._foreach_norm(tensors, float("inf")))).all()):
                bad.append(f"optimizer state of {name!r}")
        return bad

    def _raise_if_diverged(self, exc: BaseException) -> None:
        """An error inside a step whose cause is divergence (a NaN reached a sampler or a distribution before the
        NaN guard saw it): NonFiniteError with the last good state saved, as for a non-finite loss."""
        bad = self._non_finite_parameter()
        if bad is not None:
            where = self._save_last_good_state()
            raise NonFiniteError(f"non-finite {bad} at iteration {self.iteration} ({type(exc).__name__}: "
                                 f"{str(exc)[:200]}); {where}") from exc

    def _save_last_good_state(self) -> str:
        path = checkpoint_path(self.save_folder)
        good = self._good_state
        if good is None:
            return f"no finite state was recorded; {path} left as it was"
        if self._checkpoint_iteration >= good["iteration"]:
            self._prune_best_files(discard_after=self._checkpoint_iteration)  # a resume drops the later evaluations
            return f"last good checkpoint kept at {path} (iteration {self._checkpoint_iteration})"
        # the networks of the last finite point with the current buffer and env states: resumable
        state = self.state(getattr(self, "_start", time.perf_counter()))  # this session's time counts too
        # ... and the log window of that point, not the diverged steps' values
        state["alg"], state["iteration"], state["log_window"] = good["alg"], good["iteration"], good["log_window"]
        # ... and the best and last returns of the evaluations a resume keeps (evaluation.csv is cut back to that
        # point): a later, discarded evaluation's best held back every new best file of the resumed run
        kept = [r for r in self.log.evaluation.rows if r["iteration"] <= good["iteration"]]
        state["best_tar"], state["best_failures"] = self._best_of(kept)  # a NaN return is never the best
        state["last_tar"] = kept[-1]["TAR"] if kept else None
        state.update(self._good_state_extras(good))
        save_checkpoint(self.save_folder, state)
        self._checkpoint_iteration = good["iteration"]
        self._prune_best_files(discard_after=good["iteration"])  # the best file of the evaluations kept stays
        return f"last good state (iteration {good['iteration']}) saved to {path}"
