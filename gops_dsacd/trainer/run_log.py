"""Logs of a run: TensorBoard scalars with GOPS's tags and CSV tables (one row per log or evaluation).

Each CSV row holds `wall_time`, the Unix time (s) at which it was logged: a resume writes the kept rows into a fresh
event file with their own times, so that TensorBoard's relative and wall-time axes keep the run's history (rows of
runs made before 2026-12-24 have none and get the time of the resume).
"""
from __future__ import annotations

import csv
import glob
import io
import os
import time
from typing import Any

from gops_dsacd.utils.common import write_text_atomic
from gops_dsacd.utils.tensorboard_tags import tb_tag


WALL_TIME = "wall_time"  # CSV column: Unix time (s) of the row
_NOT_SCALARS = ("iteration", WALL_TIME)


def _number(text: str) -> int | float:
    """A CSV cell read back as it was written: integers (iterations, sample counts) stay integers."""
    try:
        return int(text)
    except ValueError:
        return float(text)


class CsvTable:
    """Rows kept in memory and the file rewritten on every append: columns may grow, files stay small."""

    def __init__(self, path: str):
        self.path = path
        self.rows: list[dict[str, Any]] = []
        if os.path.isfile(path):
            with open(path) as f:
                self.rows = [{k: _number(v) for k, v in r.items() if v != ""} for r in csv.DictReader(f)]

    def truncate_after(self, iteration: int) -> None:
        """Drop rows written after a checkpoint (a resumed run writes them again)."""
        self.rows = [r for r in self.rows if r["iteration"] <= iteration]
        self._write()

    def append(self, row: dict[str, Any]) -> None:
        self.rows.append(row)
        self._write()

    def _write(self) -> None:
        columns: list[str] = []
        for r in self.rows:
            columns += [k for k in r if k not in columns]
        text = io.StringIO()
        writer = csv.DictWriter(text, fieldnames=columns)
        writer.writeheader()
        writer.writerows(self.rows)
        write_text_atomic(self.path, text.getvalue())


class RunLog:
    def __init__(self, save_folder: str, start_iteration: int = 0, resumed: bool | None = None):
        """resumed: the folder holds an earlier session's logs (None: start_iteration > 0). A run resumed from a
        checkpoint of iteration 0 (stopped in its warm-up or first evaluation) is resumed too."""
        from torch.utils.tensorboard import SummaryWriter

        resumed = start_iteration > 0 if resumed is None else resumed
        earlier = glob.glob(os.path.join(save_folder, "events.out.tfevents.*")) if resumed else []
        self.writer = SummaryWriter(save_folder, filename_suffix=f".from{start_iteration}" if resumed else "")
        self.train = CsvTable(os.path.join(save_folder, "train_log.csv"))
        self.evaluation = CsvTable(os.path.join(save_folder, "evaluation.csv"))
        if resumed:
            # A crashed run may have logged past its last checkpoint. The CSV tables drop those rows; TensorBoard
            # gets the kept rows again in a fresh event file and the earlier files go. (purge_step cannot do it:
            # it purges every tag by one step number, and two tags are stepped in seconds and in samples.)
            self.train.truncate_after(start_iteration)
            self.evaluation.truncate_after(start_iteration)
            for row in self.train.rows:
                self._train_scalars(row["iteration"], {k: v for k, v in row.items() if k not in _NOT_SCALARS},
                                    row.get(WALL_TIME))
            for row in self.evaluation.rows:
                self._evaluation_scalars(row["iteration"], row, row["total_time_s"], row["collected_samples"],
                                         row.get(WALL_TIME))
            self.writer.flush()
            for path in earlier:
                os.remove(path)

    def _train_scalars(self, iteration: int, values: dict[str, float], wall_time: float | None) -> None:
        for k, v in values.items():
            self.writer.add_scalar(tb_tag(k), v, iteration, walltime=wall_time)

    def _evaluation_scalars(self, iteration: int, result: dict[str, float], total_time_s: float,
                            samples: int, wall_time: float | None) -> None:
        def add(key: str, value: float, step: int) -> None:
            self.writer.add_scalar(tb_tag(key), value, step, walltime=wall_time)

        add("TAR", result["TAR"], iteration)
        add("TAR_std", result["TAR_std"], iteration)
        add("TAR_time", result["TAR"], int(total_time_s))
        add("TAR_samples", result["TAR"], samples)
        for key in ("value_bias", "value_relative_bias"):  # absent when not recorded or no step was kept
            if key in result:
                add(key, result[key], iteration)
        for key in result:  # failed_episodes and one count per eval_failure_keys entry, where recorded
            if key.endswith("_episodes"):
                add(key, result[key], iteration)

    def log_train(self, iteration: int, values: dict[str, float]) -> None:
        now = time.time()
        self._train_scalars(iteration, values, now)
        self.train.append({"iteration": iteration, **values, WALL_TIME: now})

    def log_evaluation(self, iteration: int, result: dict[str, float], total_time_s: float, samples: int) -> None:
        now = time.time()
        self._evaluation_scalars(iteration, result, total_time_s, samples, now)
        self.evaluation.append({**result, "iteration": iteration, "total_time_s": total_time_s,
                                "collected_samples": samples, WALL_TIME: now})

    def close(self) -> None:
        self.writer.flush()
        self.writer.close()
