"""UMI's on-disk dataset, ``dataset.zarr.zip``: a zarr v2 "replay buffer" (facts/umi-formats.md).

    meta/episode_ends   int64, cumulative exclusive end indices
    data/<key>          time-major arrays of episode_ends[-1] rows: robot{i}_eef_pos (T, 3), robot{i}_eef_rot_axis_angle
                        (T, 3), robot{i}_gripper_width (T, 1), robot{i}_demo_{start,end}_pose (T, 6); camera{j}_rgb
                        (T, H, W, 3) uint8, JPEG-XL (imagecodecs' numcodecs codec), one frame per chunk

Reading needs imagecodecs' codecs registered before zarr opens an image array; ``open_replay_buffer`` does that.
``ReplayBufferWriter`` / ``write_replay_buffer`` write the same layout, one episode at a time (our simulated
demonstrations, tests).
"""

from __future__ import annotations

import contextlib
import shutil
import zipfile
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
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


@dataclass(frozen=True)
class EncodedFrames:
    """Camera frames already compressed as a replay buffer stores them: one JPEG-XL chunk per (H, W, 3) frame.
    Encoding is the slow part of writing a dataset (~25 ms per 224 px frame, 4x the rendering), so a parallel
    producer encodes in its workers and the writer only stores the bytes."""

    frame_shape: tuple[int, int, int]
    chunks: list[bytes]

    def __len__(self) -> int:
        return len(self.chunks)


def encode_frames(frames: np.ndarray) -> EncodedFrames:
    """(T, H, W, 3) uint8 -> EncodedFrames, with the codec and level the writer declares for image arrays."""
    _zarr()
    from imagecodecs.numcodecs import Jpegxl

    if frames.dtype != np.uint8 or frames.ndim != 4 or frames.shape[-1] != 3:
        raise ReplayBufferError(f"camera frames must be (T, H, W, 3) uint8, got {frames.dtype} {frames.shape}")
    codec = Jpegxl(level=JPEGXL_LEVEL)
    return EncodedFrames(tuple(frames.shape[1:]), [bytes(codec.encode(f[None])) for f in frames])


class ReplayBufferWriter:
    """Episodes appended one at a time into a dataset.zarr.zip as UMI writes one: uint8 (T, H, W, 3) arrays (or
    EncodedFrames) as JPEG-XL one frame per chunk, everything else uncompressed float32. Memory: one episode.

    It grows a zarr directory next to the target (``<name>.partial``) and zips it on ``close()``: a zip entry
    cannot be rewritten, and growing arrays rewrite their metadata. ``with ReplayBufferWriter(p) as w: ...``
    closes it; an exception inside leaves no dataset (and no partial directory). ``attrs``: JSON-able notes
    on the root group (what made the data), which UMI's readers leave alone."""

    def __init__(self, path: str | Path, attrs: dict[str, Any] | None = None):
        self._zarr = _zarr()
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._dir = self.path.with_name(self.path.name + ".partial")
        shutil.rmtree(self._dir, ignore_errors=True)
        self._store = self._zarr.DirectoryStore(str(self._dir))
        root = self._zarr.group(store=self._store)
        root.attrs.update(attrs or {})
        self._data, self._meta = root.create_group("data"), root.create_group("meta")
        self._keys: list[str] | None = None
        self._ends: list[int] = []

    @property
    def episodes(self) -> int:
        return len(self._ends)

    def append(self, episode: dict[str, np.ndarray | EncodedFrames]) -> None:
        from imagecodecs.numcodecs import Jpegxl

        k = len(self._ends)
        keys = sorted(episode)
        if self._keys is None:
            self._keys = keys
        elif keys != self._keys:
            raise ReplayBufferError(f"episode {k} has keys {keys}, episode 0 has {self._keys}")
        lengths = {n: len(v) for n, v in episode.items()}
        if len(set(lengths.values())) != 1:
            raise ReplayBufferError(f"episode {k}: its arrays differ in length ({lengths})")
        rows = next(iter(lengths.values()))
        start = self._ends[-1] if self._ends else 0
        for key in keys:
            value = episode[key]
            if isinstance(value, np.ndarray) and value.dtype == np.uint8 and value.ndim == 4:
                value = encode_frames(value)
            if isinstance(value, EncodedFrames):
                if key not in self._data:
                    self._data.create(key, shape=(0, *value.frame_shape), chunks=(1, *value.frame_shape),
                                      dtype=np.uint8, compressor=Jpegxl(level=JPEGXL_LEVEL))
                arr = self._data[key]
                if arr.shape[1:] != value.frame_shape:
                    raise ReplayBufferError(f"episode {k}: {key} frames are {value.frame_shape}, earlier ones "
                                            f"{arr.shape[1:]}")
                arr.resize(start + rows, *value.frame_shape)
                sep = ".0" * len(value.frame_shape)
                for i, chunk in enumerate(value.chunks):  # chunk (row, 0, 0, 0): zarr v2's key for that frame
                    self._store[f"{arr.path}/{start + i}{sep}"] = chunk
            else:
                col = np.asarray(value, dtype=np.float32)
                if key not in self._data:
                    self._data.create(key, shape=(0, *col.shape[1:]), chunks=(1024, *col.shape[1:]),
                                      dtype=np.float32, compressor=None)
                self._data[key].append(col)
        self._ends.append(start + rows)

    def close(self) -> Path:
        if not self._ends:
            shutil.rmtree(self._dir, ignore_errors=True)
            raise ReplayBufferError("no episodes to write")
        self._meta.array("episode_ends", np.asarray(self._ends, dtype=np.int64), compressor=None)
        tmp = self.path.with_name(self.path.name + ".zipping")
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as z:  # as zarr's ZipStore
            for f in sorted(self._dir.rglob("*")):
                if f.is_file():
                    z.write(f, f.relative_to(self._dir).as_posix())
        tmp.replace(self.path)
        shutil.rmtree(self._dir, ignore_errors=True)
        return self.path

    def abort(self) -> None:
        shutil.rmtree(self._dir, ignore_errors=True)

    def __enter__(self) -> ReplayBufferWriter:
        return self

    def __exit__(self, exc_type, *_exc) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


def write_replay_buffer(path: str | Path, episodes: Iterable[dict[str, np.ndarray | EncodedFrames]]) -> Path:
    """Episodes (each a dict of time-major arrays with the same keys) into a dataset.zarr.zip as UMI writes one
    (ReplayBufferWriter; an iterable is consumed one episode at a time)."""
    with ReplayBufferWriter(path) as writer:
        for ep in episodes:
            writer.append(ep)
    return writer.path
