"""The benchmark's result as a plain-text table."""

from __future__ import annotations


def format_report(r: dict) -> str:
    """A plain-text table of the main numbers."""
    lines = [
        f"device: {r['device']}",
        f"preset {r['preset']}: {r['points']} points, batch {r['batch']}, {r['reps']} reps "
        f"(median, min); load average at start {r.get('load_average')}",
        f"matmul fp32: best {r['matmul_gflops_best']:.0f} GFLOP/s (median {r['matmul_gflops']:.0f} "
        f"of {len(r['matmul_samples'])} samples); "
        f"memory copy: {r['membw_gbs']:.1f} GB/s (best {r['membw_gbs_best']:.1f})",
    ]
    if r.get("bf16"):
        lines.append(
            f"matmul bf16: best {r['matmul_gflops_bf16_best']:.0f} GFLOP/s (median "
            f"{r['matmul_gflops_bf16']:.0f}), the floor of this bf16-autocast run"
        )
    lines += [
        "",
        f"{'training step':<14}{'median s':>10}{'min s':>9}{'GFLOP':>9}{'floor s':>9}{'x floor':>9}"
        f"{'x at median':>13}",
    ]
    for v, t in r["train_step_s"].items():
        lines.append(
            f"{v:<14}{t:>10.2f}{r['train_step_min_s'][v]:>9.2f}{r['train_flops'][v] / 1e9:>9.1f}"
            f"{r['train_floor_s'][v]:>9.2f}{r['train_floor_ratio'][v]:>9.2f}"
            f"{r['train_floor_ratio_at_median_rate'][v]:>13.2f}"
        )
    lines.append(f"meta / f3d: {r['meta_over_f3d']:.2f}")
    if "naive_over_f3d" in r:
        lines.append(f"naive / f3d: {r['naive_over_f3d']:.2f}")
    lines.append("")
    lines.append(f"{'step shares':<14}{'sampling':>10}{'search':>9}{'grouping':>10}{'profiled s':>12}")
    for v, s in r["step_shares"].items():
        lines.append(
            f"{v:<14}{s['sampling']:>10.1%}{s['neighbour_search']:>9.1%}{s['grouping']:>10.1%}"
            f"{s['step_s_profiled']:>12.2f}"
        )
    lines.append("")
    key = f"infer_{r['points']}_by_model_s"
    lines.append(
        f"inference at {r['points']} points, batch 1: "
        + ", ".join(f"{v} {t * 1000:.0f} ms" for v, t in r[key].items())
    )
    if r.get("infer_16384_s") is not None:
        lines.append(
            f"inference at 16384 points (KITTI geometry {r['kitti_geometry']}), meta: "
            f"{r['infer_16384_s']:.2f} s, peak memory {r['infer_16384_peak_mb']:.0f} MB "
            f"(before the forward {r['infer_16384_rss_before_mb']:.0f} MB), "
            f"{r['infer_16384_flops'] / 1e9:.1f} GFLOP"
        )
    lines.append(
        "FLOPs per step (train / infer, GFLOP): "
        + ", ".join(
            f"{p} {f['train'] / 1e9:.2f} / {f['infer'] / 1e9:.2f}" for p, f in r["preset_flops"].items()
        )
    )
    if "throughput" in r:
        tp = r["throughput"]
        lines.append(
            f"training throughput at '{tp['preset']}' (batch {tp['batch']}): "
            + ", ".join(f"{v} {x:.1f} pairs/s" for v, x in tp["pairs_per_s"].items())
        )
    if "cpu_train_floor_ratio" in r:
        lines.append(
            "cpu-preset training step x its FLOP floor: "
            + ", ".join(f"{v} {x:.2f}" for v, x in r["cpu_train_floor_ratio"].items())
        )
    return "\n".join(lines)
