"""Scale-out on jax.distributed (redpar.distributed): two local processes on the CPU give the tuning
objective's loss and gradient, and a verification grid, as one process does; the options are checked
before JAX is imported."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from redpar import distributed
from redpar.errors import InvalidInputError

ROOT = Path(__file__).resolve().parents[1]
WORKER = ROOT / "benchmarks" / "_distributed_worker.py"
#: The worker's problem (tiny: compile time dominates): 4 scenarios x 0.05 s, 1 RK4 substep.
SIZE = {"scenarios": 4, "duration": 0.05, "substeps": 1}


def test_cluster_options_are_checked_without_jax():
    assert distributed.cluster_from(environ={}) is None
    c = distributed.cluster_from("node0:1234", "2", "1", environ={})
    assert c == distributed.Cluster("node0:1234", 2, 1) and not c.primary
    env = {"REDPAR_COORDINATOR": "[::1]:80", "REDPAR_NUM_PROCESSES": "3", "REDPAR_PROCESS_ID": "0"}
    assert distributed.cluster_from(environ=env) == distributed.Cluster("[::1]:80", 3, 0)
    assert distributed.cluster_from(process_id=2, environ=env).process_id == 2  # an option beats the variable
    for bad, match in [(("node0:1234", None, None), "together"), (("node0", 2, 0), "HOST:PORT"),
                       (("node0:0", 2, 0), "port"), (("node0:70000", 2, 0), "port"),
                       (("no de:1", 2, 0), "host"), (("h:1", 0, 0), "num-processes"),
                       (("h:1", "two", 0), "integer"), (("h:1", 2, 2), r"\[0, 1\]"),
                       (("h:1", 2, -1), "process-id")]:
        with pytest.raises(InvalidInputError, match=match):
            distributed.cluster_from(*bad, environ={})
    # the module and the command's checks import no JAX (the command line answers at once)
    code = ("import sys, redpar.distributed as d; d.cluster_from('h:1', 2, 1, environ={}); "
            "assert 'jax' not in sys.modules, 'jax imported'")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)


@pytest.mark.parametrize("command", ["tune", "verify"])
def test_commands_refuse_bad_cluster_options_before_work(command, tmp_path):
    r = subprocess.run([sys.executable, "-m", "redpar", command, "--out", str(tmp_path / "o"),
                        "--coordinator", "localhost:5", "--num-processes", "2", "--process-id", "7"],
                       capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 2, r.stderr
    assert "--process-id must be an integer in [0, 1]" in r.stderr and r.stderr.count("\n") == 1
    assert not (tmp_path / "o").exists()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _reference() -> dict:
    """The same problem, objective and grid in this process (one device)."""
    import redpar  # noqa: F401
    from redpar import _xla, sim
    from redpar.params import RobotParams
    from redpar.tuning import ScenarioSpec, make_objective, make_problem, pack
    from redpar.verify.singularity import margins_grid

    cfg = sim.SimConfig(duration=SIZE["duration"], substeps=SIZE["substeps"], friction="smooth",
                        quantizer="uniform", compile=_xla.compile_options())
    pb = make_problem(ScenarioSpec(n_train=SIZE["scenarios"], n_heldout=1, seed=3), space="full",
                      train_config=cfg)
    _, vg = make_objective(pb)
    loss, grad, _ = vg(np.asarray(pack(pb.space, pb.reference, pb.reference_cutoff_hz)))
    grid = margins_grid(RobotParams.paper(), np.linspace(0.05, 0.36, 24), np.linspace(0.04, 0.32, 24))
    return {"loss": loss, "grad": np.asarray(grad), "sigma_min_j": np.asarray(grid.sigma_min_j),
            "reachable": np.asarray(grid.reachable)}


def test_two_processes_give_the_loss_gradient_and_grid_of_one(tmp_path):
    out = tmp_path / "two.json"
    port = _free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("REDPAR_")}
    procs = [subprocess.Popen([sys.executable, str(WORKER), str(out), "--coordinator", f"127.0.0.1:{port}",
                               "--num-processes", "2", "--process-id", str(i), "--timeout", "300",
                               *(a for k, v in SIZE.items() for a in (f"--{k}", str(v)))],
                              cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
             for i in (1, 0)]
    try:
        logs = [p.communicate(timeout=900)[0] for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    assert all(p.returncode == 0 for p in procs), "\n".join(logs)[-4000:]
    two = json.loads(out.read_text())
    assert two["processes"] == 2 and two["devices"] == 2 and two["local_devices"] == 1
    assert two["grid_devices"] == 2  # each chunk of the grid was sharded over both processes
    ref = _reference()
    # the batch mean is summed across the processes (an all-reduce) instead of within one device: the same
    # float64 terms in another order, ~1e-16 relative; 1e-12 is the bound
    np.testing.assert_allclose(two["loss"], ref["loss"], rtol=1e-12, atol=0)
    np.testing.assert_allclose(np.asarray(two["grad"]), ref["grad"], rtol=0,
                               atol=1e-12 * float(np.linalg.norm(ref["grad"])))
    assert float(np.linalg.norm(ref["grad"])) > 1.0 and ref["loss"] > 0  # a real objective
    np.testing.assert_array_equal(np.asarray(two["grid_reachable"]), ref["reachable"])
    reach = ref["reachable"]
    np.testing.assert_allclose(np.asarray(two["grid_sigma_min_j"])[reach], ref["sigma_min_j"][reach],
                               rtol=1e-12, atol=0)
