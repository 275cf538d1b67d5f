"""EAM backbones on this CPU: parameters, training step time and select_action latency.

    python benchmarks/bench_policy.py [--rounds 5]

For unet, C4, D4, C8 (training copy) and C8 exported (plain convs, what eval runs): parameters,
median training step (batch 16, 64x64, forward + backward + Adam) and median ``select_action``
latency (batch 1, decode included), timed round-robin in one run (the machine has slow phases of
minutes, so each round times every config once), with ratios to unet.

``--old-c8-expansion`` adds a row "C8, old expansion": C8 with the earlier steerable weight
expansion (the base weight gathered by the whole Cayley table, whose backward accumulates
duplicate indices in a thread-dependent order), to time the reproducible expansion against it.

``--antialias-rows`` adds "unet, antialias" and "C8 exported, antialias" (``--policy.antialias=true``:
blur pooling, SiLU, low-passes), so one run prints the exported anti-aliased C8's latency against
the default (max-pool) unet's (the bar: at most 1.5 times) and the cost of anti-aliasing. Every row
sets ``antialias`` explicitly: the plain rows are the max-pool networks, the anti-aliased C8 is the
policy's default C8 (``EAMConfig.antialias`` resolves to on for C8).
"""

from __future__ import annotations

import argparse
import time
import types

import numpy as np
import torch
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.utils.constants import ACTION, OBS_STATE

import lerobot_eam  # noqa: F401
from lerobot_eam.backbones import GroupConv, count_parameters
from lerobot_eam.envs.features import HOME_IMAGE_KEY, TCP_DIM
from lerobot_eam.experiments.store import machine_info, machine_kind
from lerobot_eam.policies.eam.configuration_eam import EAMConfig
from lerobot_eam.policies.eam.modeling_eam import EAMPolicy
from lerobot_eam.workspace import IMAGE_SIZE_PX

IMG = HOME_IMAGE_KEY
N = IMAGE_SIZE_PX


def make_policy(backbone: str, antialias: bool = False, **recipe) -> EAMPolicy:
    cfg = EAMConfig(
        device="cpu",
        backbone=backbone,
        antialias=antialias,
        **recipe,
        input_features={IMG: PolicyFeature(FeatureType.VISUAL, (3, N, N)),
                        OBS_STATE: PolicyFeature(FeatureType.STATE, (TCP_DIM,))},
        output_features={ACTION: PolicyFeature(FeatureType.ACTION, (TCP_DIM,))},
    )
    return EAMPolicy(cfg)


def _duplicate_index_expansion(self: GroupConv) -> torch.Tensor:
    g, k = self.group, self.kernel_size
    table = g.left_inverse_table.to(self.weight.device)
    w = torch.einsum("oihgj,hjpq->ohigpq", self.weight[:, :, table], self.filter_basis)
    return w.reshape(self.out_fields * g.order, self.in_fields * g.order, k, k)


def use_old_expansion(policy: EAMPolicy) -> EAMPolicy:
    """Give every steerable GroupConv of ``policy`` the earlier (non-reproducible) weight expansion."""
    for m in policy.backbone.modules():
        if isinstance(m, GroupConv) and m.basis == "steerable":
            m.expanded_weight = types.MethodType(_duplicate_index_expansion, m)
    return policy


def train_step(policy: EAMPolicy, opt, batch) -> float:
    policy.train()
    t0 = time.perf_counter()
    loss, _ = policy.forward(batch)
    opt.zero_grad()
    loss.backward()
    opt.step()
    return time.perf_counter() - t0


def prepare_eval(policy: EAMPolicy, exported: bool) -> None:
    policy.eval()
    policy.__dict__.pop("exported_backbone", None)  # undo the override below: back to the cached export
    if not exported:
        # The training copy: group filters expanded on every call (what eval would cost without export()).
        policy.exported_backbone = lambda: policy.backbone


