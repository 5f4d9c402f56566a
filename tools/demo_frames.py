"""A strip of one episode's camera frames from a UMI dataset.zarr.zip, evenly spaced, as a PNG.

    .venv/bin/python tools/demo_frames.py DATASET -o frames.png [--episode 0] [--frames 6] [--key camera0_rgb]

For looking at a dataset before training on it (docs/results/policy/demo_toss_frames.png was made with it).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

from umi_traj.replay_buffer import ReplayBufferError, episode_bounds, open_replay_buffer


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("dataset", type=Path)
    p.add_argument("-o", "--out", type=Path, required=True)
    p.add_argument("--episode", type=int, default=0)
    p.add_argument("--frames", type=int, default=6)
    p.add_argument("--key", default="camera0_rgb")
    args = p.parse_args()
    try:
        with open_replay_buffer(args.dataset) as root:
            bounds = episode_bounds(root, args.dataset)
            if not 0 <= args.episode < len(bounds):
                sys.exit(f"--episode {args.episode}: the dataset has episodes 0-{len(bounds) - 1}")
            if args.key not in root["data"]:
                sys.exit(f"{args.dataset} has no data/{args.key} (it has: {', '.join(root['data'].array_keys())})")
            lo, hi = bounds[args.episode]
            idx = np.linspace(lo, hi - 1, max(1, args.frames)).round().astype(int)
            frames = root["data"][args.key].get_orthogonal_selection((idx,))
    except ReplayBufferError as exc:
        sys.exit(str(exc))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(args.out), cv2.cvtColor(np.concatenate(list(frames), axis=1), cv2.COLOR_RGB2BGR))
    print(f"wrote {args.out}: frames {', '.join(str(i - lo) for i in idx)} of episode {args.episode}")


if __name__ == "__main__":
    main()
