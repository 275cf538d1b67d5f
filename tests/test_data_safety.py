"""The generator's data safety: nothing committed or written by the user is lost, nothing broken is
extended, and every refusal ends with one line naming the problem and the flag that fixes it.

One 3-episode dataset at 32 px is generated per module; each test damages its own copy.
"""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from datasets_gen import store
from datasets_gen.__main__ import main as cli_main
from datasets_gen.generate import GENERATION_FILE, GenerationError, open_dataset

REPO = "test/safe"
FLAGS = ["--repo-id", REPO, "--object", "rect", "--image-size", "32", "--no-progress"]


def _load(root):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset(REPO, root=root)


def _actions(root) -> list[np.ndarray]:
    """Each episode's actions, in dataset order."""
    hf = _load(root).hf_dataset.with_format("numpy")
    ep, actions = np.asarray(hf["episode_index"]), np.asarray(hf["action"])
    return [actions[ep == e] for e in range(int(ep.max()) + 1)]


def _record(root) -> dict:
    return json.loads((Path(root) / GENERATION_FILE).read_text())


def _keys(root) -> list[tuple[int, int]]:
    return [(e["location"], e["grasp"]) for e in _record(root)["episodes"]]


def _data_file(root, episode: int) -> Path:
    """The data file of ``episode`` (a serial run writes one file per episode)."""
    return Path(root) / "data" / "chunk-000" / f"file-{episode:03d}.parquet"


def _files(root) -> dict[str, int]:
    return {str(p.relative_to(root)): p.stat().st_size for p in Path(root).rglob("*") if p.is_file()}


