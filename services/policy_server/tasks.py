"""Per-task policy settings: the paper's table (facts/umi-formats.md, "How UMI-on-Legs used the policy").

One place for what training and serving must agree on: observation horizons, how many action steps the policy
outputs and how many the server executes, the inference rate, and the WBC's blend time for a new chunk. The
training down-sampling follows from the rate (UMI: "the control rate must match the training down-sampling"):
one policy step = round(dataset fps / frequency) frames.
"""

from __future__ import annotations

from dataclasses import dataclass

from umi_traj.replay_buffer import UMI_FPS


@dataclass(frozen=True)
class TaskSettings:
    image_horizon: int  # camera frames per observation
    proprio_horizon: int  # low-dim steps per observation
    output_steps: int  # action steps the policy predicts
    executed_steps: int  # of those, how many the server sends before the next inference replaces them
    frequency_hz: float  # inference (and policy-step) rate
    smoothing_s: float  # the WBC's blend of a new chunk
    training_trajectories: int  # demonstrations the paper trained on (for reference)

    def down_sample_steps(self, fps: float = UMI_FPS) -> int:
        return max(1, round(fps / self.frequency_hz))


TASKS: dict[str, TaskSettings] = {
    "toss": TaskSettings(2, 4, 64, 40, 12.0, 0.1, 500),
    "push": TaskSettings(2, 2, 32, 10, 10.0, 0.3, 25),
    "cup": TaskSettings(1, 2, 16, 8, 5.0, 0.1, 1400),  # the UMI cup checkpoint's settings
}


def task(name: str) -> TaskSettings:
    if name not in TASKS:
        raise ValueError(f"unknown task {name!r}: use one of {', '.join(TASKS)}")
    return TASKS[name]
