import pickle

import numpy as np
import pytest
import torch
import torchvision

from perception.detector import Detector, Frame
from perception.frcnn import (
    DetectorModelConfig, FasterRCNNDetector, WeightsError, build_model, detectron2_model_config,
    detectron2_to_torchvision, load_pretrained,
    read_weights_file,
)

torch.set_num_threads(2)


def _batch(n=2, size=64):
    g = torch.Generator().manual_seed(0)
    images = [torch.rand(3, size, size, generator=g) for _ in range(n)]
    targets = [{"boxes": torch.tensor([[20.0, 22.0, 31.0, 33.0]]), "labels": torch.tensor([1])} for _ in range(n - 1)]
    targets.append({"boxes": torch.zeros((0, 4)), "labels": torch.zeros((0,), dtype=torch.int64)})  # a negative
    return images, targets


def _one_step(cfg):
    model = build_model(cfg)
    model.train()
    images, targets = _batch()
    losses = model(images, targets)
    loss = sum(losses.values())
    assert torch.isfinite(loss)
    loss.backward()
    grads = [p.grad for p in model.parameters() if p.requires_grad and p.grad is not None]
    assert grads and all(torch.isfinite(g).all() for g in grads)
    return model


@pytest.mark.parametrize("preset", ["smoke", "cpu"])
def test_presets_build_and_take_a_training_step(preset):
    from perception.detector_stage import DETECTOR_PRESETS

    _one_step(DETECTOR_PRESETS[preset].model)


def test_paper_preset_resnet101_builds_and_takes_a_training_step():
    from perception.detector_stage import DETECTOR_PRESETS

    cfg = DETECTOR_PRESETS["paper"].model
    assert cfg.backbone == "resnet101" and cfg.internal_size_px == 256
    model = _one_step(cfg)
    # anchors of 4 / 8 / 16 px at 64 px are 16 / 32 / 64 at the internal 256 px
    assert model.rpn.anchor_generator.sizes[:3] == ((16.0,), (32.0,), (64.0,))


@pytest.mark.parametrize("backbone", ["resnet18", "mobilenet_v3_large"])
def test_fpn_channels_set_the_width_of_every_pyramid_map_the_rpn_and_the_roi_features(backbone):
    cfg = DetectorModelConfig(backbone=backbone, box_head_dim=64, fpn_channels=32)
    model = _one_step(cfg)
    model.eval()
    with torch.no_grad():
        maps = model.backbone(torch.rand(1, 3, 128, 128))
    assert len(maps) == (5 if backbone == "resnet18" else 3)  # the same levels as torchvision's 256-wide FPN
    assert {m.shape[1] for m in maps.values()} == {32}
    assert model.rpn.head.conv[0][0].in_channels == 32
    assert model.roi_heads.box_head.fc6.in_features == 32 * 7 * 7
    wide = build_model(DetectorModelConfig(backbone=backbone, box_head_dim=64))
    assert wide.backbone.out_channels == 256 and wide.roi_heads.box_head.fc6.in_features == 256 * 7 * 7
    with pytest.raises(ValueError, match="fpn_channels"):
        DetectorModelConfig(fpn_channels=0)


