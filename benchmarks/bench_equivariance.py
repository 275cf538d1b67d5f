"""Rotation-equivariance errors of the backbones at init (the numbers behind the C8 claims).

    python benchmarks/bench_equivariance.py [--seeds 8]

Prints the relative error ||f(g x) - g f(x)|| / ||g f(x) - mean|| (disk of radius 19 px, 64x64,
see lerobot_eam.backbones.equivariance) for 45 and 90 degree rotations, for the plain UNet and
the G-CNNs at depth 2 and at the default depth 3, with the ratio to the plain UNet.
"""

from __future__ import annotations

import argparse
import math
import os
import platform

from lerobot_eam.backbones import make_backbone
from lerobot_eam.backbones.equivariance import mean_rotation_error


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=8)
    args = ap.parse_args()
    print(f"machine: {platform.node()} {platform.machine()}, {os.cpu_count()} cores; {args.seeds} seeds, random init, eval mode")
    print("| depth | backbone | 45 deg error | ratio to unet | 90 deg error |")
    print("|---|---|---|---|---|")
    for depth in (2, 3):
        ref = None
        for name in ("unet", "C4", "D4", "C8"):
            e45 = mean_rotation_error(lambda n=name, d=depth: make_backbone(n, depth=d), math.pi / 4, args.seeds)
            e90 = mean_rotation_error(lambda n=name, d=depth: make_backbone(n, depth=d), math.pi / 2, args.seeds)
            ref = e45 if name == "unet" else ref
            print(f"| {depth} | {name} | {e45:.3f} | {e45 / ref:.2f} | {e90:.2e} |")


if __name__ == "__main__":
    main()
