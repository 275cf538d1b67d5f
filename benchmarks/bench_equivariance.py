"""Rotation-equivariance errors of the backbones at init (the numbers behind the C8 claims).

    python benchmarks/bench_equivariance.py [--seeds 8] [--depths 1 2 3] [--backbones unet C4 D4 C8 C16]

Prints the relative error ||f(g x) - g f(x)|| / ||g f(x) - mean|| (disk of radius 19 px, 64x64,
see lerobot_eam.backbones.equivariance) for 45 and 90 degree rotations, for every backbone with
and without ``antialias`` at each depth, with two ratios of the 45-degree error: to the plain UNet
with the same ``antialias`` setting (same topology) and to the plain UNet without anti-aliasing
(the thesis' max-pool UNet, the control for anti-aliasing).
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
    ap.add_argument("--depths", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--backbones", nargs="+", default=["unet", "C4", "D4", "C8", "C16"])
    args = ap.parse_args()
    names = ["unet"] + [n for n in args.backbones if n != "unet"]
    print(f"machine: {platform.node()} {platform.machine()}, {os.cpu_count()} cores, load "
          f"{os.getloadavg()[0]:.1f}; {args.seeds} seeds, random init, eval mode")
    print("| depth | antialias | backbone | 45 deg error | ratio to unet (same antialias) | ratio to unet (no antialias) | 90 deg error |")
    print("|---|---|---|---|---|---|---|")
    for depth in args.depths:
        ref: dict[bool, float] = {}
        for antialias in (False, True):
            for name in names:
                def build(n=name, d=depth, a=antialias):
                    return make_backbone(n, depth=d, antialias=a)

                e45 = mean_rotation_error(build, math.pi / 4, args.seeds)
                e90 = mean_rotation_error(build, math.pi / 2, args.seeds)
                if name == "unet":
                    ref[antialias] = e45
                print(f"| {depth} | {'yes' if antialias else 'no'} | {name} | {e45:.3f} | {e45 / ref[antialias]:.2f} | "
                      f"{e45 / ref[False]:.2f} | {e90:.2e} |", flush=True)


if __name__ == "__main__":
    main()
