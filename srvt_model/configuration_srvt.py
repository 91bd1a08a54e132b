"""SRVTConfig: the LeRobot policy config of S-RVT (``--policy.type=srvt``).

The ablation switches of the paper's Table 2 are fields here with the paper's best row as
defaults; ``preset`` picks the architecture size (``paper``: 224 px views, dim 512, 8 layers;
``cpu``: 32 px views, dim 64, 2 layers, for small machines). The dataset must come from
``srvt-convert lerobot`` in ``keypose`` action mode: per camera ``observation.images.C``,
``observation.depth.C`` and ``observation.camera.C.{intrinsics,extrinsics}``, and
``action = [x, y, z, qx, qy, qz, qw, gripper_closed]``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.types import FeatureType, NormalizationMode
from lerobot.optim.optimizers import AdamWConfig
from lerobot.optim.schedulers import CosineDecayWithWarmupSchedulerConfig

from srvt_model.network import SRVTModelConfig
from srvt_model.pointcloud import DEFAULT_BOUNDS

PRESETS = {"paper": SRVTModelConfig.paper, "cpu": SRVTModelConfig.cpu_small}
ACTION_DIM = 8


@PreTrainedConfig.register_subclass("srvt")
@dataclass
class SRVTConfig(PreTrainedConfig):
    # architecture size: "paper" or "cpu"
    preset: str = "paper"
    # ablation switches (paper Table 2; defaults = its best S-RVT row)
    spr: bool = True
    hsp: bool = True
    focal: bool = True
    uncertainty: bool = True
    num_views: int = 4
    sr: int | None = None  # heatmap super-resolution 1/2/4; None = the preset's (paper 4, cpu 2)
    two_stage: bool = False  # S-RVT2: RVT-2's zoom-in stage
    # scene and observations
    bounds: tuple[float, float, float, float, float, float] = DEFAULT_BOUNDS
    cameras: list[str] | None = None  # default: every camera with RGB, depth and matrices
    depth_unit: str = "mm"  # unit of depth in batches (lerobot delivers millimetres by default)
    max_points: int = 16384  # fused cloud subsampled (deterministically) to this many points
    augment: bool = True  # RVT's SE(3) augmentation during training

    # every feature is used as it is (camera matrices and depth must not be normalised)
    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.IDENTITY,
            "STATE": NormalizationMode.IDENTITY,
            "ACTION": NormalizationMode.IDENTITY,
        }
    )

    # optimiser: AdamW with cosine decay after a linear warm-up (the paper: 2k of 80k steps)
    optimizer_lr: float = 1.8e-4
    optimizer_weight_decay: float = 1e-4
    scheduler_warmup_steps: int = 2000
    scheduler_decay_steps: int = 80000
    scheduler_decay_lr: float = 1e-6

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.preset not in PRESETS:
            raise ValueError(f"preset must be one of {sorted(PRESETS)}, got {self.preset!r}")
        if self.depth_unit not in ("mm", "m"):
            raise ValueError(f"depth_unit must be 'mm' or 'm', got {self.depth_unit!r}")
        self.model_config()  # validates the switches

    def model_config(self) -> SRVTModelConfig:
        """The network's config: the preset with this config's switches and bounds."""
        base = PRESETS[self.preset]()
        return replace(base, spr=self.spr, hsp=self.hsp, focal=self.focal, uncertainty=self.uncertainty,
                       num_views=self.num_views, sr=base.sr if self.sr is None else self.sr,
                       two_stage=self.two_stage, bounds=tuple(self.bounds))

    @property
    def depth_scale(self) -> float:
        """Metres per unit of the depth in a batch."""
        return 0.001 if self.depth_unit == "mm" else 1.0

    @property
    def observation_delta_indices(self) -> None:
        return None

    @property
    def action_delta_indices(self) -> None:
        return None

    @property
    def reward_delta_indices(self) -> None:
        return None

    def get_optimizer_preset(self) -> AdamWConfig:
        return AdamWConfig(lr=self.optimizer_lr, weight_decay=self.optimizer_weight_decay)

    def get_scheduler_preset(self) -> CosineDecayWithWarmupSchedulerConfig:
        return CosineDecayWithWarmupSchedulerConfig(
            num_warmup_steps=self.scheduler_warmup_steps, num_decay_steps=self.scheduler_decay_steps,
            peak_lr=self.optimizer_lr, decay_lr=self.scheduler_decay_lr,
        )

    def camera_names(self) -> list[str]:
        """Cameras whose RGB, depth and both matrices are all among the input features."""
        feats = self.input_features or {}
        found = sorted(k.removeprefix("observation.images.") for k in feats if k.startswith("observation.images."))
        complete = [c for c in found if all(k in feats for k in camera_keys(c).values())]
        if self.cameras is not None:
            missing = [c for c in self.cameras if c not in complete]
            if missing:
                raise ValueError(f"cameras {missing} lack RGB, depth or matrices in the dataset (complete: {complete})")
            return list(self.cameras)
        return complete

    def validate_features(self) -> None:
        if not self.camera_names():
            raise ValueError(
                "S-RVT needs at least one camera with observation.images.C, observation.depth.C and "
                "observation.camera.C.intrinsics/extrinsics: convert the episodes with `srvt-convert lerobot` "
                f"(input features: {sorted(self.input_features or {})})"
            )
        action = self.output_features.get("action") if self.output_features else None
        if action is None or action.type != FeatureType.ACTION or tuple(action.shape) != (ACTION_DIM,):
            raise ValueError(
                "S-RVT predicts the next key pose: the dataset's action must be [x, y, z, qx, qy, qz, qw, "
                f"gripper_closed] (srvt-convert lerobot --action-mode keypose), got {action}"
            )


def camera_keys(camera: str) -> dict[str, str]:
    """The batch keys of one camera's observation."""
    return {
        "rgb": f"observation.images.{camera}",
        "depth": f"observation.depth.{camera}",
        "intrinsics": f"observation.camera.{camera}.intrinsics",
        "extrinsics": f"observation.camera.{camera}.extrinsics",
    }
