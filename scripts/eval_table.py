#!/usr/bin/env python3
"""Prints the networks and the dynamical systems side by side from the `summary.json` files
`make eval` writes (out/eval/TASK/ for the networks, TASK_ds/ for the GMR set, corridor_ds_rl/
for the corridor system improved by reinforcement learning), as a Markdown table.

Usage: scripts/eval_table.py [OUT_EVAL_DIR]   (default out/eval)

A run that is missing prints as "-". Homing's final αg and βg (absolute values, degrees) are
given as summary.json has them (mean over every episode) and, in brackets, over the episodes
that succeeded: an episode that never arrived has no final error in the behavior's sense.
"""
import json
import os
import sys

COLUMNS = [("networks", ""), ("dynamical systems (GMR)", "_ds"), ("GMR improved by RL", "_ds_rl")]
TASKS = ["corridor", "avoid", "homing", "course"]


def load(folder):
    path = os.path.join(folder, "summary.json")
    if not os.path.exists(path):
        return None
    with open(path) as f:
        return json.load(f)


def mean_over_successes(s, key):
    values = [abs(r[key]) for r in s["results"] if r["success"] and r.get(key) is not None]
    return sum(values) / len(values) if values else float("nan")


def cell(task, s):
    if s is None:
        return "-"
    parts = [f"{100 * s['success_rate']:.1f} %", f"{s['collisions']} contacts"]
    if task == "avoid":
        parts.append(f"longest stall {s['longest_stall_s']:.0f} s")
        if s.get("coverage_mean") is not None:
            parts.append(f"coverage {100 * s['coverage_mean']:.0f} %")
    if task == "corridor" and s.get("final_offset_m"):
        parts.append(f"offset {s['final_offset_m']['mean']:.3f} m")
    if task in ("homing", "course") and s.get("final_goal_heading_err_deg"):
        parts.append(f"heading {s['final_goal_heading_err_deg']['mean']:.2f}°")
    if task == "homing" and s.get("final_beta_g_deg"):
        for key, name in (("final_alpha_g_deg", "αg"), ("final_beta_g_deg", "βg")):
            parts.append(f"{name} {s[key]['mean']:.2f}° ({mean_over_successes(s, key):.2f}°)")
    return ", ".join(parts)


def main():
    root = sys.argv[1] if len(sys.argv) > 1 else "out/eval"
    print("| task | " + " | ".join(name for name, _ in COLUMNS) + " |")
    print("|---" * (len(COLUMNS) + 1) + "|")
    for task in TASKS:
        cells = [cell(task, load(os.path.join(root, task + suffix))) for _, suffix in COLUMNS]
        if all(c == "-" for c in cells):
            continue
        print(f"| {task} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
