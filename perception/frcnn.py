"""Faster R-CNN for the 64x64 cube images (torchvision), its weights, and the inference class
that satisfies the Detector protocol.

The 64 px image is upscaled inside the model (``input_scale``, the original used x4 -> 256) and the
anchors are sized for a cube about 11 px wide at 64 px (original: 4 / 8 / 16 px at 64 px).
"""

from __future__ import annotations

import hashlib
import pickle
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from torchvision.models.detection import FasterRCNN
from torchvision.models.detection.anchor_utils import AnchorGenerator
from torchvision.models.detection.backbone_utils import _resnet_fpn_extractor, mobilenet_backbone, resnet_fpn_backbone
from torchvision.models.detection.faster_rcnn import FastRCNNPredictor, TwoMLPHead
from torchvision.models.resnet import BasicBlock, Bottleneck, ResNet
from torchvision.ops.feature_pyramid_network import FeaturePyramidNetwork
from torchvision.ops.misc import FrozenBatchNorm2d

from perception.detector import Detection, Frame
from perception.roi_align import FastGradMultiScaleRoIAlign

#: detectron2's ImageNet/COCO ResNets take BGR images in 0-255 minus this mean, std 1.
DETECTRON2_PIXEL_MEAN_RGB = (123.675 / 255, 116.28 / 255, 103.53 / 255)
DETECTRON2_PIXEL_STD_RGB = (1 / 255, 1 / 255, 1 / 255)

BACKBONES = ("resnet101", "resnet50", "resnet34", "resnet18", "mobilenet_v3_large")
#: torchvision's ResNets: block and blocks per stage
RESNET_STAGES = {"resnet18": (BasicBlock, (2, 2, 2, 2)), "resnet34": (BasicBlock, (3, 4, 6, 3)),
                 "resnet50": (Bottleneck, (3, 4, 6, 3)), "resnet101": (Bottleneck, (3, 4, 23, 3))}
TORCHVISION_RESNET_WIDTH = 64
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


class WeightsError(ValueError):
    """A weights file that cannot initialise the chosen model; the message says what to use."""


