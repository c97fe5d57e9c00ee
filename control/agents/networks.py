"""Actor and critic networks of the paper (Sec. 3, Fig. 1), split into a features function,
an image encoder and heads, so that a new architecture is one entry in ``ARCHITECTURES``
(control/agents/architectures.py, plain data).

Vector features are computed from (observation, goal) inside the agent, never stored baked in,
so HER relabelling is correct by construction (docs/design.md):
  object-centric (paper Eq. oc): [h - ô, g - ô, camera xy];  absolute (Eq. fc): [h, ô, g, camera xy];
  no-estimate (cam-static-image): [h, g, camera xy];  plain: [observation, g] (any goal env);
  + the estimate's age where the env remembers it (PushEnvConfig.memory, ObservationLayout.memory).
"""

from __future__ import annotations

import torch
from torch import nn

from control.agents.architectures import ArchSpec
from control.agents.config import AgentConfig, ObservationLayout, PrivilegedLayout


def vector_features(kind: str, obs: torch.Tensor, goal: torch.Tensor, layout: ObservationLayout | None,
                    camera: bool = True) -> torch.Tensor:
    """``camera``: append the camera xy (the paper's object-centric vector omits it)."""
    if kind == "plain" or layout is None:
        return torch.cat([obs, goal], dim=-1)
    h = obs[..., layout.gripper[0] : layout.gripper[1]]
    o = obs[..., layout.estimate[0] : layout.estimate[1]]
    c = [obs[..., layout.camera[0] : layout.camera[1]]] if camera else []
    if layout.memory is not None:  # the estimate's age (PushEnvConfig.memory)
        c.append(obs[..., layout.memory[0] : layout.memory[1]])
    if kind == "object_centric":
        return torch.cat([h - o, goal - o, *c], dim=-1)
    if kind == "absolute":
        return torch.cat([h, o, goal, *c], dim=-1)
    if kind == "no_estimate":
        return torch.cat([h, goal, *c], dim=-1)
    raise ValueError(f"unknown features {kind!r}")


def privileged_features(state: torch.Tensor, goal: torch.Tensor, layout: PrivilegedLayout,
                        memory: bool = True) -> torch.Tensor:
    """The privileged critic's input: gripper, goal, estimate ô and camera relative to the TRUE
    object, each present distractor relative to it ((present, dx, dy), zeros when absent), and the
    rest (visible fraction, steps since the last detection, ...) as it is. Goal terms are computed
    here, after relabelling, never stored. ``memory=False`` (AgentConfig.critic_memory): without what the
    actor's memory holds, ô and ``layout.memory``."""
    def part(r):
        return state[..., r[0] : r[1]]

    cube = part(layout.cube)
    d = part(layout.distractors)
    d = d.reshape(*d.shape[:-1], -1, 3)
    present = d[..., :1]
    d_rel = torch.cat([present, present * (d[..., 1:] - cube.unsqueeze(-2))], dim=-1).flatten(-2)
    if not memory and layout.memory is None:
        raise ValueError("privileged_features(memory=False) needs the layout's memory range")
    estimate = [part(layout.estimate) - cube] if memory else []
    held = [part(layout.memory)] if memory and layout.memory is not None else []
    return torch.cat([part(layout.gripper) - cube, goal - cube, *estimate, part(layout.camera) - cube, d_rel,
                      part(layout.rest), *held], dim=-1)


def feature_dim(kind: str, obs_dim: int, goal_dim: int, layout: ObservationLayout | None, camera: bool = True) -> int:
    return int(vector_features(kind, torch.zeros(1, obs_dim), torch.zeros(1, goal_dim), layout, camera).shape[-1])


def fc(n_in: int, n_out: int) -> nn.Sequential:
    """Fully connected + layer norm + ReLU (docs/spec.md)."""
    return nn.Sequential(nn.Linear(n_in, n_out), nn.LayerNorm(n_out), nn.ReLU())


def init_weights(net: nn.Module, cfg: AgentConfig, outputs: list[nn.Linear]) -> None:
    """The original's initialisation ('original'): glorot-uniform weights and zero biases for every
    conv and dense layer, the output layers uniform in +-final_init. 'torch' keeps PyTorch's.
    ``embedding_init='zeros'``: every image encoder's output layer at zero, whatever weight_init."""
    if cfg.weight_init == "original":
        for m in net.modules():
            if isinstance(m, (nn.Linear, nn.Conv2d)):
                nn.init.xavier_uniform_(m.weight)
                nn.init.zeros_(m.bias)
        for m in outputs:
            nn.init.uniform_(m.weight, -cfg.final_init, cfg.final_init)
            nn.init.uniform_(m.bias, -cfg.final_init, cfg.final_init)
    if cfg.embedding_init == "zeros":
        for m in net.modules():
            if isinstance(m, ImageEncoder):
                nn.init.zeros_(m.out.weight)
                nn.init.zeros_(m.out.bias)


