#!/usr/bin/env python3
"""Success by where the first block lies. Per run of one or more `tdp eval` folders, the
episodes split three ways:

- side: the first pick's x (base frame, along the table away from the robot) against the
  first place's: the block nearer the robot than where it goes, or beyond it;
- face: the first pick's distance to the nearest face of its voxel cell across the table
  (x or y; the grid of config/tdp_cpu.yaml's dataset.workspace, read here by a regex):
  within FACE_CM (default 2) of a face, where a path's last cell is a near thing, or
  further inside its cell;
- reach: the first pick's x in bands (REACH_M, default 0.46,0.54,0.62 m: about the
  quarters of the test scenes), the far band being where the arm reaches furthest.

The scenes come from a `tdp sim record` of the same seeds (its ground truth: the first
two /sim/expert/path messages of each episode_NNNN.sim.mcap end at the pick and the
place), so nothing here shares code with the evaluation.

    tdp sim record --task stack1 --episodes 50 --seed 100000 --out /tmp/scenes
    .venv/bin/python launch_scripts/scene_breakdown.py [--face-cm 2] [--reach-m 0.46,0.54,0.62] /tmp/scenes runs/eval/A [runs/eval/B ...]

Per run and split: complete k/n with its 95 % Wilson interval, and how many timed out in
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


def workspace(config_path):
    """(min_m, max_m, dims) of a tdp config's dataset.workspace."""
    text = open(config_path).read()
    block = text[text.index("  workspace:"):]

    def numbers(key):
        line = re.search(rf"^\s+{key}: \[([^\]]*)\]", block, re.M).group(1)
        return [float(v) for v in line.split(",")]

    return numbers("min_m"), numbers("max_m"), numbers("dims")


def face_distance_m(p, grid):
    """The distance of p to the nearest cell face across the table (x or y)."""
    lo, hi, dims = grid
    out = []
    for axis, v in ((0, p.x), (1, p.y)):
        edge = (hi[axis] - lo[axis]) / dims[axis]
        f = ((v - lo[axis]) / edge) % 1.0
        out.append(min(f, 1.0 - f) * edge)
    return min(out)


def scenes(folder):
    """seed -> (pick, place) positions from the recording's expert paths."""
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
            out[int(seed)] = (paths[0], paths[1])
    return out


def main(argv):
    args = argv[1:]
    face_cm = 2.0
    reach_m = [0.46, 0.54, 0.62]
    while args[:1] in (["--face-cm"], ["--reach-m"]):
        if args[0] == "--face-cm":
            face_cm = float(args[1])
        else:
            reach_m = sorted(float(v) for v in args[1].split(","))
        args = args[2:]
    if len(args) < 2:
        sys.exit(__doc__)
    here = os.path.dirname(os.path.abspath(__file__))
    grid = workspace(os.path.join(here, "..", "config", "tdp_cpu.yaml"))
    where = scenes(args[0])
    near_face = f"within {face_cm:g} cm of a cell face"
    inside = f"{face_cm:g} cm or more inside its cell"
    edges = [f"{v:.2f}" for v in reach_m]
    bands = [f"x < {edges[0]} m"]
    bands += [f"x {a}-{b} m" for a, b in zip(edges, edges[1:])]
    bands += [f"x >= {edges[-1]} m"]

    def band(pick, place):
        return bands[sum(pick.x >= v for v in reach_m)]

    splits = {
        "side": (
            lambda pick, place: "nearer the robot" if pick.x < place.x else "beyond the place",
            ("nearer the robot", "beyond the place"),
        ),
        "face": (
            lambda pick, place: near_face if face_distance_m(pick, grid) < face_cm / 100 else inside,
            (near_face, inside),
        ),
        "reach": (band, tuple(bands)),
    }
    print("| run | split | pick | scenes | complete | timed out in the first sub-task |")
    print("|---|---|---|---|---|---|")
    for folder in args[1:]:
        results = json.load(open(os.path.join(folder, "results.json")))
        by_run = {}
        for e in results["episodes"]:
            if e["seed"] not in where:
                sys.exit(f"{folder}: seed {e['seed']} is not in {args[0]}: record its seeds")
            pick, place = where[e["seed"]]
            first = e["subtasks"][0]["label"] if e["subtasks"] else ""
            cause = e.get("cause") or ""
            timeout = not e["success"] and "timed out" in cause and f"in {first}" in cause
            for split, (of, _) in splits.items():
                cell = by_run.setdefault(e["run"], {}).setdefault(of(pick, place), [0, 0, 0])
                cell[0] += 1
                cell[1] += e["success"]
                cell[2] += timeout
        for run, groups in by_run.items():
            for split, (_, names) in splits.items():
                for name in names:
                    n, k, t = groups.get(name, [0, 0, 0])
                    lo, hi = wilson(k, n)
                    rate = k / n if n else 0.0
                    interval = f"{k}/{n} = {rate:.2f} [{lo:.2f}, {hi:.2f}]"
                    print(f"| {run} | {split} | {name} | {n} | {interval} | {t} |")


if __name__ == "__main__":
    main(sys.argv)