def _last_error(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err
    return err.splitlines()[-1]


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    root = tmp_path_factory.mktemp("base") / "ds"
    assert cli_main([*FLAGS, "--root", str(root), "--num-locations", "3"]) == 0
    return root


@pytest.fixture
def copy(base, tmp_path):
    dst = tmp_path / "ds"
    shutil.copytree(base, dst)
    return dst


def _cut(root, episode: int) -> str:
    """Cut an episode's data file to half its size (what an interrupted copy leaves); its relative path."""
    path = _data_file(root, episode)
    with open(path, "r+b") as f:
        f.truncate(path.stat().st_size // 2)
    return str(path.relative_to(root))


def _empty(root, episode: int) -> str:
    path = _data_file(root, episode)
    path.write_bytes(b"")
    return str(path.relative_to(root))


@pytest.mark.parametrize("damage,episode", [(_cut, 1), (_empty, 2)], ids=["cut-middle", "empty-last"])
@pytest.mark.slow
def test_repair_names_each_unreadable_episode_file_and_the_flag_that_drops_it(copy, capsys, damage, episode):
    rel = damage(copy, episode)
    before = _files(copy)
    assert cli_main(["repair", "--root", str(copy)]) == 2
    line = _last_error(capsys)
    assert line.startswith("error: ") and f"{rel} (episode {episode}: " in line and "--drop-unreadable" in line
    assert _files(copy) == before  # without the flag nothing is dropped


@pytest.mark.slow
def test_resume_refuses_a_dataset_that_does_not_load(copy, capsys):
    rel = _empty(copy, 2)
    before = _files(copy)
    assert cli_main([*FLAGS, "--root", str(copy), "--num-locations", "4", "--resume"]) == 2
    line = _last_error(capsys)
    assert f"--root {copy} does not load" in line and rel in line
    assert f"python -m datasets_gen repair --root {copy} --drop-unreadable" in line
    assert _files(copy) == before  # no episode appended to it


@pytest.mark.slow
def test_open_dataset_names_the_unreadable_file_instead_of_a_loader_traceback(copy):
    rel = _cut(copy, 0)
    with pytest.raises(GenerationError, match=rel):
        open_dataset(copy)


@pytest.mark.slow
def test_dropping_unreadable_episodes_lists_them_and_a_resume_regenerates_them(base, copy, capsys):
    rel = _cut(copy, 1)
    assert cli_main(["repair", "--root", str(copy), "--drop-unreadable"]) == 0
    out = capsys.readouterr().out
    assert f"dropped 1 unreadable episode(s) from {copy}: {rel} (episode 1: " in out and "(1, 0)" in out
    # What is left loads, and holds the other episodes as they were.
    ds = _load(copy)
    assert ds.num_episodes == 2 and np.array_equal(np.asarray(ds.hf_dataset["index"]), np.arange(ds.num_frames))
    ref = _actions(base)
    for got, want in zip(_actions(copy), [ref[0], ref[2]], strict=True):
        np.testing.assert_array_equal(got, want)
    assert _keys(copy) == [(0, 0), (2, 0)]
    stats = json.loads((copy / "meta" / "stats.json").read_text())
    assert stats["action"]["count"] == [ds.num_frames]

    # --resume with the generation flags regenerates exactly the dropped episode.
    assert cli_main([*FLAGS, "--root", str(copy), "--num-locations", "3", "--resume"]) == 0
    assert sorted(_keys(copy)) == [(0, 0), (1, 0), (2, 0)]
    np.testing.assert_array_equal(_actions(copy)[2], ref[1])
    assert _load(copy).num_episodes == 3


@pytest.mark.slow
def test_dropping_an_empty_last_file_keeps_the_episodes_before_it(base, copy):
    _empty(copy, 2)
    assert cli_main(["repair", "--root", str(copy), "--drop-unreadable"]) == 0
    ref = _actions(base)
    for got, want in zip(_actions(copy), ref[:2], strict=True):
        np.testing.assert_array_equal(got, want)
    assert not _data_file(copy, 2).exists()


@pytest.mark.slow
def test_merge_refuses_a_part_that_does_not_load(copy, tmp_path, capsys):
    rel = _cut(copy, 0)
    assert cli_main(["merge", "--roots", str(copy), "--root", str(tmp_path / "merged")]) == 2
    assert rel in _last_error(capsys)
    assert not (tmp_path / "merged").exists()


def _interrupted_write_with_user_files(root) -> None:
    """What a generator killed inside an episode write leaves, plus files the user added since."""
    store.begin_episode(root, len(_record(root)["episodes"]))
    (root / "data" / "chunk-000" / "file-003.parquet").write_bytes(b"PAR1 no footer")  # LeRobot's half-written file
    (root / "meta" / "info.json").write_text("{}")  # rewritten by the writer session
    (root / "NOTES.txt").write_text("my notes")
    (root / "plots").mkdir()
    (root / "plots" / "lift.png").write_bytes(b"png")


@pytest.mark.slow
def test_repair_rolls_back_only_what_the_generator_wrote_and_says_so(copy, capsys):
    _interrupted_write_with_user_files(copy)
    assert cli_main(["repair", "--root", str(copy)]) == 0
    out = capsys.readouterr().out
    assert "rolled back" in out and "removed data/chunk-000/file-003.parquet" in out and "left NOTES.txt, plots" in out
    assert (copy / "NOTES.txt").read_text() == "my notes" and (copy / "plots" / "lift.png").read_bytes() == b"png"
    assert not (copy / "data" / "chunk-000" / "file-003.parquet").exists()
    assert _load(copy).num_episodes == 3


@pytest.mark.slow
def test_the_rollback_at_the_next_run_keeps_user_files_and_warns(copy, caplog):
    _interrupted_write_with_user_files(copy)
    assert cli_main([*FLAGS, "--root", str(copy), "--num-locations", "3", "--resume"]) == 0
    assert "rolled back" in caplog.text and "removed data/chunk-000/file-003.parquet" in caplog.text
    assert (copy / "NOTES.txt").exists() and (copy / "plots" / "lift.png").exists()
    assert _load(copy).num_episodes == 3


def test_image_sizes_the_default_policy_cannot_train_on_are_refused_before_anything_is_written(tmp_path, capsys):
    from lerobot_eam.policies.eam.configuration_eam import EAMConfig

    multiple = 2 ** EAMConfig.__dataclass_fields__["depth"].default  # EAM halves the image `depth` times
    assert cli_main([*FLAGS, "--root", str(tmp_path / "x"), "--num-locations", "1", "--image-size", "50"]) == 2
    line = _last_error(capsys)
    assert f"--image-size 50 is not a multiple of {multiple}" in line and "--image-size 48 or 56" in line
    assert "32, 64, 96, 128" in line
    assert not (tmp_path / "x").exists()


@pytest.mark.slow
def test_resume_with_other_parameters_names_each_one_as_its_flag(base, capsys):
    before = _files(base)
    assert cli_main([*FLAGS, "--root", str(base), "--num-locations", "3", "--resume", "--object", "cube", "--seed", "1"]) == 2
    line = _last_error(capsys)
    assert "--object: rect != cube" in line and "--seed: 0 != 1" in line and "pass --object rect --seed 0" in line
    assert "'env'" not in line and len(line) < 400  # the differences, not both parameter sets
    assert _files(base) == before


@pytest.mark.slow
def test_an_empty_existing_directory_is_a_new_root(tmp_path):
    root = tmp_path / "made_by_mkdir"
    root.mkdir()
    assert cli_main([*FLAGS, "--root", str(root), "--num-locations", "1"]) == 0
    assert _load(root).num_episodes == 1


@pytest.mark.parametrize("resume", [[], ["--resume"]], ids=["new", "resume"])
def test_a_directory_of_other_files_gets_one_message_naming_the_fix(tmp_path, capsys, resume):
    root = tmp_path / "mine"
    root.mkdir()
    (root / "NOTES.txt").write_text("my notes")
    assert cli_main([*FLAGS, "--root", str(root), "--num-locations", "1", *resume]) == 2
    line = _last_error(capsys)
    assert "not written by datasets_gen (NOTES.txt" in line and "choose another --root" in line
    assert "pass --resume" not in line
    assert [p.name for p in root.iterdir()] == ["NOTES.txt"] and (root / "NOTES.txt").read_text() == "my notes"


@pytest.mark.parametrize(
    "args,flag",
    [
        (["--object-height", "0.5"], "--object-height must"),
        (["--size-jitter", "0.9"], "--size-jitter must"),
        (["--distractors", "20"], "--distractors must"),
        (["--image-size", "4"], "--image-size must"),
    ],
)
def test_generator_errors_name_the_flag_the_user_typed(tmp_path, capsys, args, flag):
    assert cli_main([*FLAGS, "--root", str(tmp_path / "x"), "--num-locations", "1", *args]) == 2
    assert _last_error(capsys).startswith(f"error: {flag}")
    assert not (tmp_path / "x").exists()
