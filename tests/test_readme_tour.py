"""The README as a user reads it: its tour runs as written, its links and flags exist.

The tour is the first ```` ```bash ```` block after the heading ``## Tour`` in README.md. Parsing:
lines ending in ``\\`` continue on the next line; blank lines and ``#`` comments are dropped; each
remaining line is one command, split like a shell does (:func:`shlex.split`), with leading
``NAME=value`` words as environment variables and ``~`` as the home directory.

Small-size rule (:data:`SMALL`): the flags listed for a command's program take the listed value,
replacing the README's (``--num-locations 75`` -> ``1``, ``--steps=400`` -> ``2``, ...), and the
ones the command lacks are appended. Nothing else changes. The commands run one after another,
each in a subprocess through this venv, in a fresh directory that holds ``configs/`` (a link to
the repository's, as a clone has) with ``HOME`` pointing into it, so the README's relative and
``~`` paths land in a temporary directory. The tests then check what a user relies on after each
step, finding every path from the parsed commands, so they follow the README when it changes.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
README = REPO_ROOT / "README.md"
BIN = Path(sys.executable).parent
TOUR_HEADING = "## Tour"

# Per program: flag -> value at test size. `python -m datasets_gen` (generation) is "datasets_gen".
SMALL: dict[str, dict[str, str]] = {
    "datasets_gen": {"--num-locations": "1"},
    "lerobot-train": {"--steps": "2", "--batch_size": "4", "--num_workers": "0", "--save_freq": "2",
                      "--log_freq": "1"},
    "lerobot-eval": {"--eval.n_episodes": "1", "--eval.batch_size": "1"},
}
NUM_LOCATIONS = int(SMALL["datasets_gen"]["--num-locations"])


@dataclass
class Command:
    """One tour command: environment assignments and the argument vector, as the README writes them."""

    env: dict[str, str]
    argv: list[str]
    line: str = ""

    @property
    def program(self) -> str:
        """``datasets_gen`` / ``datasets_gen push`` for ``python -m datasets_gen``, else the executable."""
        if self.argv[:3] == ["python", "-m", "datasets_gen"]:
            return "datasets_gen push" if self.argv[3:4] == ["push"] else "datasets_gen"
        return self.argv[0]

    def flag(self, name: str) -> str:
        """The value of ``--name=value`` or ``--name value``; KeyError naming the flag if absent."""
        for i, arg in enumerate(self.argv):
            if arg.startswith(name + "="):
                return arg.split("=", 1)[1]
            if arg == name and i + 1 < len(self.argv):
                return self.argv[i + 1]
        raise KeyError(f"{self.program}: no {name} in the README's command {self.line!r}")


def tour_commands(text: str) -> list[Command]:
    """The commands of the first bash block under the ``## Tour`` heading (module docstring)."""
    start = text.find("\n" + TOUR_HEADING + "\n")
    assert start >= 0, f"README.md has no heading {TOUR_HEADING!r}"
    block = re.search(r"^```bash\n(.*?)^```", text[start:], flags=re.S | re.M)
    assert block, f"README.md has no ```bash block under {TOUR_HEADING!r}"
    joined = re.sub(r"\\\n\s*", " ", block.group(1))
    commands = []
    for line in joined.splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        words = shlex.split(line, comments=True)
        env = {}
        while words and re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*=.*", words[0]):
            name, value = words.pop(0).split("=", 1)
            env[name] = value
        commands.append(Command(env=env, argv=words, line=line))
    return commands


def shrink(cmd: Command) -> Command:
    """The command at test size (:data:`SMALL`)."""
    small = dict(SMALL.get(cmd.program, {}))
    argv = []
    words = iter(cmd.argv)
    for arg in words:
        name = arg.split("=", 1)[0]
        if name in small:
            value = small.pop(name)
            if "=" in arg:
                argv.append(f"{name}={value}")
            else:
                argv += [name, value]
                next(words)
        else:
            argv.append(arg)
    argv += [f"{k}={v}" for k, v in small.items()]
    return Command(env=dict(cmd.env), argv=argv, line=cmd.line)


