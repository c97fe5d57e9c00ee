"""ROI Align whose gradient on CPU is a few matrix products instead of torchvision's one-threaded loop.

torchvision's CPU ``roi_align`` backward visits every ROI, channel, bin and sample in one thread: at the cpu
preset (16 images of 128 px, 32 ROIs each, 64 channels) it took 27 ms a call and 13.6 % of a detector
training step. The forward stays torchvision's. The backward uses that bilinear sampling is separable: for
ROI ``k`` the pooled bin ``(p, q)`` of channel ``c`` is ``sum_{y,x} Ay[k, p, y] * input[b_k, c, y, x] * Ax[k, q, x]``,
where ``Ay`` (``Ax``) holds the weights that the ``sampling_ratio`` sample rows (columns) of each bin give to
the rows (columns) of the map, with torchvision's conventions (samples beyond -1 or the map's size count
zero, the last row and column clamp). So the gradient of image ``b`` is
``sum_{k in b} Ay[k]^T @ grad[k, c] @ Ax[k]``: one batched product for the columns, one product per image
for the rows. The same values as torchvision's up to float rounding (tests/perception/test_roi_align.py),
and deterministic. On other devices, and for adaptive sampling (``sampling_ratio <= 0``), torchvision's own.
"""

from __future__ import annotations

import torch
from torch import Tensor
from torchvision.ops import MultiScaleRoIAlign
from torchvision.ops import roi_align as tv_roi_align
from torchvision.ops.poolers import _convert_to_roi_format, _filter_input, _setup_scales


def _axis_weights(start: Tensor, bin_size: Tensor, grid: int, pooled: int, size: int) -> Tensor:
    """``[K, pooled, size]``: the weight each of ``size`` rows (or columns) of the map has in each of the
    ``pooled`` bins of ROI ``k``, summed over the bin's ``grid`` samples (torchvision's
    ``bilinear_interpolate``: out of [-1, size] a sample counts zero, below 0 it clamps to 0, at the last
    row it takes that row only)."""
    dtype, device = start.dtype, start.device
    p = torch.arange(pooled, dtype=dtype, device=device)
    i = torch.arange(grid, dtype=dtype, device=device)
    pos = (start[:, None, None] + p[None, :, None] * bin_size[:, None, None]
           + (i[None, None, :] + 0.5) * (bin_size / grid)[:, None, None])  # [K, pooled, grid]
    valid = ((pos >= -1.0) & (pos <= size)).to(dtype)
    pos = pos.clamp(min=0)
    low = pos.long()
    last = low >= size - 1
    low = torch.where(last, size - 1, low)
    high = torch.where(last, size - 1, low + 1)
    frac = torch.where(last, torch.zeros_like(pos), pos - low)
    weights = torch.zeros(start.shape[0], pooled, size, dtype=dtype, device=device)
    weights.scatter_add_(2, low, (1.0 - frac) * valid)
    weights.scatter_add_(2, high, frac * valid)
    return weights


class _RoIAlign(torch.autograd.Function):
    @staticmethod
    def forward(ctx, input: Tensor, rois: Tensor, spatial_scale: float, pooled_h: int, pooled_w: int,
                sampling_ratio: int, aligned: bool) -> Tensor:
        ctx.save_for_backward(rois)
        ctx.args = (tuple(input.shape), input.dtype, spatial_scale, pooled_h, pooled_w, sampling_ratio, aligned)
        return torch.ops.torchvision.roi_align(input, rois, spatial_scale, pooled_h, pooled_w, sampling_ratio, aligned)

    @staticmethod
    def backward(ctx, grad: Tensor):
        (rois,) = ctx.saved_tensors
        (n, c, h, w), dtype, scale, ph, pw, ratio, aligned = ctx.args
        grad_input = grad.new_zeros((n, h, c, w))
        if len(rois):
            offset = 0.5 if aligned else 0.0
            x1, y1, x2, y2 = (rois[:, j].to(dtype) * scale - offset for j in range(1, 5))
            roi_w, roi_h = x2 - x1, y2 - y1
            if not aligned:
                roi_w, roi_h = roi_w.clamp(min=1.0), roi_h.clamp(min=1.0)
            ay = _axis_weights(y1, roi_h / ph, ratio, ph, h) / (ratio * ratio)  # [K, PH, H], with 1 / count
            ax = _axis_weights(x1, roi_w / pw, ratio, pw, w)  # [K, PW, W]
            cols = torch.matmul(grad.permute(0, 2, 1, 3), ax[:, None])  # [K, PH, C, W]
            batch = rois[:, 0].long()
            if len(batch) > 1 and not bool((batch[1:] >= batch[:-1]).all()):
                order = torch.argsort(batch, stable=True)
                batch, cols, ay = batch[order], cols[order], ay[order]
            images, counts = torch.unique_consecutive(batch, return_counts=True)
            start = 0
            for b, k in zip(images.tolist(), counts.tolist()):
                rows = ay[start:start + k].reshape(-1, h)  # [k * PH, H]
                torch.mm(rows.t(), cols[start:start + k].reshape(-1, c * w), out=grad_input[b].view(h, c * w))
                start += k
        return grad_input.permute(0, 2, 1, 3), None, None, None, None, None, None


def roi_align(input: Tensor, rois: Tensor, output_size: tuple[int, int], spatial_scale: float = 1.0,
              sampling_ratio: int = -1, aligned: bool = False) -> Tensor:
    """``torchvision.ops.roi_align`` for ``rois`` as a ``[K, 5]`` tensor (batch index, x1, y1, x2, y2)."""
    if input.device.type != "cpu" or sampling_ratio <= 0 or not torch.is_grad_enabled() or not input.requires_grad:
        return tv_roi_align(input, rois, output_size, spatial_scale, sampling_ratio, aligned)
    return _RoIAlign.apply(input, rois, spatial_scale, output_size[0], output_size[1], sampling_ratio, aligned)


class FastGradMultiScaleRoIAlign(MultiScaleRoIAlign):
    """torchvision's ``MultiScaleRoIAlign`` (the same levels, scales and outputs) over this module's
    ``roi_align``; a drop-in for ``FasterRCNN.roi_heads.box_roi_pool``, with no parameters of its own."""

    def forward(self, x: dict[str, Tensor], boxes: list[Tensor], image_shapes: list[tuple[int, int]]) -> Tensor:
        features = _filter_input(x, self.featmap_names)
        if self.scales is None or self.map_levels is None:
            self.scales, self.map_levels = _setup_scales(features, image_shapes, self.canonical_scale,
                                                         self.canonical_level)
        rois = _convert_to_roi_format(boxes)
        levels = self.map_levels(boxes)
        first = features[0]
        result = first.new_zeros((len(rois), first.shape[1]) + tuple(self.output_size))
        for level, (feature, scale) in enumerate(zip(features, self.scales)):
            idx = torch.where(levels == level)[0]
            result[idx] = roi_align(feature, rois[idx], self.output_size, scale, self.sampling_ratio).to(result.dtype)
        return result
