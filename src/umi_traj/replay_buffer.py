"""UMI's on-disk dataset, ``dataset.zarr.zip``: a zarr v2 "replay buffer" (facts/umi-formats.md).

    meta/episode_ends   int64, cumulative exclusive end indices
    data/<key>          time-major arrays of episode_ends[-1] rows: robot{i}_eef_pos (T, 3), robot{i}_eef_rot_axis_angle
                        (T, 3), robot{i}_gripper_width (T, 1), robot{i}_demo_{start,end}_pose (T, 6); camera{j}_rgb
                        (T, H, W, 3) uint8, JPEG-XL (imagecodecs' numcodecs codec), one frame per chunk

Reading needs imagecodecs' codecs registered before zarr opens an image array; ``open_replay_buffer`` does that.
``write_replay_buffer`` writes the same layout (our simulated demonstrations, tests).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

UMI_FPS = 60000.0 / 1001.0  # GoPro "59.94 fps", the rate of every array in a UMI replay buffer
JPEGXL_LEVEL = 99  # UMI's setting (lossy, near-lossless)


class ReplayBufferError(ValueError):
    """Not a readable UMI replay buffer; the message names the file and what is wrong."""


_codecs_registered = False


def _zarr():
    global _codecs_registered
    try:
        from imagecodecs.numcodecs import register_codecs

        if not _codecs_registered:  # a second registration warns once per codec
            register_codecs()
            _codecs_registered = True
        import zarr
    except ImportError as exc:
        raise ReplayBufferError(f"UMI datasets need zarr<3 and imagecodecs ({exc}): pip install -e '.[train]'") \
            from None
    return zarr


@contextlib.contextmanager
def open_replay_buffer(path: str | Path) -> Iterator[Any]:
    """The zarr root group of a dataset.zarr.zip (or a .zarr directory), read-only; closed afterwards."""
    path = Path(path)
    zarr = _zarr()
    if not path.exists():
        raise ReplayBufferError(f"{path} does not exist")
    try:
        store = zarr.ZipStore(str(path), mode="r") if path.is_file() else zarr.DirectoryStore(str(path))
        root = zarr.open_group(store=store, mode="r")
    except Exception as exc:  # zipfile / zarr raise many kinds; the user needs the file and the reason
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ReplayBufferError(f"{path} is not a readable UMI dataset.zarr.zip ({reason})") from None
    try:
        yield root
    finally:
        if hasattr(store, "close"):
            store.close()


def episode_bounds(root: Any, path: str | Path) -> list[tuple[int, int]]:
    """(start, end) rows of each episode, after checking the replay buffer's layout."""
    for group in ("data", "meta"):
        if group not in root:
            raise ReplayBufferError(f"{path} is not a UMI replay buffer: it has no {group}/ group")
    if "episode_ends" not in root["meta"]:
        raise ReplayBufferError(f"{path} is not a UMI replay buffer: it has no meta/episode_ends")
    ends = np.asarray(root["meta"]["episode_ends"][:], dtype=np.int64)
    if ends.ndim != 1 or len(ends) == 0 or np.any(np.diff(ends) <= 0) or ends[0] <= 0:
        raise ReplayBufferError(f"{path}: meta/episode_ends must increase strictly from > 0, got {ends[:6]}")
    data = root["data"]
    total = int(ends[-1])
    # Every data/ array is time-major with episode_ends[-1] rows (opening each also proves its codec is known).
    for name in sorted(data.array_keys()):
        if data[name].shape[0] != total:
            raise ReplayBufferError(
                f"{path}: data/{name} has {data[name].shape[0]} rows but meta/episode_ends ends at {total}")
    starts = np.concatenate(([0], ends[:-1]))
    return list(zip(starts.tolist(), ends.tolist(), strict=True))


def write_replay_buffer(path: str | Path, episodes: Sequence[dict[str, np.ndarray]]) -> Path:
    """Episodes (each a dict of time-major arrays with the same keys) into a dataset.zarr.zip as UMI writes one:
    uint8 (T, H, W, 3) arrays as JPEG-XL one frame per chunk, everything else uncompressed float32."""
    zarr = _zarr()
    from imagecodecs.numcodecs import Jpegxl

    if not episodes:
        raise ReplayBufferError("no episodes to write")
    keys = sorted(episodes[0])
    for k, ep in enumerate(episodes):
        if sorted(ep) != keys:
            raise ReplayBufferError(f"episode {k} has keys {sorted(ep)}, episode 0 has {keys}")
        if len({len(v) for v in ep.values()}) != 1:
            lengths = {n: len(v) for n, v in ep.items()}
            raise ReplayBufferError(f"episode {k}: its arrays differ in length ({lengths})")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    ends = np.cumsum([len(next(iter(ep.values()))) for ep in episodes]).astype(np.int64)
    store = zarr.ZipStore(str(path), mode="w")
    try:
        root = zarr.group(store=store)
        data, meta = root.create_group("data"), root.create_group("meta")
        meta.array("episode_ends", ends, compressor=None)
        for key in keys:
            col = np.concatenate([ep[key] for ep in episodes])
            if col.dtype == np.uint8 and col.ndim == 4:
                data.array(key, col, chunks=(1, *col.shape[1:]), compressor=Jpegxl(level=JPEGXL_LEVEL))
            else:
                col = col.astype(np.float32)
                data.array(key, col, chunks=col.shape, compressor=None)
    finally:
        store.close()
    return path
