"""benchmarks/bench_update.py runs end to end with --quick and writes the expected table rows."""
from __future__ import annotations

import importlib.util
import os

import pytest

from tests.conftest import ROOT


def load_bench():
    spec = importlib.util.spec_from_file_location("bench_update", os.path.join(ROOT, "benchmarks", "bench_update.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def rows(text: str) -> list[list[str]]:
    """The data rows of every markdown table (header and separator rows dropped)."""
    cells = [[c.strip() for c in line.strip().strip("|").split("|")] for line in text.splitlines()
             if line.startswith("|") and not line.startswith("|---")]
    return [r for r in cells if r[0] not in ("algorithm", "vector_env_num")]


def test_quick_run_writes_expected_rows(tmp_path):
    out = tmp_path / "bench.md"
    text = load_bench().main(["--quick", "--algorithms", "SAC", "--out", str(out)])
    assert out.read_text() == text
    assert "CPU:" in text and "torch " in text and "date:" in text
    got = rows(text)
    update_rows = [r[:2] for r in got if r[0] == "SAC"]
    assert update_rows == [["SAC", "Hopper (11/3)"], ["SAC", "HalfCheetah (17/6)"], ["SAC", "Humanoid (348/17)"]]
    sampler_rows = [r[:3] for r in got if r[0] != "SAC"]
    assert sampler_rows == [["1", "10", "random"], ["1", "10", "DSAC-T policy"],
                            ["20", "200", "random"], ["20", "200", "DSAC-T policy"]]
    assert all(float(r[-1]) > 0 for r in got)  # updates/s and env steps/s


def test_unknown_algorithm_stops_with_its_name():
    with pytest.raises(SystemExit, match="NOPE"):
        load_bench().main(["--quick", "--algorithms", "NOPE"])