@dataclass(frozen=True)
class DetectorModelConfig:
    backbone: str = "resnet18"
    image_size_px: int = 64
    """Size of the images the detector is given (the policy's)."""
    input_scale: int = 2
    """Images are resized to image_size_px * input_scale inside the model."""
    anchor_sizes_px: tuple[float, ...] = (4.0, 8.0, 16.0, 32.0, 64.0)
    """One anchor size per feature level, in pixels of the 64 px image (scaled with input_scale)."""
    aspect_ratios: tuple[float, ...] = (0.5, 1.0, 2.0)
    num_classes: int = 2
    """Background + cube."""
    pretrained: bool = False
    """True when initialised from a weights file: frozen batch norm as in torchvision's references;
    False trains from scratch with trainable batch norm (frozen BN at random init diverges)."""
    trainable_backbone_layers: int = 5
    image_mean: tuple[float, float, float] = IMAGENET_MEAN
    image_std: tuple[float, float, float] = IMAGENET_STD
    stride_in_1x1: bool = False
    """detectron2 / MSRA ResNets put the stride in the first 1x1 conv of a block; set when
    loading their weights so the converted network computes what it was trained to."""
    # Lean RPN / ROI settings: one small object per image.
    rpn_pre_nms_top_n_train: int = 600
    rpn_post_nms_top_n_train: int = 300
    rpn_pre_nms_top_n_test: int = 300
    rpn_post_nms_top_n_test: int = 100
    rpn_batch_size_per_image: int = 128
    box_batch_size_per_image: int = 128
    box_detections_per_img: int = 10
    box_score_thresh: float = 0.01
    box_head_dim: int = 1024
    """Width of the two-layer box head; 1024 is torchvision's (needed to reuse pretrained box
    heads); the CPU preset uses less: with one object per image the head dominates the cost."""
    fpn_channels: int = 256
    """Channels of every FPN map, and so of the RPN head's conv and the ROI features the box head reads.
    256 is torchvision's (needed to reuse pretrained FPN, RPN and box heads). At 128 px the FPN and RPN
    convs at 256 channels cost more than the ResNet-18 under them (docs/experiments.md, "Detector, cpu preset")."""
    backbone_width: int = TORCHVISION_RESNET_WIDTH
    """Channels of the ResNet's stem and first stage; every later stage doubles them, as in torchvision's ResNets
    (64, which pretrained weights need). Half of it is about a quarter of the backbone's multiply-adds."""

    def __post_init__(self) -> None:
        if self.backbone not in BACKBONES:
            raise ValueError(f"unknown backbone {self.backbone!r}; choose one of {BACKBONES}")
        if not isinstance(self.input_scale, int) or self.input_scale < 1:
            raise ValueError(f"input_scale must be an integer >= 1 (64 px x input_scale inside the network), "
                             f"got {self.input_scale!r}")
        if self.num_classes < 2:
            raise ValueError("num_classes counts the background: need >= 2")
        if not isinstance(self.fpn_channels, int) or self.fpn_channels < 1:
            raise ValueError(f"fpn_channels must be an integer >= 1, got {self.fpn_channels!r}")
        if not isinstance(self.backbone_width, int) or self.backbone_width < 1:
            raise ValueError(f"backbone_width must be an integer >= 1, got {self.backbone_width!r}")
        if self.backbone_width != TORCHVISION_RESNET_WIDTH:
            if self.backbone not in RESNET_STAGES:
                raise ValueError(f"backbone_width scales a ResNet; {self.backbone} has its own widths: leave "
                                 f"backbone_width at {TORCHVISION_RESNET_WIDTH}")
            if self.pretrained:
                raise ValueError(f"pretrained weights are torchvision's {self.backbone} at width "
                                 f"{TORCHVISION_RESNET_WIDTH}: set backbone_width={TORCHVISION_RESNET_WIDTH} with "
                                 f"--weights, or train from scratch")

    @property
    def internal_size_px(self) -> int:
        return self.image_size_px * self.input_scale

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "DetectorModelConfig":
        d = dict(d)
        for k in ("anchor_sizes_px", "aspect_ratios", "image_mean", "image_std"):
            if k in d:
                d[k] = tuple(d[k])
        return cls(**d)

    def same_model(self, saved: dict) -> bool:
        """Whether a checkpoint's ``model_config`` builds this model (a field it predates takes its default)."""
        return DetectorModelConfig.from_dict(saved).to_dict() == self.to_dict()


