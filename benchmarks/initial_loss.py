"""Initial L1+MSE loss of each backbone per training seed, head_init "default" vs "prior".

Usage: python benchmarks/initial_loss.py [--dataset DIR]   (default: the first
results/_shared/datasets/rect_n20_s2_* from `python -m lerobot_eam.experiments run sample_sizes`)

Prints the loss of 16 frames of the dataset at init, and the best flat map's loss, so the seed
spread the head init removes can be read off (RESULTS.md, section "Sample sizes").
"""

import argparse
import glob
import platform

import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.utils.random_utils import set_seed

from lerobot_eam.backbones import make_backbone
from lerobot_eam.envs.features import GRASP_TARGET_KEY, HOME_IMAGE_KEY
from lerobot_eam.policies.eam.configuration_eam import EAMConfig
from lerobot_eam.policies.eam.maps import eam_loss, make_target_maps
from lerobot_eam.policies.eam.modeling_eam import prior_logit


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", default=None)
    args = ap.parse_args()
    root = args.dataset or sorted(glob.glob("results/_shared/datasets/rect_n20_s2_*[!.json]"))[0]
    ds = LeRobotDataset("eam_exp/initial_loss", root=root)
    items = [ds[i] for i in range(0, len(ds), max(1, len(ds) // 16))][:16]
    images = torch.stack([it[HOME_IMAGE_KEY] for it in items])
    labels = torch.stack([it[GRASP_TARGET_KEY][:2] for it in items]).float()
    ws = EAMConfig().workspace(images.shape[-1])
    target = make_target_maps(ws, labels)
    bias = prior_logit(ws, "gradient", "l1_mse")
    flat = float(eam_loss(torch.full_like(target, bias), target))
    print(f"machine {platform.node()}; dataset {root}; best flat map loss {flat:.3f}")
    for name in ["unet", "D4", "C8"]:
        for init in ["default", "prior"]:
            losses = []
            for seed in [1000, 1001, 1002, 1003]:
                set_seed(seed)  # as lerobot-train does before building the policy
                net = make_backbone(name, in_channels=3)
                if init == "prior":
                    net.init_head(bias)
                with torch.no_grad():
                    losses.append(float(eam_loss(net.train()(images), target)))
            print(f"{name:5s} head_init={init:7s} initial loss per seed 1000-1003: " + " ".join(f"{v:.3f}" for v in losses))


if __name__ == "__main__":
    main()
