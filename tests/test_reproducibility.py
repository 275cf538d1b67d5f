"""Same seed, same weights: EAM training is bitwise reproducible on multi-threaded CPU for every backbone.

The experiment cache and RESULTS.md's "reproduce with the same seeds" rely on it. The trainings run
with 2 intra-op threads, where an accumulation whose order depends on thread timing (e.g. an
index_put with duplicate indices, done by atomic adds) would show up as differing weights.
"""

import pytest
import torch
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.utils.constants import ACTION

import lerobot_eam  # noqa: F401  (registers `eam`)
from lerobot_eam.policies.eam.configuration_eam import EAMConfig
from lerobot_eam.policies.eam.modeling_eam import EAMPolicy

IMG = "observation.images.top_home"
STEPS = 2
BATCH = 8
SIZE_PX = 32  # small images keep the test fast; the weight tensors (where the bug was) keep their size

pytestmark = pytest.mark.slow  # 8 trainings on 2 threads


def synthetic_batches(ws, steps: int, batch: int) -> list[dict[str, torch.Tensor]]:
    """Random images and grasp labels spread over the whole workspace (base frame, metres)."""
    g = torch.Generator().manual_seed(7)
    out = []
    for _ in range(steps):
        u = torch.rand(batch, 2, generator=g, dtype=torch.float64)
        x = ws.x_min_m + u[:, 0] * (ws.x_max_m - ws.x_min_m)
        y = ws.y_min_m + u[:, 1] * (ws.y_max_m - ws.y_min_m)
        # The label EAM reads: a 5-D action [x, y, z, yaw, gripper] whose x, y are the grasp point.
        action = torch.stack([x, y, torch.full_like(x, 0.02), torch.zeros_like(x), torch.zeros_like(x)], 1).float()
        out.append({IMG: torch.rand(batch, 3, SIZE_PX, SIZE_PX, generator=g), ACTION: action})
    return out


def train_states(backbone: str, seed: int) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
    """State dicts before and after STEPS Adam steps (the config's optimizer preset) from ``torch.manual_seed(seed)``."""
    torch.manual_seed(seed)
    cfg = EAMConfig(
        device="cpu",
        backbone=backbone,
        input_features={IMG: PolicyFeature(FeatureType.VISUAL, (3, SIZE_PX, SIZE_PX))},
        output_features={"action": PolicyFeature(FeatureType.ACTION, (5,))},
    )
    policy = EAMPolicy(cfg)
    init = {k: v.detach().clone() for k, v in policy.state_dict().items()}
    opt = cfg.get_optimizer_preset().build(policy.get_optim_params())
    policy.train()
    for batch in synthetic_batches(policy.workspace, STEPS, BATCH):
        loss, _ = policy.forward(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
    return init, {k: v.detach().clone() for k, v in policy.state_dict().items()}


@pytest.fixture
def two_threads():
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    yield
    torch.set_num_threads(before)


@pytest.mark.parametrize("backbone", ["unet", "C4", "D4", "C8"])
def test_two_trainings_with_the_same_seed_give_bit_identical_weights(backbone, two_threads):
    init, a = train_states(backbone, seed=1000)
    _, b = train_states(backbone, seed=1000)
    assert a.keys() == b.keys()
    differing = [k for k in a if not torch.equal(a[k], b[k])]
    assert differing == [], f"{backbone}: {len(differing)} of {len(a)} tensors differ, e.g. {differing[:3]}"
    # Not vacuous: training moved every tensor (parameters and BN statistics) away from its initial value.
    unchanged = [k for k in a if torch.equal(init[k], a[k])]
    assert unchanged == []
