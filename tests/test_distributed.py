"""Data-parallel training of EAM through LeRobot's accelerate integration, on CPU (gloo).

The command is the README's ("Multi-process / multi-GPU training"):
``accelerate launch --multi_gpu --num_processes 2 --num_cpu_threads_per_process 1 --main_process_port 0
$(which lerobot-train) --policy.type=eam ...``.
"""

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import torch.distributed as dist

from datasets_gen.generate import GenerationConfig, generate
from lerobot_eam.envs.configuration import PandaGraspConfig

REPO_ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(
        not (dist.is_available() and dist.is_gloo_available()),
        reason="this torch build has no torch.distributed gloo backend (needed for data-parallel training on CPU)",
    ),
]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("ddp") / "hub" / "test" / "eam_ddp"
    cfg = GenerationConfig(repo_id="test/eam_ddp", root=str(root), num_locations=2, env=PandaGraspConfig(object="rect"))
    generate(cfg, progress=False)
    return root


def test_two_processes_train_with_the_doubled_batch_and_save_a_loadable_checkpoint(dataset, tmp_path):
    out = tmp_path / "train"
    cmd = [
        str(BIN / "accelerate"), "launch", "--multi_gpu", "--num_processes", "2",
        "--num_cpu_threads_per_process", "1", "--main_process_port", "0", shutil.which("lerobot-train", path=str(BIN)),
        "--policy.type=eam", "--dataset.repo_id=test/eam_ddp", f"--dataset.root={dataset}",
        "--policy.push_to_hub=false", "--policy.device=cpu", "--steps=4", "--batch_size=2", "--num_workers=0",
        "--save_freq=4", "--log_freq=2", f"--output_dir={out}", "--wandb.enable=false",
    ]
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "MUJOCO_GL": "egl", "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env, cwd=REPO_ROOT)
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, log[-4000:]
    assert "Effective batch size: 2 x 2 = 4" in log, log[-4000:]
    # LeRobot counts samples over both processes and logs EAM's metrics averaged over them
    last = re.search(r"step:4 smpl:16 .*decode_error_mm:([0-9.]+) within_1cm:([0-9.]+)", log)
    assert last is not None, log[-4000:]
    assert float(last[1]) >= 0 and 0 <= float(last[2]) <= 1

    from lerobot.common.train_utils import load_training_num_processes

    from lerobot_eam.policies.eam.modeling_eam import EAMPolicy

    ckpt = out / "checkpoints" / "last"
    assert load_training_num_processes(ckpt) == 2  # what a --resume=true of this run relies on
    policy = EAMPolicy.from_pretrained(ckpt / "pretrained_model").eval()
    obs = {"observation.images.top_home": torch.rand(3, 3, 64, 64), "observation.state": torch.zeros(3, 5)}
    action = policy.select_action(obs)
    assert action.shape == (3, 5) and torch.isfinite(action).all()


def test_each_process_trains_on_its_own_shard_of_every_epoch(dataset):
    """LeRobot's sampler, sharded by accelerate the way Accelerator.prepare does (no split, even batches)."""
    from accelerate.data_loader import BatchSamplerShard
    from lerobot.datasets import EpisodeAwareSampler, LeRobotDataset
    from torch.utils.data import BatchSampler

    ds = LeRobotDataset("test/eam_ddp", root=dataset)
    batch_size, world = 2, 2

    def rank_batches(rank: int, epochs: int) -> list[list[list[int]]]:
        # as lerobot_train.train builds it: every rank derives the same permutation from (seed, epoch)
        sampler = EpisodeAwareSampler(
            ds.meta.episodes["dataset_from_index"], ds.meta.episodes["dataset_to_index"],
            episode_indices_to_use=ds.episodes, shuffle=True, seed=1000,
            absolute_to_relative_idx=ds.absolute_to_relative_idx,
        )
        shard = BatchSamplerShard(BatchSampler(sampler, batch_size, drop_last=False), num_processes=world,
                                  process_index=rank, split_batches=False, even_batches=True)
        return [list(shard) for _ in range(epochs)]

    per_rank = [rank_batches(r, epochs=2) for r in range(world)]
    for epoch in range(2):
        steps = list(zip(*(per_rank[r][epoch] for r in range(world)), strict=True))
        for batches in steps:
            assert all(len(b) == batch_size for b in batches)
            assert not set(batches[0]) & set(batches[1]), "two processes trained on the same frame in one step"
        seen = {i for batches in steps for b in batches for i in b}
        assert seen == set(range(ds.num_frames)), "an epoch over both processes misses frames"
        # only the even-batches padding of the last step repeats frames
        assert world * batch_size * len(steps) - ds.num_frames < world * batch_size
    assert per_rank[0][0] != per_rank[0][1], "the permutation must change between epochs"
