"""End-effector (TCP) trajectories for training and evaluating the whole-body controller.

- ``trajset``: the trajectory-set file (``.npz``, ragged arrays, no pickle), validation, interpolation;
  ``packed``: the same as padded torch tensors for batched lookup in the training env (torch imported there only).
- ``motion`` + ``generators``: human-like manipulation motions (toss, pick, push, reorient) from minimum-jerk
  pieces, and the official random-trajectory ablation.
- ``importers``: the official UMI-on-Legs pickle and UMI's dataset.zarr.zip.
- ``analysis``: per-kind numbers and plots (``umi traj stats`` / ``umi traj show``).

docs/trajectories.md describes the format field by field.
"""

from umi_traj.trajset import (
    DEFAULT_RATE_HZ,
    FORMAT_NAME,
    FORMAT_VERSION,
    PoseSample,
    Trajectory,
    TrajectoryFormatError,
    TrajectorySet,
)

__all__ = [
    "DEFAULT_RATE_HZ",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "PoseSample",
    "Trajectory",
    "TrajectoryFormatError",
    "TrajectorySet",
]
