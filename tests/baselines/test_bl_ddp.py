"""Data-parallel training: two CPU processes on gloo through torchrun keep identical replicas."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import torch
from bl_fixtures import micro_cache, micro_model

from longcomp_bench.baselines.mtr.data import AgentCentricDataset
from longcomp_bench.baselines.mtr.model import fit_intention_points
from longcomp_bench.baselines.mtr.train import TrainConfig, train_model

WORKER = textwrap.dedent(
    """
    import sys
    import torch
    sys.path.insert(0, {tests!r})
    from bl_fixtures import micro_model
    from longcomp_bench.baselines.mtr.train import TrainConfig, train_model

    cache, out = sys.argv[1], sys.argv[2]
    config = TrainConfig(epochs=1, batch_size=16, lr=1e-3, max_steps=2, device="cpu")
    result = train_model(micro_model("mtr_both"), config, cache, None, out, progress=False)
    rank = torch.distributed.get_rank()
    torch.save({{"state": result.model.state_dict(), "losses": result.losses}}, f"{{out}}/rank{{rank}}.pt")
    torch.distributed.destroy_process_group()
    """
)


@pytest.mark.skipif(not torch.distributed.is_available(), reason="torch built without distributed support")
def test_two_gloo_processes_keep_identical_weights(tmp_path):
    cache = micro_cache(tmp_path / "cache", n_scenarios=8)
    # Intention points are fitted once here, so the workers need not load scikit-learn.
    endpoints, types = AgentCentricDataset(cache).endpoints()
    (tmp_path / "ddp").mkdir()
    np.save(tmp_path / "ddp" / "intention_points.npy", fit_intention_points(endpoints, types, 8))
    script = tmp_path / "worker.py"
    script.write_text(WORKER.format(tests=os.path.dirname(__file__)))
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=os.pathsep.join(sys.path))
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "torch.distributed.run",
            "--standalone",
            "--nproc_per_node",
            "2",
            str(script),
            str(cache),
            str(tmp_path / "ddp"),
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    rank0 = torch.load(tmp_path / "ddp" / "rank0.pt", weights_only=False)
    rank1 = torch.load(tmp_path / "ddp" / "rank1.pt", weights_only=False)
    assert len(rank0["losses"]) == len(rank1["losses"]) == 2
    assert rank0["losses"] != rank1["losses"]  # each rank saw its own half of the batch
    for name, value in rank0["state"].items():
        torch.testing.assert_close(value, rank1["state"][name], rtol=0, atol=0, msg=name)
    # The two half-batch losses of the first step average to the single-process loss of the whole batch.
    torch.set_num_threads(1)
    single = train_model(
        micro_model("mtr_both"),
        TrainConfig(epochs=1, batch_size=16, max_steps=1, device="cpu"),
        cache,
        None,
        tmp_path / "single",
        progress=False,
    )
    assert single.losses[0] == pytest.approx((rank0["losses"][0] + rank1["losses"][0]) / 2, rel=1e-5)
