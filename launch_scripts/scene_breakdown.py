#!/usr/bin/env python3
"""Success by where the first block lies. Per run of one or more `tdp eval` folders, the
episodes split by the first pick's x (base frame, along the table away from the robot)
against the first place's: the block nearer the robot than where it goes, or beyond it.
The scenes come from a `tdp sim record` of the same seeds (its ground truth: the first
two /sim/expert/path messages of each episode_NNNN.sim.mcap end at the pick and the
place), so nothing here shares code with the evaluation.

    tdp sim record --task stack1 --episodes 50 --seed 100000 --out /tmp/scenes
    .venv/bin/python launch_scripts/scene_breakdown.py /tmp/scenes runs/eval/A [runs/eval/B ...]

Per run and side: complete k/n with its 95 % Wilson interval, and how many timed out in
the first sub-task (a hand that never closed on the block).
"""

import json
import math
import os
import re
import sys

from mcap_ros2.reader import read_ros2_messages


def wilson(k, n, z=1.959963984540054):
    if n == 0:
        return 0.0, 1.0
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return centre - half, centre + half


def scenes(folder):
    """seed -> (pick x, place x) from the recording's expert paths."""
    summary = open(os.path.join(folder, "summary.yaml")).read()
    out = {}
    episodes = summary.split("results:", 1)[1]
    for seed, bag in re.findall(r"seed: (\d+)\n(?:.*\n)*?\s+bag: (\S+)", episodes):
        paths = []
        bag_path = os.path.join(folder, bag + ".sim.mcap")
        for m in read_ros2_messages(bag_path, topics=["/sim/expert/path"]):
            paths.append(m.ros_msg.poses[-1].position)
            if len(paths) == 2:
                break
        if len(paths) == 2:
            out[int(seed)] = (paths[0].x, paths[1].x)
    return out


def main(argv):
    if len(argv) < 3:
        sys.exit(__doc__)
    where = scenes(argv[1])
    print("| run | side | scenes | complete | timed out in the first sub-task |")
    print("|---|---|---|---|---|")
    for folder in argv[2:]:
        results = json.load(open(os.path.join(folder, "results.json")))
        by_run = {}
        for e in results["episodes"]:
            if e["seed"] not in where:
                sys.exit(f"{folder}: seed {e['seed']} is not in {argv[1]}: record its seeds")
            pick_x, place_x = where[e["seed"]]
            side = "nearer the robot" if pick_x < place_x else "beyond the place"
            first = e["subtasks"][0]["label"] if e["subtasks"] else ""
            cause = e.get("cause") or ""
            timeout = not e["success"] and "timed out" in cause and f"in {first}" in cause
            cell = by_run.setdefault(e["run"], {}).setdefault(side, [0, 0, 0])
            cell[0] += 1
            cell[1] += e["success"]
            cell[2] += timeout
        for run, sides in by_run.items():
            for side in ("nearer the robot", "beyond the place"):
                n, k, t = sides.get(side, [0, 0, 0])
                lo, hi = wilson(k, n)
                rate = k / n if n else 0.0
                interval = f"{k}/{n} = {rate:.2f} [{lo:.2f}, {hi:.2f}]"
                print(f"| {run} | {side} | {n} | {interval} | {t} |")


if __name__ == "__main__":
    main(sys.argv)