def build_model(cfg: DetectorModelConfig) -> FasterRCNN:
    """A Faster R-CNN with ``cfg.backbone`` + FPN, randomly initialised (load weights after), its
    convolutions channels-last and its ROI pooler ``perception.roi_align``'s."""
    norm = FrozenBatchNorm2d if cfg.pretrained else nn.BatchNorm2d
    trainable = cfg.trainable_backbone_layers
    if cfg.backbone.startswith("resnet"):
        if cfg.backbone_width == TORCHVISION_RESNET_WIDTH:
            backbone = resnet_fpn_backbone(backbone_name=cfg.backbone, weights=None, norm_layer=norm,
                                           trainable_layers=trainable)
        else:
            backbone = _resnet_fpn_extractor(_resnet_of_width(cfg.backbone, cfg.backbone_width, norm), trainable)
        n_levels = 5
        if cfg.stride_in_1x1:
            _move_stride_to_1x1(backbone.body)
    else:
        backbone = mobilenet_backbone(backbone_name=cfg.backbone, weights=None, fpn=True, norm_layer=norm,
                                      trainable_layers=min(trainable, 6))
        n_levels = 3
    if cfg.fpn_channels != backbone.out_channels:
        # the same pyramid (levels, extra max-pool level), narrower: a fresh FPN over the same body outputs
        in_channels = [block[0].in_channels for block in backbone.fpn.inner_blocks]
        backbone.fpn = FeaturePyramidNetwork(in_channels, cfg.fpn_channels, extra_blocks=backbone.fpn.extra_blocks)
        backbone.out_channels = cfg.fpn_channels
    sizes = tuple((s * cfg.input_scale,) for s in cfg.anchor_sizes_px[:n_levels])
    if len(sizes) < n_levels:
        raise ValueError(f"{cfg.backbone} has {n_levels} feature levels: give that many anchor_sizes_px")
    anchors = AnchorGenerator(sizes=sizes, aspect_ratios=(cfg.aspect_ratios,) * n_levels)
    size = cfg.internal_size_px
    box_head = None
    if cfg.box_head_dim != 1024:
        box_head = TwoMLPHead(backbone.out_channels * 7 * 7, cfg.box_head_dim)
    model = FasterRCNN(
        backbone, num_classes=cfg.num_classes if box_head is None else None, min_size=size, max_size=size,
        image_mean=list(cfg.image_mean), image_std=list(cfg.image_std), rpn_anchor_generator=anchors,
        rpn_pre_nms_top_n_train=cfg.rpn_pre_nms_top_n_train, rpn_post_nms_top_n_train=cfg.rpn_post_nms_top_n_train,
        rpn_pre_nms_top_n_test=cfg.rpn_pre_nms_top_n_test, rpn_post_nms_top_n_test=cfg.rpn_post_nms_top_n_test,
        rpn_batch_size_per_image=cfg.rpn_batch_size_per_image, box_batch_size_per_image=cfg.box_batch_size_per_image,
        box_detections_per_img=cfg.box_detections_per_img, box_score_thresh=cfg.box_score_thresh,
        box_head=box_head, box_predictor=None if box_head is None else FastRCNNPredictor(cfg.box_head_dim, cfg.num_classes),
    )
    # torchvision's default pooler (its levels, output size and sampling) with a matrix-product CPU gradient
    pool = model.roi_heads.box_roi_pool
    model.roi_heads.box_roi_pool = FastGradMultiScaleRoIAlign(
        pool.featmap_names, pool.output_size, pool.sampling_ratio,
        canonical_scale=pool.canonical_scale, canonical_level=pool.canonical_level)
    # channels-last convolutions: a training step x1.05-1.06 and batch-32 inference ~x1.1 faster on CPU (docs/experiments.md,
    # "Detector, cpu preset"); loading a state dict keeps the layout, and the weights are the same numbers
    return model.to(memory_format=torch.channels_last)


def _resnet_of_width(name: str, width: int, norm: type[nn.Module]) -> ResNet:
    """torchvision's ResNet ``name`` with ``width`` channels in its stem and first stage instead of 64, each later
    stage doubling them as there, initialised as torchvision initialises its ResNets."""
    block, blocks = RESNET_STAGES[name]
    net = ResNet(block, list(blocks), norm_layer=norm)
    net.inplanes = width
    net.conv1 = nn.Conv2d(3, width, kernel_size=7, stride=2, padding=3, bias=False)
    net.bn1 = norm(width)
    for i, n in enumerate(blocks):
        setattr(net, f"layer{i + 1}", net._make_layer(block, width * 2 ** i, n, stride=1 if i == 0 else 2))
    net.fc = nn.Linear(net.inplanes, 1000)
    for m in net.modules():
        if isinstance(m, nn.Conv2d):
            nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
        elif isinstance(m, nn.BatchNorm2d):
            nn.init.constant_(m.weight, 1)
            nn.init.constant_(m.bias, 0)
    return net


def _move_stride_to_1x1(body: nn.Module) -> None:
    for name, module in body.named_modules():
        if hasattr(module, "conv1") and hasattr(module, "conv2") and hasattr(module, "conv3"):
            s = module.conv2.stride
            if s != (1, 1):
                module.conv1.stride, module.conv2.stride = s, (1, 1)


