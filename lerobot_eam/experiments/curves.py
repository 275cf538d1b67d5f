"""Training-loss curves from ``lerobot-train``'s log: where a training budget leaves the loss.

``lerobot-train`` logs one line per ``--log_freq`` steps (``step:... loss:<mean over the interval>
...``); its step counter is abbreviated past 1000 (``step:2K``), so the ``i``-th logged line is
taken as step ``(i + 1) * log_freq``; a resumed run's log is cut back to its checkpoint's step first
(:func:`cut_log_at_step`), so it too holds every interval once.
Losses are the policy's own training loss (its ``forward``), in its units.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from lerobot_eam.viz import save_figure

_LOSS_LINE = re.compile(r"\bstep:\S+ smpl:\S+ ep:\S+ epch:\S+ loss:([-+0-9.eE]+|nan|inf)")
# A budget "still falls" where the loss of its last tenth of logged steps is this much (percent)
# below that of the tenth ending at 80 % of the steps.
STILL_FALLING_PCT = 5.0


def log_freq_of(cmd: list[str] | tuple[str, ...]) -> int | None:
    """The ``--log_freq`` of a ``lerobot-train`` command line (None when it has none)."""
    for arg in cmd:
        if arg.startswith("--log_freq="):
            return int(arg.split("=", 1)[1])
    return None


def read_loss_curve(log: Path, log_freq: int) -> list[list[float]]:
    """``[[step, loss], ...]`` of a ``lerobot-train`` log (empty when the log is missing).

    ``log`` may hold tqdm's carriage-return progress output between the logged lines.
    """
    if not Path(log).exists():
        return []
    text = Path(log).read_text(errors="replace")
    return [[float((i + 1) * log_freq), float(m.group(1))] for i, m in enumerate(_LOSS_LINE.finditer(text))]


def read_last_metrics(log: Path, names: tuple[str, ...]) -> dict[str, float]:
    """``{name: value}`` of the last ``lerobot-train`` logged line that has them (the mean over that
    ``--log_freq`` interval, in the policy's units); names the log never shows are left out."""
    if not Path(log).exists():
        return {}
    lines = [m.group(0) for m in re.finditer(r"\bstep:\S+ smpl:\S+ [^\r\n]*", Path(log).read_text(errors="replace"))]
    out = {}
    for name in names:
        found = [m for m in (re.search(rf"\b{re.escape(name)}:([-+0-9.eE]+)", line) for line in lines) if m]
        if found:
            out[name] = float(found[-1].group(1))
    return out


# tqdm's progress in the log: "| 1500/2081 [28:36<14:48, ..." (steps of this run, elapsed time).
_PROGRESS = re.compile(r"\|\s*(\d+)/\d+ \[(\d+(?::\d+)+)<")
# What cut_log_at_step appends; the seconds are the training time before this point, all segments.
_RESUMED = re.compile(r"\[resumed from step (\d+)(?: after ([0-9.]+) s of training)?\]")


def _clock_s(text: str) -> float:
    """Seconds of a tqdm clock ``mm:ss`` or ``h:mm:ss``."""
    s = 0.0
    for part in text.split(":"):
        s = 60 * s + int(part)
    return s


def segment_seconds(text: str, steps: int) -> float | None:
    """Seconds one ``lerobot-train`` run's tqdm progress in ``text`` shows at its ``steps``-th step (the
    latest count not past it), or None when the log shows no progress."""
    best = None
    for m in _PROGRESS.finditer(text):
        if int(m.group(1)) <= steps:
            best = _clock_s(m.group(2))
    return best


def _last_resume(text: str) -> tuple[int, float, int]:
    """(step, seconds, end) of the last resume marker in a log's text: the step it resumed from, the
    training time before it, where the marker ends; (0, 0.0, 0) without one. A marker written without
    its seconds (older logs) counts its segment from the progress before it."""
    marks = list(_RESUMED.finditer(text))
    if not marks:
        return 0, 0.0, 0
    m = marks[-1]
    if m.group(2) is not None:
        return int(m.group(1)), float(m.group(2)), m.end()
    step_before, s_before, start = _last_resume(text[:m.start()])
    segment = segment_seconds(text[start:m.start()], int(m.group(1)) - step_before) or 0.0
    return int(m.group(1)), s_before + segment, m.end()


def trained_s_before(text: str) -> tuple[int, float]:
    """(step, seconds): the step a log's last resume started from and the training time before it."""
    step, seconds, _ = _last_resume(text)
    return step, seconds


def cut_log_at_step(log: Path, step: int, log_freq: int) -> float:
    """Drop what ``log`` holds after its last loss line at or before ``step`` (the steps a resumed
    training repeats from its checkpoint), so that the lines keep counting ``log_freq`` steps each,
    and mark the cut with the training time up to ``step`` (every earlier segment's tqdm time to its
    checkpoint; the steps after a checkpoint that the interruption lost are not counted). Returns
    those seconds, 0 when the log is missing."""
    log = Path(log)
    if not log.exists():
        return 0.0
    text = log.read_text(errors="replace")
    ends = [m.end() for m in _LOSS_LINE.finditer(text)][: step // log_freq]
    cut = 0
    if ends:
        newline = text.find("\n", ends[-1])
        cut = len(text) if newline < 0 else newline + 1
    kept = text[:cut]
    from_step, before_s, start = _last_resume(kept)
    seconds = before_s + (segment_seconds(kept[start:], step - from_step) or 0.0)
    log.write_text(kept + f"[resumed from step {step} after {seconds:.1f} s of training]\n")
    return seconds


def curve_summary(curve: list[list[float]]) -> dict | None:
    """Where a curve stands when training stops: ``steps`` (last logged), ``start`` (first logged
    loss), ``mid`` (loss at half the steps), ``end`` (mean of the last tenth of the logged points)
    and ``last_fifth_change_pct`` (``end`` against the same number of points ending at 80 % of the
    steps, percent; negative = still falling); ``still_falling`` when that is below
    ``-STILL_FALLING_PCT``. None for fewer than 5 logged points."""
    if len(curve) < 5:
        return None
    steps, loss = np.asarray(curve, dtype=np.float64).T
    k = max(1, len(loss) // 10)
    end = float(loss[-k:].mean())
    i80 = int(np.searchsorted(steps, 0.8 * steps[-1], side="right"))
    before = float(loss[max(0, i80 - k):max(1, i80)].mean())
    change = 100.0 * (end - before) / abs(before) if before else 0.0
    return {
        "steps": int(steps[-1]),
        "start": float(loss[0]),
        "mid": float(loss[int(np.searchsorted(steps, 0.5 * steps[-1]))]),
        "end": end,
        "last_fifth_change_pct": change,
        "still_falling": change < -STILL_FALLING_PCT,
    }


def render_loss_table(curves: list[tuple[str, dict]]) -> list[str]:
    """Markdown lines: one row per (label, :func:`curve_summary`) with its verdict."""
    lines = [
        "Training loss where each budget cuts it off (`lerobot-train`'s logged loss, mean over each logging "
        f"interval; end = mean of the last tenth of the logged points; change = end against the tenth ending at "
        f"80 % of the steps; 'still falling' = more than {STILL_FALLING_PCT:g} % lower over that last fifth):",
        "",
        "| run | steps | first logged loss | loss at half the steps | loss at the end | change over the last fifth | verdict |",
        "|---|---|---|---|---|---|---|",
    ]
    for label, s in curves:
        verdict = "still falling" if s["still_falling"] else "flattened"
        lines.append(f"| {label} | {s['steps']} | {s['start']:.4g} | {s['mid']:.4g} | {s['end']:.4g} | "
                     f"{s['last_fifth_change_pct']:+.1f} % | {verdict} |")
    return lines + [""]


def plot_loss_curves(curves: list[tuple[str, list[list[float]]]], title: str, path: Path) -> Path:
    """``loss_curve.png``: training loss against steps, one line per run, log-scaled loss."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 3.8))
    for label, curve in curves:
        steps, loss = np.asarray(curve, dtype=np.float64).T
        ax.plot(steps, loss, label=label, linewidth=1.2)
    ax.set_yscale("log")
    ax.set_xlabel("optimizer step")
    ax.set_ylabel("training loss (log scale)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    ax.set_title(title, fontsize=9)
    return save_figure(fig, path, dpi=100)


__all__ = ["STILL_FALLING_PCT", "curve_summary", "log_freq_of", "plot_loss_curves", "read_last_metrics", "read_loss_curve",
           "render_loss_table"]