def test_backbone_width_scales_the_resnets_stem_and_every_stage_and_the_fpn_reads_the_narrower_maps():
    narrow = DetectorModelConfig(box_head_dim=64, fpn_channels=32, backbone_width=16)
    model = _one_step(narrow)
    body = model.backbone.body
    assert body.conv1.out_channels == 16 and body.bn1.num_features == 16
    assert [getattr(body, f"layer{i}")[-1].conv2.out_channels for i in (1, 2, 3, 4)] == [16, 32, 64, 128]
    assert [b[0].in_channels for b in model.backbone.fpn.inner_blocks] == [16, 32, 64, 128]
    model.eval()
    with torch.no_grad():
        maps = model.backbone(torch.rand(1, 3, 128, 128))
    assert [m.shape[-1] for m in maps.values()] == [32, 16, 8, 4, 2]  # the same pyramid as at width 64
    # torchvision's initialisation: conv weights with the fan-out kaiming spread, batch norm at 1 / 0
    std = body.layer3[0].conv1.weight.std().item()
    assert std == pytest.approx((2 / (64 * 9)) ** 0.5, rel=0.1)
    assert torch.all(body.layer3[0].bn1.weight == 1)
    # width 64 is torchvision's ResNet itself: the same tensors, names and shapes
    wide = build_model(DetectorModelConfig(box_head_dim=64, fpn_channels=32)).backbone.body
    reference = torchvision.models.resnet18()
    assert {k: v.shape for k, v in wide.state_dict().items()} == {
        k: v.shape for k, v in reference.state_dict().items() if not k.startswith("fc.")}
    n_narrow = sum(p.numel() for p in body.parameters())
    assert n_narrow < sum(p.numel() for p in wide.parameters()) / 10  # a quarter of the channels squared: /16
    with pytest.raises(ValueError, match="backbone_width"):
        DetectorModelConfig(backbone_width=0)
    with pytest.raises(ValueError, match="own widths"):
        DetectorModelConfig(backbone="mobilenet_v3_large", backbone_width=32)
    with pytest.raises(ValueError, match="backbone_width=64 with --weights"):
        DetectorModelConfig(pretrained=True, backbone_width=32)


def test_a_checkpoint_config_saved_before_a_field_existed_is_the_same_model():
    """A model_config saved before fpn_channels existed builds the 256-wide FPN it was trained with: a run
    resumes instead of being refused as another model; a config that differs in a field is another model."""
    cfg = DetectorModelConfig(box_head_dim=256)
    saved = cfg.to_dict()
    del saved["fpn_channels"]
    saved["anchor_sizes_px"] = list(saved["anchor_sizes_px"])  # as a JSON record holds it
    assert cfg.same_model(saved)
    assert not DetectorModelConfig(box_head_dim=256, fpn_channels=64).same_model(saved)
    assert not DetectorModelConfig(box_head_dim=128).same_model(saved)


def test_scratch_models_have_trainable_batch_norm():
    model = build_model(DetectorModelConfig(backbone="resnet18", pretrained=False))
    assert isinstance(model.backbone.body.bn1, torch.nn.BatchNorm2d)
    pre = build_model(DetectorModelConfig(backbone="resnet18", pretrained=True))
    assert isinstance(pre.backbone.body.bn1, torchvision.ops.misc.FrozenBatchNorm2d)


def test_imagenet_classification_weights_load_into_the_backbone(tmp_path):
    net = torchvision.models.resnet18(weights=None)
    path = tmp_path / "resnet18_imagenet.pth"
    torch.save(net.state_dict(), path)
    model = build_model(DetectorModelConfig(backbone="resnet18", pretrained=True))
    info = load_pretrained(model, read_weights_file(path))
    assert info["kind"] == "torchvision-classification"
    torch.testing.assert_close(model.backbone.body.layer3[1].conv2.weight, net.layer3[1].conv2.weight)
    torch.testing.assert_close(model.backbone.body.bn1.running_var, net.bn1.running_var)


def test_detection_weights_load_everything_but_the_predictor(tmp_path):
    cfg = DetectorModelConfig(backbone="resnet18", pretrained=True)
    source = build_model(cfg)
    path = tmp_path / "det.pth"
    torch.save({"model": source.state_dict()}, path)
    model = build_model(cfg)
    load_pretrained(model, read_weights_file(path))
    for k, v in source.state_dict().items():
        if not k.startswith("roi_heads.box_predictor"):
            torch.testing.assert_close(model.state_dict()[k], v)
    assert not torch.equal(model.roi_heads.box_predictor.cls_score.weight, source.roi_heads.box_predictor.cls_score.weight)