# ---------------------------------------------------------------------------- weights
def _load_detectron2_pickle(path: Path) -> dict[str, np.ndarray]:
    """detectron2 model-zoo .pkl files are pickled dicts of numpy arrays. Unpickle them with
    only numpy's array constructors allowed: nothing else in the file can run."""
    allowed = {
        ("numpy.core.multiarray", "_reconstruct"), ("numpy._core.multiarray", "_reconstruct"),
        ("numpy", "ndarray"), ("numpy", "dtype"), ("numpy.core.multiarray", "scalar"),
        ("numpy._core.multiarray", "scalar"), ("collections", "OrderedDict"),
    }

    class SafeUnpickler(pickle.Unpickler):
        def find_class(self, module, name):
            if (module, name) in allowed:
                return super().find_class(module, name)
            raise WeightsError(f"{path}: refusing to load {module}.{name} from a weights pickle")

    try:
        with open(path, "rb") as f:
            obj = SafeUnpickler(f, encoding="latin1").load()
    except WeightsError:
        raise
    except (pickle.UnpicklingError, EOFError, ValueError, TypeError, AttributeError, IndexError) as e:
        raise WeightsError(f"{path} is not a readable detectron2 weights pickle ({type(e).__name__}: {e})") from None
    if isinstance(obj, dict) and "model" in obj and isinstance(obj["model"], dict):
        obj = obj["model"]
    if not isinstance(obj, dict):
        raise WeightsError(f"{path} does not hold a detectron2 weights dict")
    return {k: np.asarray(v) for k, v in obj.items()}


def detectron2_to_torchvision(d2: dict[str, Any]) -> dict[str, torch.Tensor]:
    """Rename a detectron2 (Faster/Mask R-CNN, ResNet-FPN) state dict to torchvision's keys.

    Box predictor weights are not carried (detectron2 puts background last and COCO has 80
    classes): the cube predictor is trained afresh. Mask-head weights are dropped."""
    out: dict[str, torch.Tensor] = {}
    stage = {"res2": "layer1", "res3": "layer2", "res4": "layer3", "res5": "layer4"}
    fpn_level = {"2": "0", "3": "1", "4": "2", "5": "3"}

    def norm(prefix_tv: str, prefix_d2: str) -> None:
        for tv_name, d2_name in (("weight", "weight"), ("bias", "bias"), ("running_mean", "running_mean"),
                                 ("running_var", "running_var")):
            if f"{prefix_d2}.{d2_name}" in d2:
                out[f"{prefix_tv}.{tv_name}"] = torch.as_tensor(np.asarray(d2[f"{prefix_d2}.{d2_name}"]))

    for key, value in d2.items():
        t = torch.as_tensor(np.asarray(value))
        parts = key.split(".")
        if key.startswith("backbone.bottom_up.stem.conv1.norm"):
            continue  # handled with its conv
        if key == "backbone.bottom_up.stem.conv1.weight":
            out["backbone.body.conv1.weight"] = t.flip(1)  # BGR input channels -> RGB
            norm("backbone.body.bn1", "backbone.bottom_up.stem.conv1.norm")
        elif key.startswith("backbone.bottom_up.res") and parts[-1] == "weight" and parts[-2] != "norm":
            # backbone.bottom_up.res2.0.conv1.weight / .shortcut.weight
            res, block, conv = parts[2], parts[3], parts[4]
            base = f"backbone.body.{stage[res]}.{block}"
            d2_base = f"backbone.bottom_up.{res}.{block}.{conv}"
            if conv == "shortcut":
                out[f"{base}.downsample.0.weight"] = t
                norm(f"{base}.downsample.1", f"{d2_base}.norm")
            else:
                n = conv[-1]
                out[f"{base}.conv{n}.weight"] = t
                norm(f"{base}.bn{n}", f"{d2_base}.norm")
        elif key.startswith("backbone.fpn_lateral"):
            out[f"backbone.fpn.inner_blocks.{fpn_level[parts[1][-1]]}.0.{parts[2]}"] = t
        elif key.startswith("backbone.fpn_output"):
            out[f"backbone.fpn.layer_blocks.{fpn_level[parts[1][-1]]}.0.{parts[2]}"] = t
        elif key.startswith("proposal_generator.rpn_head.conv"):
            out[f"rpn.head.conv.0.0.{parts[-1]}"] = t
        elif key.startswith("proposal_generator.rpn_head.objectness_logits"):
            out[f"rpn.head.cls_logits.{parts[-1]}"] = t
        elif key.startswith("proposal_generator.rpn_head.anchor_deltas"):
            out[f"rpn.head.bbox_pred.{parts[-1]}"] = t
        elif key.startswith("roi_heads.box_head.fc"):
            out[f"roi_heads.box_head.{parts[2]}.{parts[3]}"] = t
    return out


