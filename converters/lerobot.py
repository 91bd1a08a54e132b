"""MCAP episodes -> a LeRobot v3 dataset, through lerobot's own ``LeRobotDataset`` API.

Samples and actions (``ExportConfig.samples`` / ``action_mode``):

* ``keypose`` action: the next key pose after the sample's step, ``[x, y, z, qx, qy, qz, qw,
  gripper_closed]`` (world frame); the PerAct convention. ``step`` action: the recorded control
  action of that step (what ACT or Diffusion Policy train on).
* ``samples="keyposes"``: step 0 and every key pose that has a successor (the key-pose dataset
  S-RVT trains on); ``"every:N"``: every N-th step; ``"all"``: every step. In ``keypose`` mode a
  step after the last key pose has no target and is not a sample.

Features per camera ``c``: ``observation.images.c`` (RGB), ``observation.depth.c`` (depth as
stored: float32 metres or uint16 millimetres, flagged ``is_depth_map``), and
``observation.camera.c.intrinsics`` (3x3 row-major, 9) / ``.extrinsics`` (camera-to-world 4x4
row-major, 16); fixed cameras also carry their matrices in the feature's ``info``. Key-pose
bookkeeping: ``keypose.source_step``, ``keypose.next_step``, ``keypose.is_keypose``.

Conversion runs in shards (``convert_shard(rank, world_size, ...)``, the signature distributed
executors such as datatrove use) merged with lerobot's ``aggregate_datasets``; everything is
built in a temporary root next to the output and renamed into place at the end.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import shutil
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from srvt_data.episode import EpisodeInfo, KeyPose, Step
from srvt_data.mcap_io import EpisodeFormatError, EpisodeReader

STATE_NAMES = ["x", "y", "z", "qx", "qy", "qz", "qw", "gripper_closed", "gripper_width"]
KEYPOSE_ACTION_NAMES = ["x", "y", "z", "qx", "qy", "qz", "qw", "gripper_closed"]


class ConversionError(Exception):
    """A problem with the input episodes; the message names the file."""


@dataclass
class ExportConfig:
    repo_id: str
    root: Path
    cameras: list[str] | None = None  # default: every camera of the first episode
    depth: str = "lossless"  # lossless (image, exact) | video (lerobot 12-bit log-quantised) | none
    rgb: str = "image"  # image (lossless PNG) | video
    samples: str = "keyposes"  # keyposes | every:N | all
    action_mode: str = "keypose"  # keypose | step
    keyposes: str = "auto"  # auto (annotations, else expert waypoints) | annotations | expert
    workers: int = 1
    image_threads: int = 2  # lerobot's AsyncImageWriter threads per worker (PNG encoding overlaps reading); 0: inline
    overwrite: bool = False
    push: bool = False

    def __post_init__(self) -> None:
        self.root = Path(self.root)
        checks = [
            (self.depth in ("lossless", "video", "none"), f"depth must be lossless, video or none, not {self.depth!r}"),
            (self.rgb in ("image", "video"), f"rgb must be image or video, not {self.rgb!r}"),
            (self.action_mode in ("keypose", "step"), f"action mode must be keypose or step, not {self.action_mode!r}"),
            (self.keyposes in ("auto", "annotations", "expert"), f"keyposes must be auto, annotations or expert, not {self.keyposes!r}"),
            (self.workers >= 1, "workers must be >= 1"),
            (self.image_threads >= 0, "image threads must be >= 0"),
        ]
        for ok, message in checks:
            if not ok:
                raise ValueError(message)
        self.sample_every()  # validates ``samples``

    def sample_every(self) -> int | None:
        """N for ``every:N``, 1 for ``all``, None for ``keyposes``."""
        if self.samples == "keyposes":
            return None
        if self.samples == "all":
            return 1
        if self.samples.startswith("every:") and self.samples[6:].isdigit() and int(self.samples[6:]) > 0:
            return int(self.samples[6:])
        raise ValueError(f"samples must be keyposes, all or every:N, not {self.samples!r}")


# --- per-episode sample selection ---------------------------------------------------------------


def episode_keyposes(path: Path, reader: EpisodeReader, which: str) -> list[KeyPose]:
    if which in ("auto", "annotations") and reader.key_poses:
        return reader.key_poses
    if which in ("auto", "expert") and reader.expert_waypoints:
        return reader.expert_waypoints
    wanted = {"auto": "key-pose annotations or expert waypoints", "annotations": "key-pose annotations",
              "expert": "expert waypoints"}[which]
    raise ConversionError(f"{path}: no {wanted} (run `srvt-keyposes` on the episodes first)")


def select_samples(n_steps: int, keypose_steps: list[int], every: int | None, need_target: bool) -> dict[int, int]:
    """Map each sample step to its next key-pose step (-1 when there is none).

    ``every=None`` samples step 0 and each key pose; otherwise every ``every``-th step. With
    ``need_target`` (keypose actions) a sample without a later key pose is dropped.
    """
    kps = sorted(set(k for k in keypose_steps if 0 <= k < n_steps))
    candidates = sorted({0, *kps}) if every is None else list(range(0, n_steps, every))
    out: dict[int, int] = {}
    for s in candidates:
        nxt = next((k for k in kps if k > s), -1)
        if nxt == -1 and need_target:
            continue
        out[s] = nxt
    return out


# --- features --------------------------------------------------------------------------------


def build_features(info: EpisodeInfo, cfg: ExportConfig) -> dict[str, dict]:
    cams = cfg.cameras if cfg.cameras is not None else list(info.cameras)
    features: dict[str, dict] = {
        "observation.state": {"dtype": "float32", "shape": (len(STATE_NAMES),), "names": STATE_NAMES},
    }
    for c in cams:
        cam = info.cameras[c]
        hw = (cam.height, cam.width)
        features[f"observation.images.{c}"] = {
            "dtype": "video" if cfg.rgb == "video" else "image", "shape": (*hw, 3),
            "names": ["height", "width", "channels"],
        }
        if cfg.depth != "none":
            features[f"observation.depth.{c}"] = {
                "dtype": "video" if cfg.depth == "video" else "image", "shape": (*hw, 1),
                "names": ["height", "width", "channels"], "info": {"is_depth_map": True},
            }
        static = cam.extrinsic is not None
        features[f"observation.camera.{c}.intrinsics"] = {
            "dtype": "float32", "shape": (9,), "names": None,
            "info": {"static": True, "value": cam.K.reshape(-1).tolist()},
        }
        features[f"observation.camera.{c}.extrinsics"] = {
            "dtype": "float32", "shape": (16,), "names": None,
            "info": {"static": static, **({"value": cam.extrinsic.matrix().reshape(-1).tolist()} if static else {})},
        }
    if cfg.action_mode == "keypose":
        features["action"] = {"dtype": "float32", "shape": (8,), "names": KEYPOSE_ACTION_NAMES}
    else:
        features["action"] = {"dtype": "float32", "shape": (len(info.action_names),), "names": list(info.action_names)}
    features["keypose.source_step"] = {"dtype": "int64", "shape": (1,), "names": None}
    features["keypose.next_step"] = {"dtype": "int64", "shape": (1,), "names": None}
    features["keypose.is_keypose"] = {"dtype": "bool", "shape": (1,), "names": None}
    return features


def _pose_vector(step: Step) -> np.ndarray:
    return np.concatenate([step.eef_pose.translation, step.eef_pose.rotation, [float(step.gripper_closed)]])


def _check_compatible(path: Path, info: EpisodeInfo, ref: EpisodeInfo, cams: list[str], cfg: ExportConfig) -> None:
    for c in cams:
        if c not in info.cameras:
            raise ConversionError(f"{path}: no camera {c!r} (it has {sorted(info.cameras)})")
        a, b = info.cameras[c], ref.cameras[c]
        if (a.width, a.height) != (b.width, b.height):
            raise ConversionError(f"{path}: camera {c!r} is {a.width}x{a.height}, other episodes {b.width}x{b.height}")
    if cfg.action_mode == "step" and info.action_names != ref.action_names:
        raise ConversionError(f"{path}: action names {info.action_names} differ from {ref.action_names}")
    if info.meta.fps != ref.meta.fps:
        raise ConversionError(f"{path}: fps {info.meta.fps} differs from {ref.meta.fps}")


def episode_frames(path: Path, cfg: ExportConfig, ref: EpisodeInfo):
    """Yield the dataset frames (dicts for ``add_frame``) of one episode file."""
    cams = cfg.cameras if cfg.cameras is not None else list(ref.cameras)
    with EpisodeReader(path) as reader:
        info = reader.info
        _check_compatible(path, info, ref, cams, cfg)
        kps = [k.index for k in episode_keyposes(path, reader, cfg.keyposes)] if (
            cfg.action_mode == "keypose" or cfg.samples == "keyposes") else []
        samples = select_samples(info.meta.steps, kps, cfg.sample_every(), cfg.action_mode == "keypose")
        kp_set = set(kps)
        wanted = set(samples.values()) | set(samples)
        pending: dict[int, dict] = {}  # sample step -> frame waiting for its target pose
        poses: dict[int, np.ndarray] = {}
        order = sorted(samples)
        for step in reader.iter_steps(cameras=cams, images=bool(cams)):
            if step.index not in wanted:
                continue
            poses[step.index] = _pose_vector(step)
            if step.index in samples:
                pending[step.index] = _frame(path, step, info, cams, cfg, samples[step.index], step.index in kp_set)
            # emit, in order, every sample whose target is now known
            while order and order[0] in pending and (cfg.action_mode == "step" or samples[order[0]] in poses):
                s = order.pop(0)
                frame = pending.pop(s)
                if cfg.action_mode == "keypose":
                    frame["action"] = poses[samples[s]].astype(np.float32)
                frame["task"] = info.instruction or info.meta.task
                yield frame
        if order:
            raise ConversionError(f"{path}: steps {order[:5]} were announced by the metadata but are not in the file")


def _frame(path: Path, step: Step, info: EpisodeInfo, cams: list[str], cfg: ExportConfig,
           next_step: int, is_keypose: bool) -> dict:
    state = np.concatenate([step.eef_pose.translation, step.eef_pose.rotation,
                            [float(step.gripper_closed), step.gripper_width]]).astype(np.float32)
    frame: dict = {"observation.state": state}
    for c in cams:
        cf = step.cameras.get(c)
        if cf is None or cf.rgb is None or (cfg.depth != "none" and cf.depth is None):
            raise ConversionError(f"{path}: step {step.index} has no {'rgb' if cf is None or cf.rgb is None else 'depth'} "
                                  f"image for camera {c!r}; render it first (`srvt-render`) or choose other samples")
        cam = info.cameras[c]
        frame[f"observation.images.{c}"] = cf.rgb
        if cfg.depth != "none":
            frame[f"observation.depth.{c}"] = cf.depth[..., None]
        extrinsic = cam.extrinsic if cam.extrinsic is not None else cf.extrinsic
        frame[f"observation.camera.{c}.intrinsics"] = cam.K.reshape(-1).astype(np.float32)
        frame[f"observation.camera.{c}.extrinsics"] = extrinsic.matrix().reshape(-1).astype(np.float32)
    if cfg.action_mode == "step":
        frame["action"] = step.action.astype(np.float32)
    frame["keypose.source_step"] = np.array([step.index], dtype=np.int64)
    frame["keypose.next_step"] = np.array([next_step], dtype=np.int64)
    frame["keypose.is_keypose"] = np.array([is_keypose], dtype=bool)
    return frame


# --- shards, aggregation, atomic output -------------------------------------------------------


def reference_info(files: list[Path], cfg: ExportConfig) -> EpisodeInfo:
    if not files:
        raise ConversionError("no episode files to convert")
    try:
        with EpisodeReader(files[0]) as r:
            info = r.info
    except EpisodeFormatError as e:
        raise ConversionError(str(e)) from None
    missing = [c for c in (cfg.cameras or []) if c not in info.cameras]
    if missing:
        raise ConversionError(f"{files[0]}: no camera(s) {missing} (it has {sorted(info.cameras)})")
    return info


def convert_shard(rank: int, world_size: int, files: list[Path], cfg: ExportConfig, shard_root: Path,
                  ref: EpisodeInfo | None = None, progress: bool = True) -> list[dict]:
    """Convert ``files[rank::world_size]`` into a LeRobot dataset at ``shard_root``.

    A pure function of its arguments (no shared state), so any executor can run the shards.
    Returns, per converted episode, its source file and frame count.
    """
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ref = ref or reference_info(files, cfg)
    mine = files[rank::world_size]
    features = build_features(ref, cfg)
    uses_video = any(f["dtype"] == "video" for f in features.values())
    ds = LeRobotDataset.create(repo_id=f"{cfg.repo_id}-shard{rank}", fps=int(round(ref.meta.fps)), features=features,
                               root=shard_root, robot_type=ref.meta.robot or None, use_videos=uses_video,
                               image_writer_threads=cfg.image_threads)
    sources = []
    try:
        for path in tqdm(mine, desc=f"shard {rank}" if world_size > 1 else "episodes", unit="episode",
                         position=rank, disable=not progress, leave=world_size == 1):
            n = 0
            try:
                for frame in episode_frames(path, cfg, ref):
                    ds.add_frame(frame)
                    n += 1
            except EpisodeFormatError as e:
                raise ConversionError(str(e)) from None
            if n == 0:
                raise ConversionError(f"{path}: no samples (too few key poses for samples={cfg.samples!r})")
            ds.save_episode()
            sources.append({"file": path.name, "frames": n})
    finally:
        ds.finalize()
    return sources


def _shard_worker(args) -> list[dict]:
    return convert_shard(*args)


def convert(files: list[Path], cfg: ExportConfig, progress: bool = True) -> Path:
    """Convert episode files into ``cfg.root`` (atomically); returns the dataset root."""
    root = cfg.root
    if root.exists() and not cfg.overwrite:
        raise ConversionError(f"{root}: exists (pass --overwrite to replace it)")
    ref = reference_info(files, cfg)
    tmp = root.parent / f".{root.name}.tmp-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        world = min(cfg.workers, len(files))
        if world == 1:
            out = tmp / "dataset"
            per_shard = [convert_shard(0, 1, files, cfg, out, ref, progress)]
        else:
            from lerobot.datasets.aggregate import aggregate_datasets

            jobs = [(r, world, files, cfg, tmp / f"shard{r}", ref, progress) for r in range(world)]
            # a fork server that has imported lerobot once forks the workers cheaply, and it never
            # ran torch code, so no thread pool is forked mid-use (plain fork can deadlock)
            ctx = mp.get_context("forkserver")
            ctx.set_forkserver_preload(["lerobot.datasets.lerobot_dataset", "converters.lerobot"])
            with ctx.Pool(world) as pool:
                per_shard = pool.map(_shard_worker, jobs)
            out = tmp / "dataset"
            aggregate_datasets(repo_ids=[f"{cfg.repo_id}-shard{r}" for r in range(world)], aggr_repo_id=cfg.repo_id,
                               roots=[tmp / f"shard{r}" for r in range(world)], aggr_root=out)
        # episode order after aggregation: shard 0's episodes, then shard 1's, ...
        sources = [s for shard in per_shard for s in shard]
        (out / "meta" / "srvt_sources.json").write_text(json.dumps(
            {"episodes": sources, "config": {k: str(v) for k, v in asdict(cfg).items()}}, indent=1))
        if root.exists():
            old = root.parent / f".{root.name}.old-{os.getpid()}"
            os.replace(root, old)
            os.replace(out, root)
            shutil.rmtree(old)
        else:
            os.replace(out, root)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    if cfg.push:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        LeRobotDataset(cfg.repo_id, root=root).push_to_hub()
    return root


def lerobot_main(argv=None) -> int:
    import argparse

    from srvt_data.cli import episode_files

    ap = argparse.ArgumentParser(
        prog="srvt-convert lerobot",
        description="Convert MCAP episodes into a LeRobot v3 dataset (loads with lerobot's LeRobotDataset).",
    )
    ap.add_argument("episodes", nargs="+", metavar="EPISODES_DIR|FILE")
    ap.add_argument("--repo-id", required=True, help="dataset name, e.g. me/lift_keyposes")
    ap.add_argument("--root", required=True, type=Path, help="output directory of the dataset")
    ap.add_argument("--cameras", help="comma-separated camera names (default: all)")
    ap.add_argument("--depth", default="lossless", choices=["lossless", "video", "none"],
                    help="depth storage: lossless images (default), lerobot's 12-bit depth video, or none")
    ap.add_argument("--rgb", default="image", choices=["image", "video"], help="RGB storage (default lossless images)")
    ap.add_argument("--samples", default="keyposes", help="keyposes (default) | every:N | all")
    ap.add_argument("--action-mode", default="keypose", choices=["keypose", "step"],
                    help="keypose: next key pose (S-RVT); step: recorded control action (ACT, Diffusion Policy)")
    ap.add_argument("--keyposes", default="auto", choices=["auto", "annotations", "expert"],
                    help="which key poses: annotations from srvt-keyposes, expert waypoints, or auto (annotations first)")
    ap.add_argument("--workers", type=int, default=1, help="parallel shards, merged with lerobot's aggregate_datasets")
    ap.add_argument("--image-threads", type=int, default=2,
                    help="threads per worker encoding the PNG images while episodes are read (0: inline)")
    ap.add_argument("--overwrite", action="store_true", help="replace an existing dataset at --root")
    ap.add_argument("--push", action="store_true", help="push the dataset to the Hugging Face Hub (off by default)")
    args = ap.parse_args(argv)
    try:
        cfg = ExportConfig(repo_id=args.repo_id, root=args.root,
                           cameras=args.cameras.split(",") if args.cameras else None, depth=args.depth,
                           rgb=args.rgb, samples=args.samples, action_mode=args.action_mode,
                           keyposes=args.keyposes, workers=args.workers, image_threads=args.image_threads,
                           overwrite=args.overwrite, push=args.push)
        files = episode_files(args.episodes)
        root = convert(files, cfg)
    except (ConversionError, ValueError) as e:
        print(f"srvt-convert lerobot: {e}", file=sys.stderr)
        return 1
    meta = json.loads((root / "meta" / "info.json").read_text())
    print(f"{root}: {meta['total_episodes']} episodes, {meta['total_frames']} frames "
          f"({cfg.samples}, action {cfg.action_mode})")
    return 0
