#!/usr/bin/env python3
"""Where the hand went for the first block, for every episode of `tdp eval --record` (or
of a `tdp sim record` folder): the grasp a stack or bowl episode starts with.

    .venv/bin/python launch_scripts/first_grasp.py runs/eval/NAME/RUN [BLOCK]

BLOCK: the first sub-task's block in /sim/objects (default block1, the green block of
the stack tasks). Independent of the Rust code, like grasp_offsets.py (whose bag reader
and FR3 kinematics it uses). Per episode, in cm and degrees:

- the first close (the fingers' width falls below 7 cm): the TCP against BLOCK (x, y in
  the base frame, and its height above the block's centre), the hand's yaw against the
  block's faces (0-45 deg; 0 = square to them), and which block was nearest the TCP;
- with no close: the TCP's closest approach to BLOCK (sideways, height) and where the
  hand was then.
"""

import glob
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from grasp_offsets import base_from_tcp, nearest, read  # noqa: E402

CLOSING_WIDTH_M = 0.07


def yaw(rotation):
    """The yaw [rad] of a 3x3 rotation's x axis in the base frame."""
    return np.arctan2(rotation[1, 0], rotation[0, 0])


def quat_rotation(q):
    x, y, z, w = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def face_misalignment_deg(a, b):
    """|a - b| folded onto a cube's quarter turns: 0 (square) to 45 degrees."""
    d = np.degrees(a - b) % 90.0
    return min(d, 90.0 - d)


def episode(folder, block):
    bags = glob.glob(os.path.join(folder, "episode", "*.mcap"))  # tdp eval --record
    if not bags:  # tdp sim record: episode_NNNN/ + episode_NNNN.sim.mcap
        bags = glob.glob(os.path.join(folder, "*.mcap")) + [folder + ".sim.mcap"]
    m = read(bags, ["/sim/objects", "/franka/joint_states", "/franka_gripper/joint_states"])
    arm = [(t, list(j.position)[:7]) for t, j in m["/franka/joint_states"]]
    arm_t = [t for t, _ in arm]
    width = [(t, sum(j.position)) for t, j in m["/franka_gripper/joint_states"]]
    objects = []
    for t, tf in m["/sim/objects"]:
        o = {}
        for x in tf.transforms:
            p, r = x.transform.translation, x.transform.rotation
            o[x.child_frame_id] = (np.array([p.x, p.y, p.z]), quat_rotation([r.x, r.y, r.z, r.w]))
        objects.append((t, o))
    if not objects or not arm:
        return {"episode": os.path.basename(folder), "note": "no /sim/objects or joint states"}
    objects_t = [t for t, _ in objects]
    blocks = sorted(k for k in objects[0][1] if k.startswith("block"))
    if block not in objects[0][1]:
        sys.exit(f"{folder}: no {block} in /sim/objects (there are {', '.join(blocks)})")
    row = {"episode": os.path.basename(folder)}
    close = next((t for t, w in width if w < CLOSING_WIDTH_M), None)
    if close is not None:
        o = nearest(objects, objects_t, close)
        tcp = base_from_tcp(nearest(arm, arm_t, close))
        p, r = o[block]
        row["closed"] = True
        row["tcp_block"] = tcp[:3, 3] - p
        row["yaw_deg"] = face_misalignment_deg(yaw(tcp[:3, :3]), yaw(r))
        row["nearest"] = min(blocks, key=lambda b: np.linalg.norm(tcp[:3, 3] - o[b][0]))
        return row
    # No close: the closest approach to the block (objects at 10 Hz are enough).
    best = None
    for t, o in objects:
        tcp = base_from_tcp(nearest(arm, arm_t, t))
        d = tcp[:3, 3] - o[block][0]
        if best is None or np.hypot(d[0], d[1]) < np.hypot(best[0][0], best[0][1]):
            best = (d, face_misalignment_deg(yaw(tcp[:3, :3]), yaw(o[block][1])))
    row["closed"] = False
    row["tcp_block"], row["yaw_deg"] = best
    return row


def main():
    if len(sys.argv) not in (2, 3):
        sys.exit(__doc__)
    root = sys.argv[1]
    block = sys.argv[2] if len(sys.argv) == 3 else "block1"
    folders = sorted(d for d in glob.glob(os.path.join(root, "episode_*")) if os.path.isdir(d))
    if not folders:
        sys.exit(f"{root}: no episode_* folders (record them with tdp eval --record)")
    rows = [episode(d, block) for d in folders]
    print(f"| episode | closed | TCP - {block} x, y, z [cm] | hand yaw to its faces [deg] "
          "| nearest block at the close |")
    print("|---|---|---|---|---|")
    for r in rows:
        if "note" in r:
            print(f"| {r['episode']} | {r['note']} | | | |")
            continue
        d = 100 * r["tcp_block"]
        print(f"| {r['episode']} | {'yes' if r['closed'] else 'no (closest approach)'} "
              f"| {d[0]:+.1f}, {d[1]:+.1f}, {d[2]:+.1f} | {r['yaw_deg']:.0f} "
              f"| {r.get('nearest', '')} |")
    closed = [r for r in rows if r.get("closed")]
    if closed:
        side = [100 * np.hypot(*r["tcp_block"][:2]) for r in closed]
        print(f"closed: {len(closed)} of {len(rows)}; at the close the TCP was a median "
              f"{np.median(side):.1f} cm beside {block} and "
              f"{100 * np.median([r['tcp_block'][2] for r in closed]):+.1f} cm above its "
              f"centre, the hand {np.median([r['yaw_deg'] for r in closed]):.0f} deg off its "
              f"faces; nearest another block: {sum(r['nearest'] != block for r in closed)}")
    never = [r for r in rows if r.get("closed") is False]
    if never:
        print(f"never closed: {len(never)}; closest approach a median "
              f"{100 * np.median([np.hypot(*r['tcp_block'][:2]) for r in never]):.1f} cm "
              f"beside, {100 * np.median([r['tcp_block'][2] for r in never]):+.1f} cm above")


if __name__ == "__main__":
    main()
