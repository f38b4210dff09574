"""
Layers that compute what a torch layer computes, faster on CPU for the shapes of the paper's encoder.

- :class:`PatchConv2d`: a convolution with few input values per output (the first layer of the paper's trunk reads a
  1-channel image through a 2x2 kernel: 4 values) as one matrix product over its input's patches, optionally with
  zeros around its output (the next convolution's "same" padding, made here instead of by a copy);
- :class:`ToContiguous`: ``contiguous()`` whose backward keeps the gradient channels-last;
- :class:`WindowMaxPool2d`: a non-overlapping max-pooling that, without gradient, takes elementwise maxima of strided
  views of a channels-last input instead of running ``max_pool2d``'s loop (which also records the indices).

Each is tested against the torch layer it replaces (``tests/test_layers.py``); the training step as a whole is tested
against the paper's equations written out (``tests/test_step_equivalence.py``).
"""

from typing import Any

import torch as th
from torch import nn
from torch.nn import functional as F

#: Padding of the four sides of a feature map, in ``F.pad``'s order: ``(left, right, top, bottom)``.
Padding = tuple[int, int, int, int]

#: :class:`PatchConv2d` is used where ``in_channels x kernel_height x kernel_width`` is at most this (above it, a
#: product over patches copies more than oneDNN's convolution computes).
MAX_PATCH_SIZE = 16


class PatchConv2d(nn.Conv2d):
    """
    A stride-1 convolution computed as one matrix product ``patches @ [weight | bias]``, with explicit zero padding
    of its input and, optionally, zeros around its output.

    oneDNN's convolution runs far below the memory bandwidth when each output reads only a few input values (the
    paper's first layer: 1 channel, 2x2 kernel); a product over the patches (one strided copy per kernel element,
    then one matrix product) is faster, and its output is channels-last by construction.
    ``pad_output`` writes zeros around the output, bias included, so that a following activation with f(0) = 0
    (tanh, ReLU) hands the next convolution its zero-padded input without the copy of a ``ZeroPad2d``.
    It is meant for a network's first layer: its backward to the input (which observations do not need) sums one
    full-size gradient per patch row, far slower than oneDNN's (``benchmarks/results/layers.md``, second table).

    The parameters are those of ``nn.Conv2d(in_channels, out_channels, kernel_size, bias=bias)``: the same names and
    shapes, drawn from the random number generator as that layer draws them, so state dicts and seeded initial
    weights do not change.

    :param in_channels: input channels
    :param out_channels: output channels
    :param kernel_size: kernel height and width
    :param pad_input: zero padding of the input ``(left, right, top, bottom)``
    :param pad_output: zeros around the output ``(left, right, top, bottom)``
    :param bias: whether the convolution has a bias
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        kernel_size: int,
        pad_input: Padding = (0, 0, 0, 0),
        pad_output: Padding = (0, 0, 0, 0),
        bias: bool = True,
    ):
        super().__init__(in_channels, out_channels, kernel_size, bias=bias)
        self.pad_input = pad_input
        self.pad_output = pad_output

    def extra_repr(self) -> str:
        return f"{super().extra_repr()}, pad_input={self.pad_input}, pad_output={self.pad_output}"

    def forward(self, x: th.Tensor) -> th.Tensor:
        kh, kw = self.kernel_size
        if any(self.pad_input):
            x = F.pad(x, self.pad_input)
        batch, channels, height, width = x.shape
        rows, cols = height - kh + 1, width - kw + 1
        left, right, top, bottom = self.pad_output
        size = channels * kh * kw + (self.bias is not None)
        shape = (size, batch, top + rows + bottom, left + cols + right)
        # one row of the patch matrix per input value of a kernel position (channel-major, as the weight is
        # flattened), zero where the output is padded; the last row is the bias's 1
        patches = x.new_empty(shape)
        if any(self.pad_output):  # the zero border (four small operations fewer per call without one)
            patches[:, :, :top].zero_()
            patches[:, :, top + rows :].zero_()
            patches[:, :, :, :left].zero_()
            patches[:, :, :, left + cols :].zero_()
        inside = patches[:, :, top : top + rows, left : left + cols]
        for c in range(channels):
            for i in range(kh):
                for j in range(kw):
                    inside[(c * kh + i) * kw + j] = x[:, c, i : i + rows, j : j + cols]
        # the weights as a row-major (size, out_channels) matrix: the product's weight gradient is then computed as
        # patches @ grad, a fast product (for a transposed one, autograd computes (grad^T @ patches^T)^T, much slower)
        weight = self.weight.reshape(self.out_channels, -1).t()
        if self.bias is not None:
            inside[-1] = 1.0
            weight = th.cat([weight, self.bias[None]])
        else:
            weight = weight.contiguous()
        out = th.mm(patches.view(size, -1).t(), weight)  # (batch * H * W, out_channels): NHWC
        return out.view(batch, shape[2], shape[3], self.out_channels).permute(0, 3, 1, 2)


class WindowMaxPool2d(nn.MaxPool2d):
    """
    ``nn.MaxPool2d(kernel_size)`` (stride = kernel size, no padding). Without gradient (the target encoder, acting,
    planning), on a channels-last input, the k x k windows are reduced by k² - 1 elementwise maxima of strided views
    of the NHWC data: the same values, without ``max_pool2d``'s loop over each window and the index of its maximum
    that it records. With gradient it is ``F.max_pool2d``, whose backward gives the gradient of a
    window to its first maximum (elementwise maxima would split it between tied values).

    :param kernel_size: the window's height and width, and the stride
    """

    def __init__(self, kernel_size: int):
        super().__init__(kernel_size)

    def forward(self, x: th.Tensor) -> th.Tensor:
        k = self.kernel_size
        assert isinstance(k, int)
        if x.dim() != 4 or (x.requires_grad and th.is_grad_enabled()):
            return F.max_pool2d(x, k)
        batch, channels, height, width = x.shape
        nhwc = x.permute(0, 2, 3, 1)
        if not nhwc.is_contiguous() or height < k or width < k:
            return F.max_pool2d(x, k)
        rows, cols = height // k, width // k
        windows = nhwc[:, : rows * k, : cols * k].reshape(batch, rows, k, cols, k, channels)
        out = windows[:, :, 0]  # the maximum over the window's rows first (contiguous blocks), then its columns
        for i in range(1, k):
            out = th.maximum(out, windows[:, :, i])
        pooled = out[:, :, :, 0]
        for j in range(1, k):
            pooled = th.maximum(pooled, out[:, :, :, j])
        return pooled.permute(0, 3, 1, 2)


class ToContiguous(th.autograd.Function):
    """``x.contiguous()`` (NCHW) whose backward returns the gradient channels-last, the layout of ``x``, so that the
    backward of the convolutions and poolings before it stays channels-last too (plain ``contiguous`` hands them an
    NCHW gradient, and each layer converts it)."""

    @staticmethod
    def forward(ctx: Any, x: th.Tensor) -> th.Tensor:
        return x.contiguous()

    @staticmethod
    def backward(ctx: Any, grad: th.Tensor) -> th.Tensor:
        return grad.contiguous(memory_format=th.channels_last)