def expand_home(word: str, home: Path) -> str:
    """``~/x`` and ``NAME=~/x`` / ``--flag=~/x`` with ``~`` as ``home``, as a shell expands them."""
    if word == "~" or word.startswith("~/"):
        return str(home) + word[1:]
    return re.sub(r"^([^=]*=)~(?=/|$)", lambda m: m.group(1) + str(home), word)


@dataclass
class Tour:
    """The README's tour, run step by step on demand in ``workdir`` (each step at most once)."""

    commands: list[Command]
    workdir: Path
    home: Path
    done: list[subprocess.CompletedProcess] = field(default_factory=list)

    def path(self, value: str) -> Path:
        """A path as the commands see it: ``~`` is ``home``, relative to ``workdir``."""
        return self.workdir / expand_home(value, self.home)

    def run_through(self, index: int) -> None:
        """Run the tour's commands up to ``index`` (0-based); a failed step fails every later test."""
        while len(self.done) <= index:
            k = len(self.done)
            if k and self.done[-1].returncode != 0:
                pytest.fail(f"tour command {k} failed earlier")
            cmd = self.commands[k]
            argv = [expand_home(a, self.home) for a in cmd.argv]
            argv[0] = sys.executable if argv[0] == "python" else str(BIN / argv[0])
            env = {**os.environ, "HOME": str(self.home), "HF_HUB_OFFLINE": "1", "MUJOCO_GL": "egl",
                   **{k: expand_home(v, self.home) for k, v in cmd.env.items()}}
            proc = subprocess.run(argv, cwd=self.workdir, env=env, capture_output=True, text=True, timeout=600)
            self.done.append(proc)
            assert proc.returncode == 0, (
                f"tour command {k + 1} failed: {shlex.join(argv)}\n{proc.stdout[-2000:]}\n{proc.stderr[-3000:]}"
            )


@pytest.fixture(scope="module")
def readme_commands() -> list[Command]:
    return tour_commands(README.read_text())


@pytest.fixture(scope="module")
def tour(readme_commands, tmp_path_factory) -> Tour:
    workdir = tmp_path_factory.mktemp("tour")
    (workdir / "configs").symlink_to(REPO_ROOT / "configs", target_is_directory=True)
    home = workdir / "home"
    home.mkdir()
    return Tour([shrink(c) for c in readme_commands], workdir, home)


# ---------------------------------------------------------------------------------------------
# The parsing and the small-size rule (no subprocess)
# ---------------------------------------------------------------------------------------------
def test_the_tour_is_five_commands_from_a_dataset_to_a_published_one(readme_commands):
    assert [c.program for c in readme_commands] == [
        "datasets_gen", "lerobot-train", "lerobot-eval", "datasets_gen push", "lerobot-train",
    ]


def test_parsing_joins_continued_lines_and_reads_env_assignments():
    text = "x\n## Tour\n\ntext\n\n```bash\n# a comment\nA=~/h prog --x=1 \\\n    --y 2\n\nprog2\n```\n"
    first, second = tour_commands(text)
    assert first.env == {"A": "~/h"} and first.argv == ["prog", "--x=1", "--y", "2"]
    assert second.argv == ["prog2"] and second.env == {}
    assert expand_home("--root=~/hub", Path("/h")) == "--root=/h/hub" and expand_home("~/a", Path("/h")) == "/h/a"


def test_small_sizes_replace_the_readme_values_and_fill_in_the_missing_ones():
    train = shrink(Command(env={}, argv=["lerobot-train", "--steps=400", "--batch_size", "16", "--output_dir=o"]))
    assert train.argv[:4] == ["lerobot-train", "--steps=2", "--batch_size", "4"]
    assert "--output_dir=o" in train.argv and "--num_workers=0" in train.argv and "--save_freq=2" in train.argv
    gen = shrink(Command(env={}, argv=["python", "-m", "datasets_gen", "--num-locations", "75", "--seed", "0"]))
    assert gen.argv == ["python", "-m", "datasets_gen", "--num-locations", "1", "--seed", "0"]
    push = ["python", "-m", "datasets_gen", "push", "--root", "r"]
    assert shrink(Command(env={}, argv=push)).argv == push