def is_detectron2_file(path: str | Path) -> bool:
    """detectron2 weights need stride_in_1x1 and their pixel normalisation in the model config."""
    return Path(path).suffix == ".pkl"


def detectron2_model_config(cfg: "DetectorModelConfig") -> "DetectorModelConfig":
    from dataclasses import replace

    return replace(cfg, stride_in_1x1=True, image_mean=DETECTRON2_PIXEL_MEAN_RGB, image_std=DETECTRON2_PIXEL_STD_RGB)


def _classify_state_dict(sd: dict[str, Any]) -> str:
    keys = list(sd)
    if any(k.startswith("backbone.bottom_up.") for k in keys):
        return "detectron2"
    if any(k.startswith("backbone.body.") for k in keys):
        return "torchvision-detection"
    if "conv1.weight" in sd and any(k.startswith("layer1.") for k in keys):
        return "torchvision-classification"
    if any(k.startswith("features.") for k in keys):
        return "torchvision-classification"
    return "unknown"


def read_weights_file(path: str | Path) -> dict[str, torch.Tensor]:
    """A state dict from a local file: torchvision .pth (detection or ImageNet classification,
    loaded with weights_only=True) or a detectron2 .pkl (converted)."""
    path = Path(path)
    if not path.exists():
        raise WeightsError(f"weights file {path} not found")
    if path.suffix == ".pkl":
        return detectron2_to_torchvision(_load_detectron2_pickle(path))
    sd = _torch_load(path, "weights file")
    if isinstance(sd, dict) and "model" in sd and isinstance(sd["model"], dict):
        sd = sd["model"]
    if not isinstance(sd, dict):
        raise WeightsError(f"{path} does not hold a state dict")
    if _classify_state_dict(sd) == "detectron2":
        return detectron2_to_torchvision(sd)
    return sd


def load_pretrained(model: FasterRCNN, state: dict[str, torch.Tensor], source: str = "weights") -> dict:
    """Load what matches into ``model``: a detection state dict fills backbone, FPN, RPN and box
    head; a classification one fills the backbone body. Shapes must match; the cube predictor
    always starts fresh. Returns counts; refuses a file that fits nothing."""
    kind = _classify_state_dict(state)
    if kind == "torchvision-classification":
        state = {f"backbone.body.{k}": v for k, v in state.items() if not k.startswith("fc.")}
    target = model.state_dict()
    loaded, mismatched = {}, []
    for k, v in state.items():
        if k.startswith("roi_heads.box_predictor"):
            continue
        if k.startswith("backbone.body.") and k not in target and not k.endswith("num_batches_tracked"):
            mismatched.append(f"{k} is in the file but not in the model")  # e.g. ResNet-34 blocks into a ResNet-18
        if k in target:
            if tuple(target[k].shape) == tuple(v.shape):
                loaded[k] = v
            else:
                mismatched.append(f"{k}: file {tuple(v.shape)} vs model {tuple(target[k].shape)}")
    body = [k for k in target if k.startswith("backbone.body.") and not k.endswith("num_batches_tracked")]
    body_loaded = sum(k in loaded for k in body)
    if mismatched or body_loaded < 0.9 * len(body):
        detail = "; ".join(mismatched[:3]) if mismatched else f"only {body_loaded} of {len(body)} backbone tensors found"
        raise WeightsError(
            f"{source} does not match this backbone ({detail}). Use weights of the same architecture "
            f"(e.g. a ResNet-101 FPN file for --backbone resnet101) or train from scratch without --weights."
        )
    model.load_state_dict(loaded, strict=False)
    return {"kind": kind, "loaded_tensors": len(loaded), "backbone_tensors": len(body)}


def torchvision_coco_resnet50_state() -> dict[str, torch.Tensor]:
    """torchvision's COCO-pretrained Faster R-CNN ResNet-50 FPN (the closest zoo model to the
    paper's R101); downloads through torchvision's weights API, so it needs internet."""
    from torchvision.models.detection import FasterRCNN_ResNet50_FPN_Weights

    return FasterRCNN_ResNet50_FPN_Weights.COCO_V1.get_state_dict(progress=True)


