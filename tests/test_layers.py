"""The fast layers of ``sb3_crar.layers`` compute what the torch layers they replace compute."""

import pytest
import torch as th
import torch.nn.functional as F
from torch import nn

from sb3_crar.layers import PatchConv2d, WindowMaxPool2d
from sb3_crar.networks import ENCODER_CONVS, conv_stack


def _reference_conv(conv: nn.Conv2d, x: th.Tensor, pad_input, pad_output) -> th.Tensor:
    """ZeroPad2d → Conv2d, then zeros around the output."""
    out = F.conv2d(F.pad(x, pad_input), conv.weight, conv.bias)
    return F.pad(out, pad_output)


@pytest.mark.parametrize("in_channels,kernel", [(1, 2), (3, 2), (1, 3), (2, 1)])
@pytest.mark.parametrize("bias", [True, False])
def test_patch_conv_matches_conv2d_and_its_gradients(in_channels: int, kernel: int, bias: bool):
    th.manual_seed(0)
    pad_input, pad_output = (0, kernel - 1, 0, kernel - 1), (1, 0, 2, 1)
    patch = PatchConv2d(in_channels, 5, kernel, pad_input, pad_output, bias=bias)
    conv = nn.Conv2d(in_channels, 5, kernel, bias=bias)
    conv.load_state_dict(patch.state_dict())  # the same parameter names and shapes
    x = th.rand(4, in_channels, 9, 7, requires_grad=True)
    expected, got = _reference_conv(conv, x, pad_input, pad_output), patch(x)
    assert got.shape == expected.shape == (4, 5, 9 + 3, 7 + 1)
    assert got.is_contiguous(memory_format=th.channels_last)
    th.testing.assert_close(got, expected)
    grad = th.randn_like(expected)
    conv_params: list[th.Tensor] = [x, conv.weight]
    patch_params: list[th.Tensor] = [x, patch.weight]
    if bias:
        assert conv.bias is not None and patch.bias is not None
        conv_params.append(conv.bias)
        patch_params.append(patch.bias)
    for a, b in zip(th.autograd.grad(expected, conv_params, grad), th.autograd.grad(got, patch_params, grad), strict=True):
        th.testing.assert_close(b, a)


def test_patch_conv_draws_the_initial_weights_of_conv2d():
    """From the same seed: the same weights as nn.Conv2d, and the random generator left in the same state."""
    th.manual_seed(0)
    conv = nn.Conv2d(1, 8, 2)
    state = th.random.get_rng_state()
    th.manual_seed(0)
    patch = PatchConv2d(1, 8, 2, (0, 1, 0, 1))
    assert th.equal(state, th.random.get_rng_state())
    assert th.equal(patch.weight, conv.weight) and th.equal(patch.bias, conv.bias)


def test_paper_trunk_with_patch_first_is_the_same_function():
    """The trunk's first convolution as a PatchConv2d that also pads for the second: same outputs and gradients."""
    th.manual_seed(0)
    fast = conv_stack(1, ENCODER_CONVS, patch_first=True)
    th.manual_seed(0)
    plain = conv_stack(1, ENCODER_CONVS)
    assert [type(m).__name__ for m in fast][:5] == ["Identity", "PatchConv2d", "Tanh", "Identity", "Conv2d"]
    assert [type(m).__name__ for m in plain][:5] == ["ZeroPad2d", "Conv2d", "Tanh", "ZeroPad2d", "Conv2d"]
    # the same parameters under the same names, from the same seed
    assert fast.state_dict().keys() == plain.state_dict().keys()
    for key, value in plain.state_dict().items():
        assert th.equal(fast.state_dict()[key], value)
    x = th.rand(6, 1, 48, 48) * 2 - 1
    th.testing.assert_close(fast(x), plain(x))
    grad = th.randn_like(plain(x))
    for a, b in zip(
        th.autograd.grad(plain(x), list(plain.parameters()), grad),
        th.autograd.grad(fast(x), list(fast.parameters()), grad),
        strict=True,
    ):
        th.testing.assert_close(b, a, rtol=1e-4, atol=1e-5)


def test_patch_first_leaves_other_trunks_alone():
    """Not small enough (NatureCNN's 8x8 kernel) or not a "same" convolution first: nothing is replaced."""
    nature = conv_stack(4, [(32, 8, 4), (64, 4, 2)], patch_first=True)
    assert not any(isinstance(m, PatchConv2d) for m in nature)
    wide = conv_stack(8, [(16, 2), (16, 2)], patch_first=True)  # 8 channels x 2x2 = 32 values per output
    assert not any(isinstance(m, PatchConv2d) for m in wide)
    # no zero padding made for the second convolution when the activation does not map 0 to 0
    sigmoid = conv_stack(1, [(4, 2), (4, 2)], activation_fn=nn.Sigmoid, patch_first=True)
    assert isinstance(sigmoid[1], PatchConv2d) and sigmoid[1].pad_output == (0, 0, 0, 0)
    assert isinstance(sigmoid[3], nn.ZeroPad2d)


@pytest.mark.parametrize("kernel,size", [(2, 48), (3, 24), (2, 7), (3, 10)])
@pytest.mark.parametrize("channels_last", [True, False])
def test_window_max_pool_matches_max_pool2d(kernel: int, size: int, channels_last: bool):
    th.manual_seed(0)
    x = th.round(th.randn(3, 5, size, size + 1) * 2) / 2  # many ties
    if channels_last:
        x = x.contiguous(memory_format=th.channels_last)
    pool = WindowMaxPool2d(kernel)
    with th.no_grad():
        got = pool(x)
    assert th.equal(got, F.max_pool2d(x, kernel))
    # with gradient: max_pool2d itself (the gradient of a window goes to its first maximum)
    leaf = x.clone().requires_grad_()
    grad = th.randn_like(got)
    expected = th.autograd.grad(F.max_pool2d(leaf, kernel), leaf, grad)[0]
    assert th.equal(th.autograd.grad(pool(leaf), leaf, grad)[0], expected)


def test_window_max_pool_propagates_nan_like_max_pool2d():
    x = th.zeros(1, 2, 4, 4).contiguous(memory_format=th.channels_last)
    x[0, 1, 2, 3] = float("nan")
    with th.no_grad():
        got = WindowMaxPool2d(2)(x)
    assert th.equal(got.isnan(), F.max_pool2d(x, 2).isnan())
