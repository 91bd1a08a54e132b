"""SRVTPolicy: S-RVT as a LeRobot policy (``lerobot-train --policy.type=srvt``).

One training sample is (cameras at a key pose, instruction) -> the next key pose. The policy
fuses the cameras into a world point cloud, applies RVT's SE(3) augmentation in training, and
hands everything to ``SRVTNetwork`` (S-PR rendering, S-MVT, HSP decoding).

Actions are ``[x, y, z, qx, qy, qz, qw, gripper_closed]`` (B, 8) in the world frame.
"""

from __future__ import annotations

import torch
from torch import Tensor

from lerobot.policies.pretrained import PreTrainedPolicy

from srvt_model.configuration_srvt import SRVTConfig, camera_keys
from srvt_model.network import SRVTNetwork
from srvt_model.observation import batch_point_cloud
from srvt_model.pointcloud import augment_scene


class SRVTPolicy(PreTrainedPolicy):
    config_class = SRVTConfig
    name = "srvt"

    def __init__(self, config: SRVTConfig, dataset_stats: dict | None = None, **kwargs):
        # lerobot's factory also passes dataset_meta; S-RVT needs no statistics (identity normalisation)
        super().__init__(config)
        config.validate_features()
        self.config = config
        self.cameras = {c: camera_keys(c) for c in config.camera_names()}
        self.net = SRVTNetwork(config.model_config())
        # S-PR occluder masks per dataset frame: a frame always fuses to the same cloud and the mask
        # is per point, so augmentation does not change it; the open3d clustering runs once per frame.
        self._occluder_cache: dict[int, Tensor] = {}

    def get_optim_params(self) -> dict:
        return self.parameters()

    def reset(self) -> None:
        """S-RVT keeps no state between key poses."""

    def _cloud(self, batch: dict[str, Tensor]) -> tuple[Tensor, Tensor, Tensor]:
        return batch_point_cloud(batch, self.cameras, self.config.depth_scale, self.net.bounds, self.config.max_points)

    def _occluders(self, batch: dict, points: Tensor, colors: Tensor, mask: Tensor) -> Tensor | None:
        """(B, N) occluder masks for S-PR (None when S-PR is off), cached by the batch's frame index."""
        if not self.net.config.spr:
            return None
        index = batch.get("index")
        if index is None:
            return self.net.occluders(points, colors, mask)
        keys = [int(i) for i in index.reshape(-1)]
        todo = [i for i, k in enumerate(keys) if k not in self._occluder_cache]
        if todo:
            fresh = self.net.occluders(points[todo], colors[todo], mask[todo]).cpu()
            self._occluder_cache.update({keys[i]: m for i, m in zip(todo, fresh)})
        return torch.stack([self._occluder_cache[k] for k in keys]).to(mask.device)

    def _instructions(self, batch: dict, batch_size: int) -> tuple[Tensor, Tensor]:
        task = batch.get("task")
        if task is None:
            raise ValueError("the batch has no 'task' (the language instruction)")
        texts = [task] * batch_size if isinstance(task, str) else list(task)
        return self.net.encode_instructions(texts)

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict]:
        """Training loss: total (eq. 3, or the plain sum) and its terms for logging."""
        points, colors, mask = self._cloud(batch)
        occluder = self._occluders(batch, points, colors, mask)
        action = batch["action"].to(points.dtype)
        pos, quat, closed = action[:, :3], action[:, 3:7], action[:, 7]
        if self.training and self.config.augment:
            points, pos, quat = augment_scene(points, pos, quat, self.net.bounds)
            mask = mask & self.net.bounds.contains(points)
        text, text_valid = self._instructions(batch, points.shape[0])
        out = self.net(points, colors, mask, text, text_valid, target_pos=pos, occluder=occluder)
        total, terms = self.net.loss(out, pos, quat, (closed < 0.5).long())
        return total, {k: float(v) for k, v in terms.items()}

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """(B, 1, 8): one next key pose per sample."""
        return self.select_action(batch)[:, None]

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """(B, 8) next key pose [x, y, z, qx, qy, qz, qw, gripper_closed] for a live observation."""
        self.eval()
        points, colors, mask = self._cloud(batch)
        text, text_valid = self._instructions(batch, points.shape[0])
        pos, quat, open_class = self.net.predict(points, colors, mask, text, text_valid)
        closed = (open_class == 0).to(pos.dtype)
        return torch.cat([pos, quat.to(pos.dtype), closed[:, None]], dim=1)
