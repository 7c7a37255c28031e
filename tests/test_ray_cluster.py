"""Joining an existing Ray cluster (`address` key): a head started with `ray start`, as on a multi-machine setup
(README, "Several machines"), here on one machine. The training runs in a fresh process because Ray reads its
authentication settings when it is imported.
"""
from __future__ import annotations

import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time

import pytest

from tests.conftest import ROOT, pendulum_kwargs

pytest.importorskip("ray")
RAY_CLI = os.path.join(os.path.dirname(sys.executable), "ray")
# The driver records what the trainer's own ray.init joined: its address argument and the cluster's CPUs (3, the
# test's head; a local cluster of the trainer's would have os.cpu_count()).
DRIVER = """
import json, sys
import ray
from gops_dsacd.train import train
joined, init = {}, ray.init
def recording_init(*args, **kwargs):
    out = init(*args, **kwargs)
    joined.update(address=kwargs.get("address"), cpus=ray.cluster_resources().get("CPU"))
    return out
ray.init = recording_init
out = train(json.loads(sys.argv[1]))
print(json.dumps({"iteration": out["iteration"], "folder": out["save_folder"], **joined}))
"""


def _free_ports(n: int) -> list[int]:
    socks = [socket.socket() for _ in range(n)]
    for s in socks:
        s.bind(("127.0.0.1", 0))
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


def _wait_for_port(port: int, head: subprocess.Popen, timeout_s: float = 120.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if head.poll() is not None:
            raise RuntimeError(f"ray start exited with {head.returncode}")
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.5)
    raise TimeoutError(f"the Ray head did not open port {port} within {timeout_s} s")


@pytest.mark.slow  # 30 to 60 s of process start-ups (the head, a fresh driver, its actors); `make test-slow`
@pytest.mark.skipif(not os.path.exists(RAY_CLI), reason="the ray command-line tool is not installed")
def test_trainer_joins_a_running_cluster_by_address(tmp_path):
    """Token authentication on, as the README asks for a cluster that other machines reach: the head and the
    driver read the same token file. The head runs with --block in its own process group, so that the cleanup
    stops this head only (`ray stop` would kill every Ray process on the machine)."""
    port, client_port, agent_port = _free_ports(3)
    token = tmp_path / "ray_token"
    token.write_text(secrets.token_hex(32))
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    env.update(RAY_AUTH_MODE="token", RAY_AUTH_TOKEN_PATH=str(token), PYTHONPATH=ROOT)
    temp_dir = tempfile.mkdtemp(prefix="ray", dir="/tmp")  # short: Ray's socket paths must fit 107 characters
    cmd = [RAY_CLI, "start", "--head", "--block", f"--port={port}", f"--ray-client-server-port={client_port}",
           f"--dashboard-agent-listen-port={agent_port}", "--num-cpus=3", "--include-dashboard=false",
           "--disable-usage-stats", f"--temp-dir={temp_dir}"]
    log = open(tmp_path / "head.log", "w")
    head = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env, start_new_session=True)
    try:
        _wait_for_port(port, head)
        address = f"127.0.0.1:{port}"
        kw = pendulum_kwargs("SAC", str(tmp_path / "run"), trainer="off_async_trainer", num_samplers=1,
                             sampler_num_cpus=0.5, address=address, max_iteration=30, progress_bar=False)
        run = subprocess.run([sys.executable, "-c", DRIVER, json.dumps(kw)], capture_output=True, text=True,
                             timeout=400, env=env, cwd=ROOT)
        assert run.returncode == 0, run.stderr[-3000:]
        got = json.loads(run.stdout.strip().splitlines()[-1])
        assert got["address"] == address and got["cpus"] == 3.0, got
        assert got["iteration"] == 30 and os.path.isfile(os.path.join(got["folder"], "evaluation.csv"))
    finally:
        try:
            os.killpg(head.pid, signal.SIGTERM)
            head.wait(timeout=60)
        except (ProcessLookupError, subprocess.TimeoutExpired):
            try:
                os.killpg(head.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        log.close()
        shutil.rmtree(temp_dir, ignore_errors=True)