# ---------------------------------------------------------------------------- inference
def images_to_tensors(images: np.ndarray | list[np.ndarray]) -> list[torch.Tensor]:
    if isinstance(images, np.ndarray) and images.ndim == 3:
        images = [images]
    return [torch.from_numpy(np.ascontiguousarray(im)).permute(2, 0, 1).float().div_(255.0) for im in images]


def weights_fingerprint(state: dict[str, torch.Tensor]) -> str:
    """The SHA-256 of a state dict's names, dtypes, shapes and values (not of the file holding it): the same
    weights give the same fingerprint whatever wrote them, so an evaluation record can say which detector it
    measured even where a retrained one took the same path."""
    h = hashlib.sha256()
    for name in sorted(state):
        t = state[name].detach().cpu().contiguous()
        h.update(f"{name}|{t.dtype}|{tuple(t.shape)}|".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return h.hexdigest()


class FasterRCNNDetector:
    """The real detector behind the Detector protocol: the top-scoring box if its score is at
    least ``score_threshold`` (original 0.98), else a miss. ``weights_sha256``: `weights_fingerprint` of its
    weights."""

    def __init__(self, model: FasterRCNN, config: DetectorModelConfig, score_threshold: float = 0.98,
                 device: str | torch.device = "cpu"):
        if not 0 <= score_threshold <= 1:
            raise ValueError(f"score_threshold must be in [0, 1], got {score_threshold}")
        self.weights_sha256 = weights_fingerprint(model.state_dict())
        self.model = model.to(device).eval()
        self.config = config
        self.score_threshold = score_threshold
        self.device = torch.device(device)

    def reset(self, rng: np.random.Generator) -> None:  # deterministic: nothing to reset
        return None

    @torch.no_grad()
    def predict(self, images: np.ndarray | list[np.ndarray]) -> list[dict[str, np.ndarray]]:
        """Raw predictions (boxes xyxy in image pixels, scores) for uint8 (H, W, 3) images."""
        tensors = [t.to(self.device) for t in images_to_tensors(images)]
        for t in tensors:
            if t.shape[1:] != (self.config.image_size_px, self.config.image_size_px):
                raise ValueError(f"detector expects {self.config.image_size_px}px images, got {tuple(t.shape[1:])}")
        out = self.model(tensors)
        return [{"boxes": o["boxes"].cpu().numpy(), "scores": o["scores"].cpu().numpy()} for o in out]

    def detect_batch(self, images) -> list[Detection]:
        result = []
        for p in self.predict(images):
            if len(p["scores"]) and p["scores"][0] >= self.score_threshold:
                result.append(Detection(True, p["boxes"][0].astype(float), float(p["scores"][0])))
            else:
                result.append(Detection(False, None, float(p["scores"][0]) if len(p["scores"]) else 0.0))
        return result

    def detect(self, frame: Frame) -> Detection:
        return self.detect_batch(frame.image)[0]

    @classmethod
    def from_checkpoint(cls, path: str | Path, score_threshold: float = 0.98, device: str = "cpu") -> "FasterRCNNDetector":
        ckpt = load_checkpoint(path)
        cfg = DetectorModelConfig.from_dict(ckpt["model_config"])
        model = build_model(cfg)
        model.load_state_dict(ckpt["model"])
        return cls(model, cfg, score_threshold, device)


def _torch_load(path: Path, what: str):
    """torch.load(weights_only=True), a truncated or foreign file turned into one WeightsError."""
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # truncated zip, garbage, a pickle of other objects: many kinds
        first = str(e).splitlines()[0][:120] if str(e) else ""
        raise WeightsError(f"{path} is not a readable {what} ({type(e).__name__}: {first}); "
                           f"give another file, or delete it and run `make detector` again") from None


def load_checkpoint(path: str | Path) -> dict:
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no detector checkpoint at {path}; run `make detector`")
    ckpt = _torch_load(path, "detector checkpoint")
    if not isinstance(ckpt, dict) or "model" not in ckpt or "model_config" not in ckpt:
        raise WeightsError(f"{path} is not a detector checkpoint written by `make detector`")
    return ckpt
