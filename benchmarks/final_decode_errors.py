"""Last logged training decode error of every EAM training of an experiment, and the no-peak count.

Reads the experiment's run records (``results/<name>/runs/*.json``) and each one's
``lerobot-train`` log: the ``decode_error_mm`` of the last logged step (mean over that log
window's batches, base frame) and whether the policy logged its no-peak warning at the end of
training (:data:`lerobot_eam.policies.eam.modeling_eam.NO_PEAK_DECODE_ERROR_MM`). Prints one row a
training and a summary per backbone: how many trainings ended without a usable peak.

Example::

    python benchmarks/final_decode_errors.py sample_sizes
"""

from __future__ import annotations

import argparse
import json
import re
from collections import defaultdict
from pathlib import Path

from lerobot_eam.policies.eam.modeling_eam import NO_PEAK_DECODE_ERROR_MM

DECODE_RE = re.compile(r"decode_error_mm:\s*([0-9.]+)")
WARNING_TEXT = "has no usable peak"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("experiment", help="experiment name (its records are under --results/<name>/runs)")
    ap.add_argument("--results", default="results", help="the experiments' output root")
    args = ap.parse_args()
    runs = sorted((Path(args.results) / args.experiment / "runs").glob("*.json"))
    if not runs:
        raise SystemExit(f"no run records under {Path(args.results) / args.experiment / 'runs'}: run the experiment first")
    per_model: dict[str, list[float]] = defaultdict(list)
    print(f"{'run':<28} {'last decode error mm':>21}  no-peak warning")
    for path in runs:
        record = json.loads(path.read_text())
        if record["model"]["spec"].get("policy") != "eam":
            continue
        log = Path(record["model"]["train_dir"] + ".log").read_text(errors="replace")
        errors = DECODE_RE.findall(log)
        last = float(errors[-1]) if errors else float("nan")
        per_model[record["model"]["name"]].append(last)
        print(f"{path.stem:<28} {last:>21.1f}  {'yes' if WARNING_TEXT in log else 'no'}")
    print()
    for model, errs in per_model.items():
        bad = sum(e > NO_PEAK_DECODE_ERROR_MM for e in errs)
        print(f"{model}: {len(errs)} trainings, last decode error {min(errs):.1f}-{max(errs):.1f} mm, "
              f"{bad} above {NO_PEAK_DECODE_ERROR_MM:.0f} mm (no peak)")


if __name__ == "__main__":
    main()