# ---------------------------------------------------------------------------------------------
# The tour, run (about 90 s of CPU: one demonstration, two 2-step trainings, a 1-episode evaluation)
# ---------------------------------------------------------------------------------------------
def _dataset(repo_id: str, root: Path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset(repo_id, root=root)


@pytest.mark.slow
def test_tour_1_generates_a_lerobot_dataset_of_the_requested_episodes(tour):
    tour.run_through(0)
    gen = tour.commands[0]
    ds = _dataset(gen.flag("--repo-id"), tour.path(gen.flag("--root")))
    assert ds.num_episodes == NUM_LOCATIONS
    assert tuple(ds.meta.features["action"]["shape"]) == (5,)
    assert "observation.images.top_home" in ds.meta.features


@pytest.mark.slow
def test_tour_2_trains_a_checkpoint_that_reloads_and_acts(tour):
    tour.run_through(1)
    ckpt = tour.path(tour.commands[1].flag("--output_dir")) / "checkpoints" / "last" / "pretrained_model"
    config = json.loads((ckpt / "config.json").read_text())
    assert config["type"] == "eam" and config["backbone"] == "C8"

    import torch
    from lerobot.policies.factory import get_policy_class

    import lerobot_eam  # noqa: F401  (registers the policy)

    policy = get_policy_class("eam").from_pretrained(ckpt).eval()
    obs = {"observation.images.top_home": torch.rand(1, 3, 64, 64), "observation.state": torch.zeros(1, 5)}
    assert policy.select_action(obs).shape == (1, 5)


@pytest.mark.slow
def test_tour_3_evaluates_the_requested_episodes_with_a_per_episode_log(tour):
    tour.run_through(2)
    ev = tour.commands[2]
    info = json.loads((tour.path(ev.flag("--output_dir")) / "eval_info.json").read_text())
    n = int(ev.flag("--eval.n_episodes"))
    assert info["overall"]["n_episodes"] == n and 0.0 <= info["overall"]["pc_success"] <= 100.0
    records = [json.loads(line) for line in tour.path(ev.flag("--env.episode_log")).read_text().splitlines()]
    seeded = [r for r in records if r["seed"] is not None]
    assert len(seeded) >= n and all("is_reached" in r and "yaw_error_deg" in r for r in seeded)


@pytest.mark.slow
def test_tour_4_publishes_the_same_dataset_at_the_destination(tour):
    tour.run_through(3)
    gen, push = tour.commands[0], tour.commands[3]
    repo_id = push.flag("--repo-id")
    published = _dataset(repo_id, tour.path(push.flag("--hub-dir")) / repo_id)
    source = _dataset(gen.flag("--repo-id"), tour.path(gen.flag("--root")))
    assert (published.num_episodes, published.num_frames) == (NUM_LOCATIONS, source.num_frames)


@pytest.mark.slow
def test_tour_5_trains_from_the_published_copy_by_repo_id(tour):
    tour.run_through(4)
    train = tour.commands[4]
    assert "HF_LEROBOT_HOME" in train.env and "--dataset.root" not in " ".join(train.argv)
    run = tour.path(train.flag("--output_dir"))
    saved = json.loads((run / "checkpoints" / "last" / "pretrained_model" / "train_config.json").read_text())
    assert saved["dataset"]["repo_id"] == tour.commands[3].flag("--repo-id")
    assert saved["policy"]["type"] == "eam" and saved["policy"]["backbone"] == train.flag("--policy.backbone")


# ---------------------------------------------------------------------------------------------
# Links and flags in README.md, RESULTS.md and docs/ (no subprocess)
# ---------------------------------------------------------------------------------------------
DOC_PAGES = [README, REPO_ROOT / "RESULTS.md", *sorted((REPO_ROOT / "docs").glob("*.md"))]


def _anchor(heading: str) -> str:
    """GitHub's anchor of a Markdown heading: lower case, punctuation dropped, spaces to hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def _anchors(page: Path) -> set[str]:
    text = re.sub(r"^```.*?^```", "", page.read_text(), flags=re.S | re.M)
    return {_anchor(m.group(1)) for m in re.finditer(r"^#{1,6} (.+)$", text, flags=re.M)}


@pytest.mark.parametrize("page", DOC_PAGES, ids=lambda p: p.relative_to(REPO_ROOT).as_posix())
def test_every_relative_link_points_to_an_existing_file_and_heading(page):
    broken = []
    for target in re.findall(r"\]\(([^)\s]+)\)", page.read_text()):
        if re.match(r"[a-z]+:", target):
            continue
        path, _, anchor = target.partition("#")
        dest = (page.parent / path).resolve() if path else page
        if not dest.exists() or (anchor and anchor not in _anchors(dest)):
            broken.append(target)
    assert not broken, f"{page.name}: broken links {broken}"


def _flags(pattern: str) -> set[str]:
    found = set()
    for page in DOC_PAGES:
        found |= set(re.findall(pattern, page.read_text()))
    return found


def test_every_documented_policy_and_env_flag_is_a_config_field():
    from dataclasses import fields

    from lerobot.configs.default import DatasetConfig, EvalConfig

    from lerobot_eam.envs.lerobot_env import EamPandaEnvConfig
    from lerobot_eam.policies.cnn_lstm.configuration_cnn_lstm import CNNLSTMConfig
    from lerobot_eam.policies.eam.configuration_eam import EAMConfig

    policy = {f.name for cls in (EAMConfig, CNNLSTMConfig) for f in fields(cls)}
    env = {f.name for f in fields(EamPandaEnvConfig)}
    evaluation = {f.name for f in fields(EvalConfig)}
    dataset = {f.name for f in fields(DatasetConfig)}
    # --policy.type picks the config class and --policy.path a checkpoint: LeRobot's, not fields.
    unknown = {
        "--policy.*": _flags(r"--policy\.([a-z_]+)") - policy - {"type", "path"},
        "--env.*": _flags(r"--env\.([a-z_]+)") - env - {"type"},
        "--eval.*": _flags(r"--eval\.([a-z_]+)") - evaluation,
        "--dataset.*": _flags(r"--dataset\.([a-z_]+)") - dataset,
    }
    assert not any(unknown.values()), f"documented flags that are no config field: {unknown}"


def _generator_help(capsys) -> str:
    from datasets_gen.__main__ import main

    out = ""
    for sub in ([], ["merge"], ["push"], ["repair"], ["label"]):
        with pytest.raises(SystemExit):
            main([*sub, "--help"])
        out += capsys.readouterr().out
    return out


def test_every_documented_generator_flag_exists(capsys):
    known = set(re.findall(r"--[a-z][a-z0-9-]*", _generator_help(capsys)))
    documented = set()
    for page in DOC_PAGES:
        text = re.sub(r"\\\n\s*", " ", page.read_text())  # shell line continuations
        # Commands in code blocks and inline code spans (which may span lines) that run the generator.
        for command in re.findall(r"python -m datasets_gen[^`\n]*", text):
            documented |= set(re.findall(r"(?<![\w.-])--[a-z][a-z0-9-]*", command))
    table = (REPO_ROOT / "docs" / "datasets.md").read_text().split("## Generator flags", 1)[1].split("\n## ", 1)[0]
    documented |= set(re.findall(r"^\| `(--[a-z][a-z0-9-]*)`", table, flags=re.M))
    documented |= set(re.findall(r"^\| `--[a-z-]+` / `(--[a-z][a-z0-9-]*)`", table, flags=re.M))
    assert len(documented) > 15, "the generator flags were not found in the docs"
    assert not documented - known, f"documented datasets_gen flags it does not have: {sorted(documented - known)}"