def test_weights_of_another_backbone_are_refused_with_a_message(tmp_path):
    path = tmp_path / "r18.pth"
    torch.save(torchvision.models.resnet18(weights=None).state_dict(), path)
    model = build_model(DetectorModelConfig(backbone="resnet34", pretrained=True))
    with pytest.raises(WeightsError, match="does not match this backbone"):
        load_pretrained(model, read_weights_file(path), source=str(path))
    bigger = build_model(DetectorModelConfig(backbone="resnet18", pretrained=True))
    path34 = tmp_path / "r34.pth"
    torch.save(torchvision.models.resnet34(weights=None).state_dict(), path34)
    with pytest.raises(WeightsError, match="in the file but not in the model"):
        load_pretrained(bigger, read_weights_file(path34))  # same shapes, more blocks: still refused
    with pytest.raises(WeightsError, match="not found"):
        read_weights_file(tmp_path / "missing.pth")


def _detectron2_state(model) -> dict[str, np.ndarray]:
    """Write a torchvision ResNet-FPN Faster R-CNN's tensors under detectron2's names (its
    model-zoo layout: backbone.bottom_up.resN.i.convK(.norm), shortcut, fpn_lateralN / fpn_outputN,
    proposal_generator.rpn_head.*, roi_heads.box_head.fcN)."""
    sd = {k: v.detach().numpy().copy() for k, v in model.state_dict().items()}
    d2 = {}
    stages = {"layer1": "res2", "layer2": "res3", "layer3": "res4", "layer4": "res5"}
    for k, v in sd.items():
        p = k.split(".")
        if k.startswith("backbone.body.conv1"):
            d2["backbone.bottom_up.stem.conv1.weight"] = v
        elif k.startswith("backbone.body.bn1"):
            d2[f"backbone.bottom_up.stem.conv1.norm.{p[-1]}"] = v
        elif k.startswith("backbone.body.layer"):
            res, block = stages[p[2]], p[3]
            if p[4].startswith("conv"):
                d2[f"backbone.bottom_up.{res}.{block}.{p[4]}.weight"] = v
            elif p[4].startswith("bn"):
                d2[f"backbone.bottom_up.{res}.{block}.conv{p[4][-1]}.norm.{p[-1]}"] = v
            elif p[4] == "downsample":
                d2[f"backbone.bottom_up.{res}.{block}.shortcut." + ("weight" if p[5] == "0" else f"norm.{p[-1]}")] = v
        elif k.startswith("backbone.fpn.inner_blocks"):
            d2[f"backbone.fpn_lateral{int(p[3]) + 2}.{p[-1]}"] = v
        elif k.startswith("backbone.fpn.layer_blocks"):
            d2[f"backbone.fpn_output{int(p[3]) + 2}.{p[-1]}"] = v
        elif k.startswith("rpn.head.conv"):
            d2[f"proposal_generator.rpn_head.conv.{p[-1]}"] = v
        elif k.startswith("rpn.head.cls_logits"):
            d2[f"proposal_generator.rpn_head.objectness_logits.{p[-1]}"] = v
        elif k.startswith("rpn.head.bbox_pred"):
            d2[f"proposal_generator.rpn_head.anchor_deltas.{p[-1]}"] = v
        elif k.startswith("roi_heads.box_head"):
            d2[f"roi_heads.box_head.{p[2]}.{p[3]}"] = v
    d2["roi_heads.box_predictor.cls_score.weight"] = np.zeros((81, 1024), np.float32)  # COCO: 80 + bg
    return d2


