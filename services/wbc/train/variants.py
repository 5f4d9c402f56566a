"""The paper's Table 1 variants: their names here and there (no torch: the CLI and the table read this)."""

from __future__ import annotations

from typing import Literal, get_args

Variant = Literal["ours", "no_preview", "body_frame", "random_traj", "deepwbc"]
VARIANTS: tuple[str, ...] = get_args(Variant)  # in Table 1's row order
PAPER_ROW_NAMES = {"ours": "ours", "no_preview": "(-) preview", "body_frame": "(-) task-space (body frame)",
                   "random_traj": "(-) UMI trajectories (random)", "deepwbc": "DeepWBC-like"}
