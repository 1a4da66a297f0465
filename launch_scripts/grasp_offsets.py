#!/usr/bin/env python3
"""Where the carried block sat in the hand, and where hand and block were at the release,
for every episode of `tdp eval --record` (or of a `tdp sim record` folder).

    .venv/bin/python launch_scripts/grasp_offsets.py runs/eval/NAME/RUN

Independent of the Rust code on purpose: the bags are read with the `mcap` package and
the TCP comes from the recorded /franka/joint_states through the FR3's published
modified-DH kinematics written out here. Per episode it prints, in cm:

- in-hand: the lifted block's centre against the TCP in the TCP frame (median while the
  block's centre is above 8 cm), x = along the fingers' free axis, y = across it;
- at release (the first /sim/objects frame after the fingers open 5 mm past their
  closed width): TCP - target and block - target in the base frame (x, y), the target
  being the block below (stack tasks: block0 for block1).

Then the medians, and how the hand answers the grasp's offset: the slope of TCP - target
(x) against the in-hand offset (x) over the episodes over the releases within 8 cm of the
target (-1: the hand moves so that the block, not the hand, lands on the target; 0: the
hand ignores where the block sits).
"""

import bisect
import glob
import os
import sys

import numpy as np
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

# FR3 = Panda, modified DH (Craig): (a, d, alpha) per joint, then the flange.
DH = [
    (0.0, 0.333, 0.0),
    (0.0, 0.0, -np.pi / 2),
    (0.0, 0.316, np.pi / 2),
    (0.0825, 0.0, np.pi / 2),
    (-0.0825, 0.384, -np.pi / 2),
    (0.0, 0.0, np.pi / 2),
    (0.088, 0.0, np.pi / 2),
    (0.0, 0.107, 0.0),
]
HAND_TCP_M = 0.1034


def rot_x(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])


def rot_z(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def trans(x, y, z):
    m = np.eye(4)
    m[:3, 3] = [x, y, z]
    return m


def base_from_tcp(q):
    t = np.eye(4)
    for j, (a, d, alpha) in enumerate(DH):
        t = t @ rot_x(alpha) @ trans(a, 0, 0) @ rot_z(q[j] if j < 7 else 0.0) @ trans(0, 0, d)
    return t @ rot_z(-np.pi / 4) @ trans(0, 0, HAND_TCP_M)


def read(paths, topics):
    out = {t: [] for t in topics}
    for path in paths:
        with open(path, "rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            for _, channel, raw, msg in reader.iter_decoded_messages(topics=topics):
                out[channel.topic].append((raw.log_time, msg))
    for v in out.values():
        v.sort(key=lambda m: m[0])
    return out


def nearest(series, times, t):
    """The value of `series` (time-sorted, its times in `times`) at or just after t."""
    i = bisect.bisect_left(times, t)
    return series[min(i, len(series) - 1)][1]


def episode(folder, moved="block1", below="block0"):
    bags = glob.glob(os.path.join(folder, "episode", "*.mcap"))  # tdp eval --record
    if not bags:  # tdp sim record: episode_NNNN/ + episode_NNNN.sim.mcap
        bags = glob.glob(os.path.join(folder, "*.mcap")) + [folder + ".sim.mcap"]
    m = read(bags, ["/sim/objects", "/franka/joint_states", "/franka_gripper/joint_states"])
    arm = [(t, list(j.position)[:7]) for t, j in m["/franka/joint_states"]]
    width = [(t, sum(j.position)) for t, j in m["/franka_gripper/joint_states"]]
    objects = [
        (t, {x.child_frame_id: np.array([x.transform.translation.x, x.transform.translation.y,
                                         x.transform.translation.z]) for x in tf.transforms})
        for t, tf in m["/sim/objects"]
    ]
    arm_t = [t for t, _ in arm]
    objects_t = [t for t, _ in objects]
    in_hand = []
    for t, o in objects:
        if o[moved][2] > 0.08:
            tcp = base_from_tcp(nearest(arm, arm_t, t))
            in_hand.append(tcp[:3, :3].T @ (o[moved] - tcp[:3, 3]))
    release = None
    closed = None
    for t, w in width:
        if closed is None and w < 0.07:
            closed = w
        if closed is not None:
            closed = min(closed, w)
            if w > closed + 0.005:
                release = t
                break
    row = {"episode": os.path.basename(folder)}
    if in_hand:
        row["in_hand"] = np.median(np.array(in_hand), axis=0)[:2]
    if release is not None:
        o = nearest(objects, objects_t, release)
        tcp = base_from_tcp(nearest(arm, arm_t, release))[:3, 3]
        row["tcp_target"] = (tcp - o[below])[:2]
        row["block_target"] = (o[moved] - o[below])[:2]
    return row


def cm(v):
    return "" if v is None else f"{100 * v[0]:+.1f}, {100 * v[1]:+.1f}"


def main():
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    root = sys.argv[1]
    folders = sorted(
        d for d in glob.glob(os.path.join(root, "episode_*")) if os.path.isdir(d)
    )
    if not folders:
        sys.exit(f"{root}: no episode_* folders (record them with tdp eval --record)")
    rows = [episode(d) for d in folders]
    print("| episode | in hand x, y [cm] | TCP - target at release x, y | block - target x, y |")
    print("|---|---|---|---|")
    for r in rows:
        print(f"| {r['episode']} | {cm(r.get('in_hand'))} | {cm(r.get('tcp_target'))} "
              f"| {cm(r.get('block_target'))} |")
    for key, what in [("in_hand", "in hand"), ("tcp_target", "TCP - target"),
                      ("block_target", "block - target")]:
        v = np.array([r[key] for r in rows if key in r])
        if len(v):
            print(f"{what}: median |x| {100 * np.median(abs(v[:, 0])):.1f} cm, "
                  f"median |y| {100 * np.median(abs(v[:, 1])):.1f} cm, "
                  f"mean x {100 * v[:, 0].mean():+.1f} cm ({len(v)} episodes)")
    # Releases over the target only (within 8 cm): one near the pick says nothing about it.
    both = [r for r in rows if "in_hand" in r and "tcp_target" in r
            and np.hypot(*r["tcp_target"]) < 0.08]
    if len(both) >= 3:
        x = np.array([r["in_hand"][0] for r in both])
        t = np.array([r["tcp_target"][0] for r in both])
        slope = np.polyfit(x, t, 1)[0]
        print(f"the hand against the grasp's offset: TCP - target (x) = {slope:+.2f} x in-hand "
              f"offset (x) + c, correlation {np.corrcoef(x, t)[0, 1]:+.2f} ({len(both)} episodes)")


if __name__ == "__main__":
    main()
