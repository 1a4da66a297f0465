#!/usr/bin/env python3
"""Does the oracle give a TDP the voxel paths it trained on? Per sub-task of a `tdp sim
record` folder: the training path (the executed TCP path, voxelised by training, as
`tdp dataset inspect` prints it) against the oracle's (the expert's waypoints recorded on
/sim/expert/path in episode_NNNN.sim.mcap, joined by lines and voxelised here, on the
grid of config/tdp_cpu.yaml, as vlm_planner's oracle mode does).

    .venv/bin/python launch_scripts/oracle_paths.py DATA [--without-start] [--tdp target/release/tdp]

--without-start drops each later sub-task's first waypoint (where the gripper is): the
paths the oracle gave before session 21, which began at the lift above the gripper.
Recordings from before session 21 hold the previous sub-task's path on /sim/expert/path
for every sub-task after the first: record the folder again to compare.
"""

import argparse
import glob
import math
import os
import re
import subprocess

from mcap_ros2.reader import read_ros2_messages

# config/tdp_cpu.yaml's dataset.workspace: rows along x, columns along -y, levels along z.
LO, HI, DIMS = (0.2, -0.3, 0.0), (0.8, 0.3, 0.5), (6, 6, 6)


# A path enters the next cell only this share of an edge past the face (the FR3's start
# pose rests on the face y = 0): tdp_geometry::ENTRY_MARGIN_OF_EDGE.
MARGIN = 0.1


def position_in_cells(p):
    """The point along (row, column, level) in cell edges, clamped onto the box."""
    f = [
        (p[0] - LO[0]) / (HI[0] - LO[0]),
        (HI[1] - p[1]) / (HI[1] - LO[1]),
        (p[2] - LO[2]) / (HI[2] - LO[2]),
    ]
    return [min(max(x, 0.0), 1.0) * n for x, n in zip(f, DIMS)]


def cell(p):
    i, j, k = (min(int(x), n - 1) for x, n in zip(position_in_cells(p), DIMS))
    return (i, j, k)


def cell_name(c):
    i, j, k = c
    return f"{chr(ord('a') + j)}{i + 1}/{k}"


def polyline_cells(waypoints):
    """The cells lines between the waypoints enter, sampled at a quarter cell."""
    step = min((HI[a] - LO[a]) / DIMS[a] for a in range(3)) / 4
    points = []
    for a, b in zip(waypoints, waypoints[1:]):
        d = [b[t] - a[t] for t in range(3)]
        n = max(1, math.ceil(math.sqrt(sum(x * x for x in d)) / step))
        points += [[a[t] + d[t] * s / n for t in range(3)] for s in range(n)]
    points += waypoints[-1:]
    cells = []
    for p in points:
        c = cell(p)
        near_last = cells and all(
            -MARGIN <= x - at <= 1 + MARGIN for x, at in zip(position_in_cells(p), cells[-1])
        )
        if not cells or (cells[-1] != c and not near_last):
            cells.append(c)
    return [cell_name(c) for c in cells]


def training_paths(tdp, data):
    out = subprocess.run(
        [tdp, "dataset", "inspect", data], capture_output=True, text=True, check=True
    ).stdout
    paths, episode = {}, None
    for line in out.splitlines():
        m = re.match(r"\[\d+\] (episode_\d+)", line)
        if m:
            episode = m.group(1)
            continue
        m = re.match(r"\s+sub-task (\d+):.*voxels: (.*)", line)
        if m and episode:
            paths[(episode, int(m.group(1)))] = m.group(2).split()
    return paths


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("data")
    ap.add_argument("--without-start", action="store_true")
    ap.add_argument("--tdp", default="target/release/tdp")
    a = ap.parse_args()
    trained = training_paths(a.tdp, a.data)
    total = identical = first_same = last_same = 0
    for f in sorted(glob.glob(os.path.join(a.data, "episode_*.sim.mcap"))):
        episode = os.path.basename(f).split(".")[0]
        recorded = read_ros2_messages(f, topics=["/sim/expert/path"])
        for s, m in enumerate(recorded):
            if (episode, s) not in trained:
                continue
            w = [[q.position.x, q.position.y, q.position.z] for q in m.ros_msg.poses]
            if a.without_start and s > 0 and len(w) > 1:
                w = w[1:]
            oracle, train = polyline_cells(w), trained[(episode, s)]
            total += 1
            identical += oracle == train
            first_same += oracle[0] == train[0]
            last_same += oracle[-1] == train[-1]
            if oracle != train:
                print(f"{episode} sub-task {s}: oracle {' '.join(oracle)} | trained {' '.join(train)}")
    print(
        f"{total} sub-tasks: the oracle's path is the training path in {identical}, "
        f"starts in its cell in {first_same}, ends in its cell in {last_same}"
    )


if __name__ == "__main__":
    main()