def select_latency(policy: EAMPolicy, obs) -> float:
    policy.reset()  # decode on every call (replan="once" decodes on the first step of an episode)
    t0 = time.perf_counter()
    policy.select_action(obs)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--latency-calls", type=int, default=20, help="select_action calls per round and config")
    ap.add_argument("--old-c8-expansion", action="store_true", help="also time C8 with the earlier expansion")
    ap.add_argument("--antialias-rows", action="store_true", help="also time unet and exported C8 with antialias=True")
    ap.add_argument("--latency-only", action="store_true", help="time select_action only (no training steps)")
    ap.add_argument("--recipe-rows", action="store_true",
                    help="also time the exported anti-aliased C8 with the sigmoid recipe's decoding (gradient target, "
                         "peak_l1_mse, integer argmax) beside the default (softmax_ce, sub-pixel)")
    args = ap.parse_args()
    torch.manual_seed(0)
    # (row name, policy key, eval through export(), report the training step on this row)
    configs = [
        ("unet", "unet", True, True),
        ("C4", "C4", False, True),
        ("D4", "D4", False, True),
        ("C8", "C8", False, True),
        ("C8 exported", "C8", True, False),
    ]
    policies = {bb: make_policy(bb) for bb in ("unet", "C4", "D4", "C8")}
    if args.old_c8_expansion:
        configs.insert(4, ("C8, old expansion", "C8 old", False, True))
        policies["C8 old"] = use_old_expansion(make_policy("C8"))
    if args.antialias_rows:
        configs += [("unet, antialias", "unet aa", True, True), ("C8, antialias", "C8 aa", False, True),
                    ("C8 exported, antialias", "C8 aa", True, False)]
        policies["unet aa"], policies["C8 aa"] = make_policy("unet", antialias=True), make_policy("C8", antialias=True)
    if args.recipe_rows:
        configs += [("C8 exported, antialias, default decoding", "C8 aa", True, False),
                    ("C8 exported, antialias, sigmoid argmax decoding", "C8 aa sigmoid", True, False)]
        policies.setdefault("C8 aa", make_policy("C8", antialias=True))
        policies["C8 aa sigmoid"] = make_policy("C8", antialias=True, loss="peak_l1_mse", map_type="gradient",
                                                subpixel=False)
    opts = {bb: torch.optim.Adam(p.parameters(), 1e-3) for bb, p in policies.items()}
    g = torch.Generator().manual_seed(0)
    batch = {IMG: torch.rand(16, 3, N, N, generator=g), ACTION: torch.tensor([[0.5, 0.0, 0.12, 0.0, 0.0]] * 16)}
    obs = {IMG: torch.rand(1, 3, N, N, generator=g), OBS_STATE: torch.zeros(1, TCP_DIM)}
    train_t = {bb: [] for bb in policies}
    lat_t = {name: [] for name, *_ in configs}
    for bb, p in policies.items():  # warm-up
        train_step(p, opts[bb], batch)
        prepare_eval(p, exported=True)
        select_latency(p, obs)
    for _ in range(args.rounds):
        for bb, p in policies.items():
            if not args.latency_only:
                train_t[bb].append(train_step(p, opts[bb], batch))
        for name, bb, exported, _ in configs:
            p = policies[bb]
            prepare_eval(p, exported)
            select_latency(p, obs)  # builds the export outside the timing
            lat_t[name].extend(select_latency(p, obs) for _ in range(args.latency_calls))
    med_train = {bb: float(np.median(v)) if v else float("nan") for bb, v in train_t.items()}
    med_lat = {k: float(np.median(v)) for k, v in lat_t.items()}
    print(f"machine: {machine_kind(machine_info())}, torch {torch.__version__}, "
          f"{torch.get_num_threads()} threads; {args.rounds} rounds")
    print("| backbone | channels (level 1) | trainable params | params exported | train step b16 (s) | ratio | select_action b1 (ms) | ratio |")
    print("|---|---|---|---|---|---|---|---|")
    for name, bb, _exported, train_row in configs:
        p = policies[bb]
        params = count_parameters(p.backbone)
        exp_params = count_parameters(p.backbone.export())
        tr = med_train[bb]
        lat = med_lat[name]
        tr_cell = f"{tr:.3f}" if train_row else "(as C8)"
        tr_ratio = f"{tr / med_train['unet']:.2f}" if train_row else ""
        print(f"| {name} | {p.backbone.channels[0] if hasattr(p.backbone, 'channels') else ''} | {params:,} | {exp_params:,} | "
              f"{tr_cell} | {tr_ratio} | {lat * 1000:.1f} | {lat / med_lat['unet']:.2f} |")
    print(f"exported C8 / unet select_action latency: {med_lat['C8 exported'] / med_lat['unet']:.2f}")
    if args.antialias_rows:
        print(f"exported anti-aliased C8 / unet (default, max pool) select_action latency: "
              f"{med_lat['C8 exported, antialias'] / med_lat['unet']:.2f}; "
              f"anti-aliased C8 / C8 train step: {med_train['C8 aa'] / med_train['C8']:.2f}")
    if args.recipe_rows:
        print(f"exported anti-aliased C8 select_action latency, default / sigmoid argmax decoding: "
              f"{med_lat['C8 exported, antialias, default decoding'] / med_lat['C8 exported, antialias, sigmoid argmax decoding']:.2f}")
    if args.old_c8_expansion:
        # Both are timed back to back in every round: the per-round ratio cancels the slow phases.
        paired = np.median(np.array(train_t["C8"]) / np.array(train_t["C8 old"]))
        print(f"C8 train step, reproducible / old expansion: {med_train['C8'] / med_train['C8 old']:.3f} "
              f"(ratio of medians), {paired:.3f} (median of per-round ratios)")


if __name__ == "__main__":
    main()
