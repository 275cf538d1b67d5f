"""Where a multi-step pick-and-place policy fails: its place errors per primitive.

Reads the episode logs ``lerobot-eval --env.episode_log=...`` writes for pick-and-place tasks (each
episode's ``primitives[i]``: ``lifted``, and, once the object is released and at rest,
``place_error_mm`` and ``place_yaw_error_deg`` against its nearest goal slot, docs/env.md) and prints,
per log, the whole-task success and, per primitive, how many picks lifted and the median / 90th
percentile of the place errors and, where the log has them, of how far the object sat turned
when lifted (``|held_yaw_at_lift_deg|``), off-centre along the fingers at the close, the pick's own
error (``|pick_offset_at_close_mm[0]|``), and at the release (``|held_offset_at_release_mm[0]|``),
how far it slid between the two, and the correlation of the place error with the length of that
offset: near 1, the object landed off its slot because it sat off the TCP, not because the TCP
missed. The episodes are those of seeds ``--seed .. --seed + --episodes - 1`` (what the experiment
runner counts; a vector env's extra episodes are left out). ``--misses`` also
lists every failed episode: its seed, the pick yaw error at the red target's first close
(``yaw_error_deg``, TCP against the object) and each primitive's place errors, with how the object
sat in the fingers (``held_yaw_at_lift_deg`` / ``held_yaw_at_release_deg``, its yaw minus the TCP's)
where the log has them::

    python benchmarks/place_errors_by_step.py --seed 1000 --episodes 50 \\
        --logs results/_shared/eval/pyramid10__C8__r0__random_*/episodes.jsonl
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


def _field(key: str, pick=float):
    return lambda s: None if s.get(key) is None else pick(s[key])


def _slid_mm(s: dict) -> float | None:
    """How far the object slid along the fingers between the close and the release, mm."""
    if s.get("pick_offset_at_close_mm") is None or s.get("held_offset_at_release_mm") is None:
        return None
    return abs(s["held_offset_at_release_mm"][0] - s["pick_offset_at_close_mm"][0])


# (printed name, unit, value of one primitive's record or None): the per-primitive statistics.
STATISTICS = (
    ("place_error_mm", "mm", _field("place_error_mm")),
    ("place_yaw_error_deg", "deg", _field("place_yaw_error_deg")),
    ("|held_yaw_at_lift_deg|", "deg", _field("held_yaw_at_lift_deg", abs)),
    ("|pick_offset_at_close_mm[0]|", "mm", _field("pick_offset_at_close_mm", lambda v: abs(v[0]))),
    ("|held_offset_at_release_mm[0]|", "mm", _field("held_offset_at_release_mm", lambda v: abs(v[0]))),
    ("slid along the fingers", "mm", _slid_mm),
)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--logs", nargs="+", required=True, help="episode logs (JSON lines) of pick-and-place evaluations")
    ap.add_argument("--seed", type=int, required=True, help="the evaluation's first seed (lerobot-eval --seed)")
    ap.add_argument("--episodes", type=int, default=50, help="episodes from --seed on (lerobot-eval --eval.n_episodes)")
    ap.add_argument("--misses", action="store_true", help="also list each failed episode's pick yaw and place errors")
    args = ap.parse_args(argv)

    from lerobot_eam.lerobot_cli import seeded_episodes

    for log in map(Path, args.logs):
        episodes = [e for e in seeded_episodes(log) if args.seed <= e["seed"] < args.seed + args.episodes]
        if len(episodes) != args.episodes:
            print(f"error: {log} holds {len(episodes)} episodes of seeds {args.seed}..{args.seed + args.episodes - 1}, "
                  f"not {args.episodes}: give the evaluation's --seed and --episodes")
            return 2
        wins = sum(bool(e["is_success"]) for e in episodes)
        print(f"{log}: whole task {wins} / {len(episodes)}")
        for i in range(max(len(e.get("primitives", [])) for e in episodes)):
            steps = [e["primitives"][i] for e in episodes if len(e.get("primitives", [])) > i]
            lifted = sum(bool(s.get("lifted")) for s in steps)
            line = f"  primitive {i}: lifted {lifted} / {len(steps)}"
            for name, unit, value in STATISTICS:
                vals = np.array([v for v in map(value, steps) if v is not None], dtype=float)
                if len(vals):
                    line += f"; {name} median {np.median(vals):.1f} {unit} (p90 {np.percentile(vals, 90):.1f}, n {len(vals)})"
            pairs = np.array([(np.hypot(*s["held_offset_at_release_mm"]), s["place_error_mm"]) for s in steps
                              if s.get("held_offset_at_release_mm") is not None and s.get("place_error_mm") is not None])
            if len(pairs) > 2 and pairs.std(axis=0).min() > 0:
                line += f"; correlation of the place error with the held offset's length {np.corrcoef(pairs.T)[0, 1]:.2f}"
            print(line)
        for e in (e for e in episodes if args.misses and not e["is_success"]):
            places = ", ".join(f"{s.get('place_error_mm')} mm / {s.get('place_yaw_error_deg')} deg"
                               + (f" (held {s['held_yaw_at_lift_deg']} deg at the lift, {s['held_yaw_at_release_deg']} at the release"
                                  + (f", {s['held_offset_at_release_mm'][0]} mm across the fingers" if "held_offset_at_release_mm" in s else "")
                                  + ")" if "held_yaw_at_release_deg" in s else "")
                               for s in e.get("primitives", []) if s.get("place_error_mm") is not None)
            print(f"  miss seed {e['seed']}: pick yaw error {e.get('yaw_error_deg')} deg; places {places or 'none'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
