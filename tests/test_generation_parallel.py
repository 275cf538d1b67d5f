"""Scale-out: ``--workers N`` and ``--shard i/N`` + ``merge`` give the serial run's dataset, episode for episode."""

import json
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from datasets_gen.__main__ import main as cli_main
from datasets_gen.generate import GENERATION_FILE, GenerationConfig, Shard, generate
from lerobot_eam.envs.configuration import PandaGraspConfig

REPO = "test/eam_par"
ENV = PandaGraspConfig(object="rect", rotation="random", distractors=1)
FLAGS = ["--repo-id", REPO, "--grasps-per-location", "2", "--seed", "3", "--object", "rect", "--rotation", "random",
         "--distractors", "1", "--no-progress"]


def _cfg(root, n=3) -> GenerationConfig:
    return GenerationConfig(repo_id=REPO, root=str(root), num_locations=n, grasps_per_location=2, seed=3, env=ENV)


def _frames(root) -> pa.Table:
    """Every frame of the dataset (all columns, image bytes included), in global frame order."""
    files = sorted((Path(root) / "data").glob("*/*.parquet"))
    return pa.concat_tables([pq.read_table(f) for f in files]).sort_by("index")


def _record(root) -> dict:
    return json.loads((Path(root) / GENERATION_FILE).read_text())


def assert_same_dataset(a, b):
    ta, tb = _frames(a), _frames(b)
    assert ta.column_names == tb.column_names
    for name in ta.column_names:  # actions, states, labels, PNG bytes, episode / frame / global indices
        assert ta.column(name).to_pylist() == tb.column(name).to_pylist(), name
    ra, rb = _record(a), _record(b)
    assert ra["episodes"] == rb["episodes"] and ra["failed_attempts"] == rb["failed_attempts"]
    assert ra["identity"] == rb["identity"] and ra["num_episodes"] == rb["num_episodes"]


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    root = tmp_path_factory.mktemp("serial") / "ds"
    generate(_cfg(root), progress=False)
    return root


@pytest.mark.slow
def test_two_workers_give_the_serial_dataset(serial, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = tmp_path / "par"
    record = generate(_cfg(root), workers=2, progress=False)
    assert len(record["episodes"]) == 6
    assert_same_dataset(serial, root)
    ds = LeRobotDataset(REPO, root=root)
    assert ds.num_episodes == 6 and len(ds) == len(_frames(serial))
    card = (root / "README.md").read_text()
    assert "- episodes: 6 (6 recorded" in card and '"num_locations": 3' in card
    assert [p.name for p in tmp_path.iterdir()] == ["par"], "parts or lock left behind"


@pytest.mark.slow
def test_a_partial_dataset_and_the_rest_merge_into_the_serial_dataset(serial, tmp_path):
    """What ``--workers N --resume`` does after its workers: merge the existing root with the new parts, in place."""
    from datasets_gen.generate import LockedRoot, generate_slice
    from datasets_gen.merge import merge

    root, rest = tmp_path / "grow", tmp_path / "grow.parts" / "episodes-000002-000006"
    generate(_cfg(root, n=1), progress=False)  # episodes 0-1
    with LockedRoot(rest):
        generate_slice(_cfg(rest), 2, 6, resume=False, progress=False)
    merge([rest, root], root)
    assert_same_dataset(serial, root)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["grow", "grow.parts"]  # no merge or swap folder left


@pytest.mark.slow
def test_shards_merged_in_any_order_give_the_serial_dataset(serial, tmp_path, capsys):
    parts = [tmp_path / f"shard{i}" for i in range(3)]
    for i, part in enumerate(parts):
        assert cli_main([*FLAGS, "--num-locations", "3", "--shard", f"{i}/3", "--root", str(part)]) == 0
        assert _record(part)["first_episode"] == Shard(i, 3).episode_range(6)[0]
    # a gap (shard 1 missing) is refused, naming the shard that does not follow on
    assert cli_main(["merge", "--roots", str(parts[2]), str(parts[0]), "--root", str(tmp_path / "gap")]) == 2
    assert "starts at episode 4 but the parts before it end at 2" in capsys.readouterr().err
    assert cli_main(["merge", "--roots", str(parts[2]), str(parts[0]), str(parts[1]), "--root", str(tmp_path / "all")]) == 0
    assert_same_dataset(serial, tmp_path / "all")


@pytest.mark.slow
def test_merge_refuses_parts_of_other_runs(serial, tmp_path, capsys):
    other = tmp_path / "other"
    cfg = GenerationConfig(repo_id=REPO, root=str(other), num_locations=1, grasps_per_location=2, seed=4, env=ENV)
    generate(cfg, shard=Shard(1, 2), progress=False)  # episode 1 of seed 4
    code = cli_main(["merge", "--roots", str(serial), str(other), "--root", str(tmp_path / "m")])
    assert code == 2
    assert "different parameters (--seed: 3 != 4)" in capsys.readouterr().err
    assert not (tmp_path / "m").exists()


def test_bad_worker_and_shard_flags(tmp_path, capsys):
    for extra, match in (
        (["--workers", "0"], "--workers must be >= 1"),
        (["--shard", "3/3"], "0 <= i < N"),
        (["--shard", "half"], "--shard must be 'i/N'"),
        (["--shard", "0/2", "--workers", "2"], "do not combine"),
    ):
        assert cli_main([*FLAGS, "--root", str(tmp_path / "x"), *extra]) == 2
        assert match in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
