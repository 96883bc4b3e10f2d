#!/usr/bin/env python3
"""The trainer benchmark table (see train_bench.sh).

Usage: train_table.py WHICH MODEL_DIR METRICS_DIR
From the coarse model artifact's train_stats.json (#Gaussians, views) and
timings.json (wall time, iterations/s, peak RSS), and the metrics stage's
metrics.json (held-out PSNR/SSIM/LPIPS per view and mean).
"""
import json
import sys
from pathlib import Path


def fmt(v, digits=2):
    return "—" if v is None else f"{v:.{digits}f}"


def main():
    which, model, metrics = sys.argv[1:4]
    stats = json.loads((Path(model) / "train_stats.json").read_text())
    timings = json.loads((Path(model) / "timings.json").read_text())
    m = json.loads((Path(metrics) / "metrics.json").read_text())
    print(f"### Trainer benchmark: {which}\n")
    print("| view | PSNR (dB) | SSIM | LPIPS |")
    print("| --- | --- | --- | --- |")
    for v in m["views"]:
        print(f"| {v['name']} | {fmt(v['psnr'])} | {fmt(v['ssim'], 3)} | {fmt(v['lpips'], 3)} |")
    print(f"| **mean** | **{fmt(m['psnr'])}** | **{fmt(m['ssim'], 3)}** | **{fmt(m['lpips'], 3)}** |\n")
    rss = timings.get("peak_rss_bytes")
    print("| iterations | train views | #Gaussians | wall (min) | it/s | peak RSS (GB) |")
    print("| --- | --- | --- | --- | --- | --- |")
    print(
        "| {} | {} | {:,} | {} | {} | {} |".format(
            stats["iterations"],
            stats["train_views"],
            stats["final_gaussians"],
            fmt(timings["wall_time_s"] / 60, 1),
            fmt(timings["iterations_per_s"], 1),
            fmt(rss / 1e9 if rss else None, 2),
        )
    )


if __name__ == "__main__":
    main()
