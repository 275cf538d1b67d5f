"""Which part of ``antialias=True`` buys C8's 45-degree equivariance: the recipe taken apart.

    python benchmarks/ablate_antialias.py [--seeds 8] [--backbones unet C8]

Builds depth-3 backbones with ``antialias=True`` and swaps their modules (the pooling, the
up-sampling's low-pass, the activation and where it is low-passed) to print the 45-degree error
(:func:`lerobot_eam.backbones.equivariance.mean_rotation_error`, as bench_equivariance.py) of each
variant; the first row is the thesis' max-pool ReLU topology (``antialias=False``), the
``shipped`` row the recipe ``antialias=True`` builds.
"""

from __future__ import annotations

import argparse
import math

from torch import nn

from lerobot_eam.backbones import BlurPool2d, FieldUpsample, LowPass2d, SiLULowPass, make_backbone
from lerobot_eam.backbones.equivariance import mean_rotation_error

ACTIVATIONS = {"relu": nn.ReLU, "silu": nn.SiLU, "gelu": nn.GELU, "elu": nn.ELU, "softplus": lambda: nn.Softplus(beta=2)}

# name: (activation, levels whose activations are low-passed, blur pooling, low-passed up-sampling)
VARIANTS = {
    "blur pool + low-passed up, relu": ("relu", (), True, True),
    "blur pool + low-passed up, gelu": ("gelu", (), True, True),
    "blur pool + low-passed up, elu": ("elu", (), True, True),
    "blur pool + low-passed up, softplus": ("softplus", (), True, True),
    "blur pool + low-passed up, silu": ("silu", (), True, True),
    "blur pool, silu": ("silu", (), True, False),
    "shipped (+ low-pass after levels >= 2)": ("silu", (2, 3), True, True),
    "low-pass after every level": ("silu", (0, 1, 2, 3), True, True),
}


def build_variant(name: str, activation: str, lowpass_levels: tuple[int, ...], blur_pool: bool, up_lowpass: bool):
    net = make_backbone(name, depth=3, antialias=True)
    depth = net.depth
    blocks = list(enumerate(net.encoders)) + [(depth, net.bottleneck)]
    blocks += [(depth - 1 - i, b) for i, b in enumerate(net.decoders)]
    for level, block in blocks:
        for i, m in enumerate(block):
            if isinstance(m, (SiLULowPass, nn.SiLU)):
                act = ACTIVATIONS[activation]()
                block[i] = nn.Sequential(act, LowPass2d(5)) if level in lowpass_levels else act
    net.pool = BlurPool2d(4) if blur_pool else nn.MaxPool2d(2, 2)
    net.up = nn.Sequential(FieldUpsample("bilinear"), LowPass2d(3)) if up_lowpass else FieldUpsample("bilinear")
    return net


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--backbones", nargs="+", default=["unet", "C8"])
    args = ap.parse_args()
    print("| variant (depth 3) | " + " | ".join(f"{b} 45 deg error" for b in args.backbones) + " |")
    print("|---|" + "---|" * len(args.backbones))
    rows = {"max pool, relu (antialias=False)": None, **VARIANTS}
    for label, spec in rows.items():
        errs = []
        for b in args.backbones:
            def build(b=b, spec=spec):
                return make_backbone(b, depth=3) if spec is None else build_variant(b, *spec)

            errs.append(mean_rotation_error(build, math.pi / 4, args.seeds))
        print(f"| {label} | " + " | ".join(f"{e:.3f}" for e in errs) + " |", flush=True)


if __name__ == "__main__":
    main()
