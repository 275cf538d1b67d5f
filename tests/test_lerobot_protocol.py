"""LeRobot's generic policy protocol (the pattern of its tests/policies/test_policies.py), for every
policy type this package registers, each on the kind of dataset it trains on (:data:`TRAINING_DATA`):
built through make_dataset / make_policy(ds_meta) / make_pre_post_processors / make_env; forward and
select_action leave their inputs alone; env.step takes the action; save -> reload is bit-identical
at every point of the policy's life."""

from copy import deepcopy

import numpy as np
import pytest
import torch
from lerobot.configs.default import DatasetConfig
from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.train import TrainPipelineConfig
from lerobot.datasets import make_dataset
from lerobot.envs.factory import make_env, make_env_config
from lerobot.envs.utils import close_envs, preprocess_observation
from lerobot.policies.factory import get_policy_class, make_policy, make_policy_config, make_pre_post_processors
from lerobot.policies.pretrained import PreTrainedPolicy
from safetensors.torch import load_file
from velocity_dataset import make_velocity_dataset

import lerobot_eam  # noqa: F401  (registers the policy types)
from datasets_gen.generate import GenerationConfig, generate
from lerobot_eam.envs.configuration import PandaGraspConfig

REPO = "test/eam_protocol"
VELOCITY_REPO = "test/velocity_protocol"
OBJECT = "rect"
POLICY_TYPES = sorted(
    name for name, cls in PreTrainedConfig.get_known_choices().items() if cls.__module__.startswith("lerobot_eam.")
)


def _grasp_dataset(root, **env) -> None:
    generate(GenerationConfig(repo_id=REPO, root=str(root), num_locations=1, env=PandaGraspConfig(object=OBJECT, **env)),
             progress=False)


# Per policy type: (dataset repo id, how to build it at a root, the env kwargs its evaluation needs).
TRAINING_DATA = {
    "eam": (REPO, _grasp_dataset, {"object": OBJECT}),
    "cnn_lstm": (VELOCITY_REPO, lambda root: make_velocity_dataset(root, VELOCITY_REPO), {"object": "cube", "wrist_camera": True}),
    # RGB-D with the learned height channel (issue H): objects of random height, depth recorded.
    "eam_depth": (REPO, lambda root: _grasp_dataset(root, object_height="random", depth_camera=True),
                  {"object": OBJECT, "object_height": "random", "depth_camera": True}),
}
# Cases beyond one per policy type: (policy type, its --policy.* values).
POLICY_CASES = {"eam_depth": ("eam", {"use_depth": True, "height_source": "learned"})}


@pytest.fixture(scope="module")
def datasets(tmp_path_factory):
    """policy type -> its training dataset's root, each built on first use."""
    roots = {}

    def root_for(policy_name: str):
        if policy_name not in TRAINING_DATA:
            raise KeyError(f"policy type {policy_name!r} has no entry in TRAINING_DATA: add its training dataset")
        if policy_name not in roots:
            roots[policy_name] = tmp_path_factory.mktemp("protocol") / policy_name
            TRAINING_DATA[policy_name][1](roots[policy_name])
        return roots[policy_name]

    return root_for


def _train_config(policy_name: str, datasets) -> TrainPipelineConfig:
    repo_id, _, env_kwargs = TRAINING_DATA[policy_name]
    policy_type, policy_kwargs = POLICY_CASES.get(policy_name, (policy_name, {}))
    cfg = TrainPipelineConfig(
        dataset=DatasetConfig(repo_id=repo_id, root=str(datasets(policy_name)), depth_output_unit="m"),
        policy=make_policy_config(policy_type, push_to_hub=False, device="cpu", **policy_kwargs),
        env=make_env_config("eam_panda", **env_kwargs),
    )
    cfg.validate()
    return cfg


def _batches(dataset, n: int, batch_size: int = 2):
    loader = torch.utils.data.DataLoader(dataset, batch_size=batch_size, shuffle=True, num_workers=0, drop_last=True,
                                         generator=torch.Generator().manual_seed(0))
    return [b for b, _ in zip(loader, range(n), strict=False)]


def _observation(batch: dict) -> dict:
    """A training batch as select_action sees an env observation: the current frame of each observation window."""
    return {k: v[:, -1] if f"{k}_is_pad" in batch else v for k, v in batch.items()}


def _assert_unchanged(after: dict, before: dict, what: str) -> None:
    assert set(after) == set(before), f"{what} changed the batch keys"
    for k in before:
        same = torch.equal(after[k], before[k]) if isinstance(before[k], torch.Tensor) else after[k] == before[k]
        assert same, f"{what} changed batch[{k!r}]"


