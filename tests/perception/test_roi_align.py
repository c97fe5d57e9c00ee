"""perception.roi_align: torchvision's values and gradients, from a cheaper CPU backward."""

import pytest
import torch
from torchvision.ops import MultiScaleRoIAlign
from torchvision.ops import roi_align as tv_roi_align

from perception.frcnn import DetectorModelConfig, build_model
from perception.roi_align import FastGradMultiScaleRoIAlign, roi_align


def _rois(n_images: int, per_image: int, size: float, generator: torch.Generator, shuffle: bool) -> torch.Tensor:
    """Boxes of every scale, some past the map's edges and some under one pixel wide."""
    xy = torch.rand(n_images * per_image, 2, generator=generator) * size * 1.1 - 0.05 * size
    wh = torch.rand(n_images * per_image, 2, generator=generator) ** 3 * size + 0.2
    batch = torch.arange(n_images).repeat_interleave(per_image).float()[:, None]
    rois = torch.cat([batch, xy, xy + wh], dim=1)
    return rois[torch.randperm(len(rois), generator=generator)] if shuffle else rois


@pytest.mark.parametrize("aligned", [False, True])
@pytest.mark.parametrize("shuffle", [False, True])
def test_values_and_input_gradients_are_torchvisions(aligned, shuffle):
    g = torch.Generator().manual_seed(0)
    feature = torch.randn(3, 5, 12, 9, generator=g)
    rois = _rois(3, 7, 40.0, g, shuffle)
    rois = rois[rois[:, 0] != 1]  # an image without ROIs gets no gradient
    grad = torch.randn(len(rois), 5, 7, 7, generator=g)
    results = []
    for fn in (tv_roi_align, roi_align):
        x = feature.clone().requires_grad_()
        out = fn(x, rois, (7, 7), 0.25, 2, aligned)
        out.backward(grad)
        results.append((out.detach(), x.grad))
    (out_tv, grad_tv), (out, grad_in) = results
    assert torch.equal(out, out_tv)
    assert grad_in[1].abs().max() == 0
    torch.testing.assert_close(grad_in, grad_tv, rtol=1e-5, atol=1e-5)


def test_the_gradient_is_the_derivative_of_the_forward():
    g = torch.Generator().manual_seed(1)
    x = torch.randn(2, 3, 6, 7, dtype=torch.float64, generator=g, requires_grad=True)
    rois = _rois(2, 3, 28.0, g, shuffle=True).double()
    assert torch.autograd.gradcheck(lambda t: roi_align(t, rois, (3, 2), 0.25, 2), (x,))


def test_the_pooler_gives_torchvisions_pooled_features_and_gradients_on_every_level():
    g = torch.Generator().manual_seed(2)
    shapes = [(512, 512)] * 4  # levels: 224 px boxes map to the stride-16 map, smaller ones lower
    features = {str(i): torch.randn(4, 8, 128 >> i, 128 >> i, generator=g) for i in range(4)}
    boxes = []
    for _ in range(4):
        xy = torch.rand(20, 2, generator=g) * 200
        wh = torch.rand(20, 2, generator=g) * 500 + 1
        boxes.append(torch.cat([xy, (xy + wh).clamp(max=512)], dim=1))
    pooled, grads = [], []
    for pool in (MultiScaleRoIAlign(["0", "1", "2", "3"], 7, 2), FastGradMultiScaleRoIAlign(["0", "1", "2", "3"], 7, 2)):
        leaves = {k: v.clone().requires_grad_() for k, v in features.items()}
        out = pool(leaves, boxes, shapes)
        out.backward(torch.ones_like(out))
        pooled.append(out.detach())
        grads.append([leaves[k].grad for k in sorted(leaves)])
    assert torch.equal(pooled[0], pooled[1])
    levels = MultiScaleRoIAlign(["0", "1", "2", "3"], 7, 2)
    levels(features, boxes, shapes)
    assert len(set(levels.map_levels(boxes).tolist())) >= 3, "the boxes should reach several levels"
    for a, b in zip(*grads):
        torch.testing.assert_close(b, a, rtol=1e-5, atol=1e-5)


def test_build_model_trains_with_this_pooler_and_channels_last_convolutions():
    """The same losses and gradients as torchvision's pooler over NCHW convolutions, in float64 (in float32
    the layouts round differently, ~1e-3 of the first conv's gradient after the whole network)."""
    torch.manual_seed(0)
    cfg = DetectorModelConfig(backbone="resnet18", fpn_channels=16, box_head_dim=32)
    model = build_model(cfg).train()
    assert isinstance(model.roi_heads.box_roi_pool, FastGradMultiScaleRoIAlign)
    conv = model.backbone.body.layer1[0].conv1.weight
    assert conv.is_contiguous(memory_format=torch.channels_last) and not conv.is_contiguous()
    reference = build_model(cfg).train()
    reference.roi_heads.box_roi_pool = MultiScaleRoIAlign(["0", "1", "2", "3"], 7, 2)
    reference = reference.to(memory_format=torch.contiguous_format)
    reference.load_state_dict(model.state_dict())
    fresh = build_model(cfg)
    fresh.load_state_dict(model.state_dict())
    assert fresh.backbone.body.layer1[0].conv1.weight.is_contiguous(memory_format=torch.channels_last), \
        "loading a state dict keeps the layout"
    images = [torch.rand(3, 64, 64, generator=torch.Generator().manual_seed(i), dtype=torch.float64) for i in range(2)]
    targets = [{"boxes": torch.tensor([[10.0, 12.0, 22.0, 25.0]], dtype=torch.float64),
                "labels": torch.ones(1, dtype=torch.int64)}] * 2
    losses, grads = [], []
    for m in (reference.double(), model.double()):
        torch.manual_seed(1)  # the same sampled proposals
        loss = sum(m(images, targets).values())
        m.zero_grad()
        loss.backward()
        losses.append(loss.item())
        grads.append({name: p.grad.clone() for name, p in m.named_parameters() if p.grad is not None})
    assert losses[1] == pytest.approx(losses[0], rel=1e-12)
    assert grads[1].keys() == grads[0].keys() and len(grads[0]) > 50
    for name in grads[0]:
        torch.testing.assert_close(grads[1][name], grads[0][name], rtol=1e-9, atol=1e-12, msg=name)