class ImageEncoder(nn.Module):
    """64x64x3 -> conv 16, 32, 64 (4x4, strides 2, 2, 4, 'same'), batch norm + ReLU each ->
    global average pool -> linear 64."""

    def __init__(self, cfg: AgentConfig, out_dim: int):
        super().__init__()
        layers, c_in = [], 3
        for c, k, s in zip(cfg.cnn_channels, cfg.cnn_kernels, cfg.cnn_strides):
            # 'same' for even kernels: total padding k - s, split evenly (exact for 64 px)
            layers += [nn.Conv2d(c_in, c, k, stride=s, padding=(k - s) // 2), nn.BatchNorm2d(c), nn.ReLU()]
            c_in = c
        self.conv = nn.Sequential(*layers)
        self.out = nn.Linear(c_in, out_dim)

    def forward(self, image_uint8: torch.Tensor) -> torch.Tensor:
        x = image_uint8.permute(0, 3, 1, 2).float().div(255.0)
        return self.out(self.conv(x).mean(dim=(2, 3)))


class Actor(nn.Module):
    """Vector -> n_layers x FC (the trunk) -> heads. Where the image embedding enters is
    ``AgentConfig.image_merge``: 'after_trunk' (the original) adds it to the trunk's output that
    the image-reading heads see (full and gripper: every head; abstr: the camera head, one linear
    layer); 'after_first' adds it after the first FC layer (abstr: camera head behind an FC layer)."""

    def __init__(self, spec: ArchSpec, cfg: AgentConfig, in_dim: int, action_dim: int, layout: ObservationLayout | None):
        super().__init__()
        self.spec, self.merge, H = spec, cfg.image_merge, cfg.hidden
        self.encoder = ImageEncoder(cfg, H) if spec.image else None
        self.first = fc(in_dim, H)
        self.trunk = nn.Sequential(*[fc(H, H) for _ in range(cfg.n_layers - 1)])
        if spec.actor == "plain":
            self.head = nn.Linear(H, action_dim)
        else:
            g = layout.gripper_action if layout else (0, 2)
            self.gripper_head = nn.Linear(H, g[1] - g[0])
            if spec.actor in ("full", "abstr"):
                c = layout.camera_action if layout else (2, 4)
                if spec.actor == "abstr" and self.merge == "after_first":
                    self.camera_branch = fc(H, H)
                self.camera_head = nn.Linear(H, c[1] - c[0])
        init_weights(self, cfg, self.output_layers())

    def output_layers(self) -> list[nn.Linear]:
        return [m for name in ("head", "gripper_head", "camera_head") if isinstance(m := getattr(self, name, None), nn.Linear)]

    def forward(self, vec: torch.Tensor, image: torch.Tensor | None,
                embedding: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Pre-tanh outputs: (gripper or whole action, camera or None). ``embedding``: the image's, when the
        caller already ran the encoder (the auxiliary loss reads it too)."""
        emb = embedding if embedding is not None else (
            self.encoder(image) if self.encoder is not None and image is not None else None)
        x = self.first(vec)
        early = self.merge == "after_first"
        if emb is not None and early and self.spec.actor in ("full", "gripper"):
            x = x + emb  # element-wise addition of the image embedding (paper Fig. 1)
        x = self.trunk(x)
        if self.spec.actor == "plain":
            return self.head(x), None
        if emb is not None and not early and self.spec.actor in ("full", "gripper"):
            x = x + emb
        grip = self.gripper_head(x)
        if self.spec.actor == "full":
            return grip, self.camera_head(x)
        if self.spec.actor == "abstr":  # no image (an idle encoder, AgentConfig.skip_idle_encoder): the trunk alone
            cam_in = x if emb is None else x + emb
            return grip, self.camera_head(self.camera_branch(cam_in) if early else cam_in)
        return grip, None


class Critic(nn.Module):
    """vector -> FC (+ image embedding); action -> its own FC; concatenate -> 2 x FC -> Q.
    A privileged critic is the same without the image (``image=False``) on simulator truth."""

    def __init__(self, spec: ArchSpec, cfg: AgentConfig, in_dim: int, action_dim: int, image: bool | None = None):
        super().__init__()
        H = cfg.hidden
        self.encoder = ImageEncoder(cfg, H) if (spec.image if image is None else image) else None
        self.state = fc(in_dim, H)
        self.action = fc(action_dim, H)
        self.body = nn.Sequential(fc(2 * H, H), fc(H, H), nn.Linear(H, 1))
        init_weights(self, cfg, [self.body[-1]])

    def embed(self, image: torch.Tensor | None) -> torch.Tensor | None:
        return self.encoder(image) if self.encoder is not None else None

    def forward(self, vec: torch.Tensor, image: torch.Tensor | None, action: torch.Tensor,
                embedding: torch.Tensor | None = None) -> torch.Tensor:
        """``embedding``: the image's embedding when already computed (one CNN pass per update)."""
        s = self.state(vec)
        if self.encoder is not None:
            s = s + (embedding if embedding is not None else self.encoder(image))
        return self.body(torch.cat([s, self.action(action)], dim=-1)).squeeze(-1)


def random_shift(image_uint8: torch.Tensor, pad: int, generator: torch.Generator | None = None) -> torch.Tensor:
    """Each image of a (B, H, W, C) uint8 batch shifted by a random integer offset in [-pad, pad] per axis,
    its border pixels repeated (DrQ's augmentation, Kostrikov et al. 2020): a window of the padded image
    per image, on the uint8 pixels (advanced indexing over the whole batch was ~100x slower here)."""
    if pad <= 0:
        return image_uint8
    B, H, W, _ = image_uint8.shape
    x = image_uint8
    x = torch.cat([x[:, :1].expand(-1, pad, -1, -1), x, x[:, -1:].expand(-1, pad, -1, -1)], dim=1)
    x = torch.cat([x[:, :, :1].expand(-1, -1, pad, -1), x, x[:, :, -1:].expand(-1, -1, pad, -1)], dim=2)
    offsets = torch.randint(0, 2 * pad + 1, (B, 2), generator=generator).tolist()
    return torch.stack([x[b, dy:dy + H, dx:dx + W] for b, (dy, dx) in enumerate(offsets)])
