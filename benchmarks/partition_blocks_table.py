#!/usr/bin/env python3
"""The block-count table from run records (see partition_blocks.sh).

Usage: partition_blocks_table.py PRESET SPLIT COARSE LABEL=RECORD.json ...
       [baseline-LABEL=METRICS.json ...]
(SPLIT describes how refine iterations were set, e.g. "40 per view"; a
baseline is the one-block model's metrics.json scored over LABEL's plan,
the seam band/away of the same pixels without a partition.)
Per configuration: refined blocks, their training views and refine
iterations (from each block's train_stats.json), merged test PSNR, seam band vs away
PSNR, mesh F1 and F1 / oracle F1, elapsed wall time of the configuration's run (its own
stages partition → report; the prefix is cached) and the summed refine job
time, and
the peak RSS of the block processes (max and mean over refine jobs).
"""
import json
import sys
from datetime import datetime
from pathlib import Path

OWN = {"partition", "refine", "merge", "mesh", "metrics", "report"}


def fmt(v, digits=2):
    return "—" if v is None else f"{v:.{digits}f}"


def span(values):
    """'—', 'v' or 'min–max' of a list of integers."""
    if not values:
        return "—"
    lo, hi = min(values), max(values)
    return str(lo) if lo == hi else f"{lo}–{hi}"


def main():
    preset, split, coarse = sys.argv[1:4]
    rows = []
    baselines = {}
    configs = []
    for arg in sys.argv[4:]:
        label, path = arg.split("=", 1)
        if label.startswith("baseline-"):
            seams = json.loads(Path(path).read_text()).get("seams") or {}
            baselines[label[len("baseline-"):]] = seams
        else:
            configs.append((label, path))
    for label, path in configs:
        base = baselines.get(label, {})
        rec = json.loads(Path(path).read_text())
        jobs = rec["jobs"]
        own = [j for j in jobs if j["stage"] in OWN and j["state"] == "executed"]
        refine = [j for j in own if j["stage"] == "refine"]
        metrics_job = next(j for j in jobs if j["stage"] == "metrics")
        m = json.loads((Path(metrics_job["artifact"]) / "metrics.json").read_text())
        seams = m.get("seams") or {}
        rss = [j["peak_rss_kib"] / 1024 for j in refine if j.get("peak_rss_kib")]
        stats = [
            json.loads((Path(j["artifact"]) / "train_stats.json").read_text())
            for j in refine
        ]
        views_cell = span([s["train_views"] for s in stats])
        its_cell = span([s["iterations"] for s in stats])
        elapsed = (rec.get("finished_unix") or 0) - rec["started_unix"]
        rows.append(
            "| {} | {} | {} | {} | {} | {} | {} / {} | {} / {} | {} | {} | {} | {} | {} / {} | {} |".format(
                label,
                len(refine),
                views_cell,
                its_cell,
                fmt(m.get("psnr")),
                fmt(m.get("ssim"), 3),
                fmt(seams.get("psnr_band")),
                fmt(seams.get("psnr_away")),
                fmt(base.get("psnr_band")),
                fmt(base.get("psnr_away")),
                fmt(m.get("f1"), 3),
                fmt(m.get("f1_over_oracle"), 3),
                fmt(elapsed, 0),
                fmt(sum(j["wall_s"] for j in refine), 0),
                fmt(max(rss) if rss else None, 0),
                fmt(sum(rss) / len(rss) if rss else None, 0),
                m.get("num_gaussians"),
            )
        )
    print(
        f"Synthetic `{preset}` city, {coarse} coarse iterations, refine iterations {split}, "
        f"generated {datetime.now():%Y-%m-%d %H:%M}.\n"
    )
    print(
        "| blocks | refined | training views per block | refine iterations per block | test PSNR | SSIM | seam PSNR band / away | same pixels, 1x1 model | F1 | F1 / oracle | stage wall s "
        "(partition→report, elapsed) | refine wall s (summed) | block peak RSS MiB max / mean | #GS |"
    )
    print("| --- |" + " ---: |" * 13)
    print("\n".join(rows))


if __name__ == "__main__":
    main()
