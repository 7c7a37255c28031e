"""Joining an existing Ray cluster (`address` key): a head started with `ray start`, as on a multi-machine setup
(README, "Several machines"), here on one machine. The training runs in a fresh process because Ray reads its
authentication settings when it is imported.
"""
from __future__ import annotations

import json
import os
import secrets
import shutil
import socket
import subprocess
import sys
import tempfile

import pytest

from tests.conftest import ROOT, pendulum_kwargs

pytest.importorskip("ray")
RAY_CLI = os.path.join(os.path.dirname(sys.executable), "ray")
DRIVER = """
import json, sys
import ray
from gops_dsacd.train import train
out = train(json.loads(sys.argv[1]))
ray.init(address=sys.argv[2])  # the trainer disconnected; the cluster it joined is still up
print(json.dumps({"iteration": out["iteration"], "folder": out["save_folder"], "cpus": ray.cluster_resources()["CPU"]}))
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.skipif(not os.path.exists(RAY_CLI), reason="the ray command-line tool is not installed")
def test_trainer_joins_a_running_cluster_by_address(tmp_path):
    """Token authentication on, as the README asks for a cluster that other machines reach: the head and the
    driver read the same token file."""
    port = _free_port()
    token = tmp_path / "ray_token"
    token.write_text(secrets.token_hex(32))
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    env.update(RAY_AUTH_MODE="token", RAY_AUTH_TOKEN_PATH=str(token), PYTHONPATH=ROOT)
    temp_dir = tempfile.mkdtemp(prefix="ray", dir="/tmp")  # short: Ray's socket paths must fit 107 characters
    head = ["--head", f"--port={port}", "--num-cpus=3", "--include-dashboard=false", "--disable-usage-stats",
            f"--temp-dir={temp_dir}"]
    started = subprocess.run([RAY_CLI, "start", *head], capture_output=True, text=True, timeout=180, env=env)
    assert started.returncode == 0, started.stderr[-2000:]
    try:
        address = f"127.0.0.1:{port}"
        kw = pendulum_kwargs("SAC", str(tmp_path / "run"), trainer="off_async_trainer", num_samplers=1,
                             sampler_num_cpus=0.5, address=address, max_iteration=30, progress_bar=False)
        run = subprocess.run([sys.executable, "-c", DRIVER, json.dumps(kw), address], capture_output=True,
                             text=True, timeout=400, env=env, cwd=ROOT)
        assert run.returncode == 0, run.stderr[-3000:]
        got = json.loads(run.stdout.strip().splitlines()[-1])
        # 3 CPUs: the head of this test (a local cluster of the trainer's own would have os.cpu_count())
        assert got["iteration"] == 30 and got["cpus"] == 3.0
        assert os.path.isfile(os.path.join(got["folder"], "evaluation.csv"))
    finally:
        subprocess.run([RAY_CLI, "stop", "--force"], capture_output=True, timeout=120, env=env)
        shutil.rmtree(temp_dir, ignore_errors=True)