def test_detectron2_checkpoint_converts_to_torchvision_layout(tmp_path):
    cfg = detectron2_model_config(DetectorModelConfig(backbone="resnet50", pretrained=True))
    source = build_model(cfg)
    with torch.no_grad():
        for p in source.parameters():
            p.normal_()
    path = tmp_path / "model_final_r50_fpn.pkl"
    with open(path, "wb") as f:
        pickle.dump({"model": _detectron2_state(source), "__author__": "test"}, f)
    model = build_model(cfg)
    info = load_pretrained(model, read_weights_file(path), source=str(path))
    assert info["kind"] == "torchvision-detection"
    target = model.state_dict()
    for k, v in source.state_dict().items():
        if k == "backbone.body.conv1.weight":  # detectron2's stem reads BGR: channels flipped to RGB
            torch.testing.assert_close(target[k], v.flip(1))
        elif not k.startswith("roi_heads.box_predictor") and not k.endswith("num_batches_tracked"):
            torch.testing.assert_close(target[k], v, msg=k)
    # MSRA-style blocks: the stride sits in the first 1x1 conv
    assert model.backbone.body.layer2[0].conv1.stride == (2, 2) and model.backbone.body.layer2[0].conv2.stride == (1, 1)


def test_weights_pickle_that_runs_code_is_refused(tmp_path):
    class Evil:
        def __reduce__(self):
            import os

            return (os.getcwd, ())

    path = tmp_path / "evil.pkl"
    path.write_bytes(pickle.dumps({"model": {"x": Evil()}}))
    with pytest.raises(WeightsError, match="refusing to load posix.getcwd"):  # a WeightsError: the CLI's one line
        read_weights_file(path)


def test_converter_drops_mask_and_predictor_heads():
    out = detectron2_to_torchvision({"roi_heads.mask_head.mask_fcn1.weight": np.zeros(3),
                                     "roi_heads.box_predictor.bbox_pred.weight": np.zeros(3)})
    assert out == {}


def test_inference_class_satisfies_the_detector_protocol():
    cfg = DetectorModelConfig(backbone="resnet18", input_scale=1, box_head_dim=64)
    det = FasterRCNNDetector(build_model(cfg), cfg, score_threshold=1.0)
    assert isinstance(det, Detector)
    image = np.zeros((64, 64, 3), np.uint8)
    d = det.detect(Frame(image))
    assert not d.detected and d.box_xyxy is None  # nothing scores >= 1.0
    assert len(det.detect_batch(np.stack([image, image]))) == 2
    with pytest.raises(ValueError, match="64px images"):
        det.detect(Frame(np.zeros((32, 32, 3), np.uint8)))


@pytest.mark.parametrize("input_scale", [2, 4])
def test_detected_box_is_mapped_back_to_the_64px_frame(input_scale):
    """The model runs on the image upscaled x input_scale; a box its heads put at the upscaled
    resolution comes back in the 64 px frame's coordinates (box / scale), on the hit path."""
    cfg = DetectorModelConfig(backbone="resnet18", input_scale=input_scale, box_head_dim=64)
    model = build_model(cfg)
    internal = cfg.internal_size_px
    box_internal = torch.tensor([[20.0, 44.0, 64.0, 88.0]]) * (internal / 128)  # well inside the upscaled image
    seen_sizes = []

    def roi_heads(features, proposals, image_sizes, targets=None):  # the heads' output, at the model's input size
        seen_sizes.extend(image_sizes)
        return [{"boxes": box_internal.clone(), "scores": torch.tensor([0.995]), "labels": torch.tensor([1])}
                for _ in image_sizes], {}

    model.roi_heads.forward = roi_heads
    det = FasterRCNNDetector(model, cfg, score_threshold=0.99)
    image = np.full((64, 64, 3), 90, np.uint8)
    d = det.detect(Frame(image))
    assert seen_sizes == [(internal, internal)]  # the model did run on the upscaled image
    assert d.detected and d.score == pytest.approx(0.995)
    np.testing.assert_allclose(d.box_xyxy, box_internal[0].numpy() / input_scale, atol=1e-4)
    assert np.all(d.box_xyxy >= 0) and np.all(d.box_xyxy <= 64)
    # detect_batch: the same mapping for every image of a batch
    for d in det.detect_batch(np.stack([image, image])):
        np.testing.assert_allclose(d.box_xyxy, box_internal[0].numpy() / input_scale, atol=1e-4)