def test_this_package_registers_policy_types():
    assert {"eam", "cnn_lstm"} <= set(POLICY_TYPES)


@pytest.mark.slow
def test_every_action_frame_of_a_demonstration_holds_the_grasp_x_y_and_yaw(datasets):
    # The label EAM trains on is action[..., :2] (LeRobot keeps `action` through its processors,
    # also on --resume); this is the dataset property that makes it the grasp point.
    ds = make_dataset(_train_config("eam", datasets))
    hf = ds.hf_dataset.with_format("numpy")
    action, grasp = np.asarray(hf["action"]), np.asarray(hf["grasp_target"])
    np.testing.assert_array_equal(action[:, [0, 1, 3]], grasp[:, [0, 1, 3]])


@pytest.mark.slow
@pytest.mark.parametrize("policy_name", POLICY_TYPES)
def test_policy_follows_lerobots_protocol(policy_name, datasets, tmp_path):
    cfg = _train_config(policy_name, datasets)
    dataset = make_dataset(cfg)
    preprocessor, postprocessor = make_pre_post_processors(cfg.policy, dataset_stats=dataset.meta.stats)
    policy = make_policy(cfg.policy, ds_meta=dataset.meta)
    assert isinstance(policy, PreTrainedPolicy) and policy.name == policy_name
    assert type(policy) is get_policy_class(policy_name)

    # Training, as lerobot-train runs it: forward does not mutate the batch.
    optimizer = torch.optim.Adam(policy.get_optim_params(), lr=1e-3)
    policy.train()
    for raw in _batches(dataset, 3):
        batch = preprocessor(raw)
        batch_ = deepcopy(batch)
        loss, _ = policy.forward(batch)
        _assert_unchanged(batch, batch_, "forward")
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()

    # Evaluation, as lerobot-eval runs it: select_action does not mutate the observation and
    # env.step accepts the action.
    envs = make_env(cfg.env, n_envs=2)
    try:
        suite = next(iter(envs))
        env = envs[suite][next(iter(envs[suite]))]
        observation, _ = env.reset(seed=cfg.seed)
        policy.eval()
        policy.reset()
        obs = preprocessor(preprocess_observation(observation))
        obs_ = deepcopy(obs)
        with torch.inference_mode():
            action = postprocessor(policy.select_action(obs))
        _assert_unchanged(obs, obs_, "select_action")
        assert tuple(action.shape) == (2, *cfg.policy.output_features["action"].shape)
        env.step(action.numpy())
    finally:
        close_envs(envs)


@pytest.mark.slow
@pytest.mark.parametrize("policy_name", [*POLICY_TYPES, *POLICY_CASES])
def test_save_and_reload_is_bit_identical_at_every_point_of_the_policys_life(policy_name, datasets, tmp_path):
    cfg = _train_config(policy_name, datasets)
    dataset = make_dataset(cfg)
    policy = make_policy(cfg.policy, ds_meta=dataset.meta)
    policy_cls = type(policy)
    batches = _batches(dataset, 2)
    n_tensors = len(policy.state_dict())

    def trained(p):
        p.train()
        optimizer = torch.optim.Adam(p.get_optim_params(), lr=1e-3)
        for batch in batches:
            loss, _ = p.forward(batch)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
        return p

    def inferred(p):
        p.eval()
        p.reset()
        with torch.inference_mode():
            p.select_action(_observation(batches[0]))
        return p

    stages = [("fresh", lambda p: p), ("trained", trained), ("after eval inference", inferred),
              ("after .to()", lambda p: p.to("cpu")), ("trained again", trained), ("inference again", inferred)]
    for stage, apply in stages:
        policy = apply(policy)
        save_dir = tmp_path / stage.replace(" ", "_")
        policy.save_pretrained(save_dir)
        assert len(load_file(save_dir / "model.safetensors")) == n_tensors, f"{stage}: extra tensors saved"
        assert len(policy.state_dict()) == n_tensors, f"{stage}: the module tree grew"
        loaded = policy_cls.from_pretrained(save_dir)
        torch.testing.assert_close(list(policy.parameters()), list(loaded.parameters()), rtol=0, atol=0)
        torch.testing.assert_close(list(policy.buffers()), list(loaded.buffers()), rtol=0, atol=0)
        was_training = policy.training
        for p in (policy, loaded):
            p.eval()
            p.reset()
        actions = [[p.select_action(_observation(batches[1])) for _ in range(3)] for p in (policy, loaded)]
        torch.testing.assert_close(actions[0], actions[1], rtol=0, atol=0, msg=f"{stage}: actions differ after reload")
        policy.train(was_training)
