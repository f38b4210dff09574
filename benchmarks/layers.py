"""
Where the CNN encoder's time goes, layer by layer: the forward pass and the forward and backward passes of each
module of the paper's trunk (``CRARCnnEncoder``'s ``trunk``, channels-last as in training), on the key maze's
48x48 images, batch 64 (s and s' of a training batch of 32), 1 torch thread.

Each layer runs on the activations the previous one produced, the gradient of its output random; the backward pass
computes what training computes (the first convolution's weight gradient only: observations need none). Best of
``--repeats`` calls after a warm-up (the best is the least disturbed by other processes on a busy machine), the
FLOPs of convolutions (``torch.utils.flop_counter``), the achieved GFLOP/s and their ratio to the same process's
1-thread GEMM rate.

A second table times each convolution of the trunk with every algorithm PyTorch's CPU build offers for it, on the
same inputs: oneDNN channels-last (what training runs), oneDNN NCHW, PyTorch's own im2col and GEMM
(``torch.backends.mkldnn.set_flags(False)``) in both layouts, ``layers.PatchConv2d``'s product over patches, and
NNPACK (forward only: PyTorch's NNPACK convolution refuses inputs that need a gradient)::

    python -m benchmarks.layers --output benchmarks/results/layers.md
"""

import argparse
import shlex
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np
import torch as th
from gymnasium import spaces

from benchmarks.helpers import count_flops, fmt, machine_description, repeat, table
from benchmarks.step import gemm_gflops
from sb3_crar.allocator import keep_freed_memory
from sb3_crar.layers import PatchConv2d
from sb3_crar.networks import CRARCnnEncoder

#: The convolution algorithms of the second table: (name, layout, oneDNN enabled); PatchConv2d and NNPACK apart.
ALGORITHMS = [
    ("oneDNN", "channels-last", True),
    ("oneDNN", "NCHW", True),
    ("PyTorch im2col + GEMM", "channels-last", False),
    ("PyTorch im2col + GEMM", "NCHW", False),
]


@dataclass
class Layer:
    """One layer's measurements."""

    index: int
    layer: str
    input: str
    forward_ms: float
    forward_backward_ms: float
    gflop: float


def best_ms(fn: Callable[[], object], repeats: int) -> float:
    """
    Best wall time of ``repeats`` calls after one warm-up call.

    :param fn: the function
    :param repeats: timed calls
    :return: milliseconds
    """
    fn()
    return 1000.0 * min(repeat(fn, repeats))


def describe(module: th.nn.Module) -> str:
    """
    A layer's name, with channels and kernel for a convolution.

    :param module: the layer
    :return: e.g. ``Conv2d 8→16, 2×2`` (``PatchConv2d 1→8, 2×2`` for the product over patches)
    """
    if isinstance(module, th.nn.Conv2d):
        height, width = module.kernel_size
        return f"{type(module).__name__} {module.in_channels}→{module.out_channels}, {height}×{width}"
    return type(module).__name__


def measure(encoder: CRARCnnEncoder, batch: int, repeats: int) -> tuple[list[Layer], float, list[th.Tensor]]:
    """
    Time every layer of the key maze's encoder trunk, then the whole encoder.

    :param encoder: the key maze's encoder
    :param batch: images per call
    :param repeats: timed calls per measurement
    :return: one row per layer, the whole encoder's forward and backward time (ms), and the trunk's input and each
        layer's output
    """
    images = th.rand(batch, 1, 48, 48).contiguous(memory_format=th.channels_last)
    inputs = [images * 2.0 - 1.0]
    with th.no_grad():
        for module in encoder.trunk:
            inputs.append(module(inputs[-1]))
    rows: list[Layer] = []
    for index, module in enumerate(encoder.trunk):
        first_conv = index == next(i for i, m in enumerate(encoder.trunk) if isinstance(m, th.nn.Conv2d))
        x = inputs[index].detach().clone().requires_grad_(not first_conv and index > 0)
        gradient = th.randn_like(inputs[index + 1])

        def forward(module: th.nn.Module = module, x: th.Tensor = x) -> None:
            with th.no_grad():
                module(x)

        def forward_backward(module: th.nn.Module = module, x: th.Tensor = x, gradient: th.Tensor = gradient) -> None:
            x.grad = None
            for parameter in module.parameters():
                parameter.grad = None
            output = module(x)
            if output.requires_grad and output is not x:  # an nn.Identity has no backward of its own
                output.backward(gradient)

        flops, _ = count_flops(forward_backward)
        rows.append(
            Layer(
                index=index,
                layer=describe(module),
                input="×".join(str(d) for d in x.shape[1:]),
                forward_ms=best_ms(forward, repeats),
                forward_backward_ms=best_ms(forward_backward, repeats),
                gflop=flops / 1e9,
            )
        )

    def whole() -> None:
        for parameter in encoder.parameters():
            parameter.grad = None
        encoder(images).sum().backward()

    return rows, best_ms(whole, repeats), inputs


@dataclass
class Algorithm:
    """One convolution algorithm's measurements on one layer (``None``: the algorithm cannot compute it)."""

    layer: str
    algorithm: str
    layout: str
    forward_ms: float | None
    forward_backward_ms: float | None
    gflop: float


def measure_algorithms(encoder: CRARCnnEncoder, inputs: list[th.Tensor], repeats: int) -> list[Algorithm]:
    """
    Time each convolution of the trunk with each algorithm PyTorch offers (:func:`time_algorithms`).

    :param encoder: the encoder :func:`measure` timed
    :param inputs: the trunk's input and each layer's output, from :func:`measure`
    :param repeats: timed calls per measurement
    :return: one row per layer and algorithm
    """
    convolutions = [(index, module) for index, module in enumerate(encoder.trunk) if isinstance(module, th.nn.Conv2d)]
    rows: list[Algorithm] = []
    for position, (index, conv) in enumerate(convolutions):
        rows += time_algorithms(conv, inputs[index].detach(), input_gradient=position > 0, repeats=repeats)
    return rows


def time_algorithms(conv: th.nn.Conv2d, unpadded: th.Tensor, input_gradient: bool, repeats: int) -> list[Algorithm]:
    """
    Time one convolution with each algorithm PyTorch offers, same input, same parameters; forward and backward
    compute the gradients training computes. A ``PatchConv2d``'s zero padding (its ``pad_input``) is applied
    beforehand for the other algorithms; its output padding is left out.

    :param conv: the trunk's layer
    :param unpadded: its input
    :param input_gradient: whether training computes the input's gradient (all layers but the first)
    :param repeats: timed calls per measurement
    :return: one row per algorithm
    """
    if isinstance(conv, PatchConv2d):
        padding: tuple[int, int, int, int] = conv.pad_input
        x0, conv_padding = th.nn.functional.pad(unpadded, padding), [0, 0]
    else:
        pad_h, pad_w = (int(side) for side in conv.padding)
        padding, x0, conv_padding = (pad_w, pad_w, pad_h, pad_h), unpadded, [pad_h, pad_w]
    weight0, bias0 = conv.weight.detach(), None if conv.bias is None else conv.bias.detach()
    gradient = th.randn_like(th.nn.functional.conv2d(x0, weight0, bias0, padding=conv_padding))
    # (algorithm, layout, input, layer, oneDNN enabled)
    variants: list[tuple[str, str, th.Tensor, Callable[[th.Tensor], th.Tensor], bool]] = []
    for name, layout, onednn in ALGORITHMS:
        memory_format = th.channels_last if layout == "channels-last" else th.contiguous_format
        weight = weight0.contiguous(memory_format=memory_format).requires_grad_()
        bias = None if bias0 is None else bias0.clone().requires_grad_()
        conv2d = partial(th.nn.functional.conv2d, weight=weight, bias=bias, padding=conv_padding)
        variants.append((name, layout, x0.contiguous(memory_format=memory_format), conv2d, onednn))
    patch = PatchConv2d(conv.in_channels, conv.out_channels, conv.kernel_size[0], pad_input=padding)
    patch.load_state_dict(conv.state_dict())
    variants.append(
        (
            "PatchConv2d (product over patches)",
            "channels-last",
            unpadded.contiguous(memory_format=th.channels_last),
            patch,
            True,
        )
    )
    _, _, x, layer, _ = variants[0]  # the FLOPs of training's computation (oneDNN, channels-last)
    gflop = count_flops(partial(forward_backward, layer, x, gradient, input_gradient))[0] / 1e9
    kernel_height, kernel_width = conv.kernel_size
    shape = f"{conv.in_channels}→{conv.out_channels}, {kernel_height}×{kernel_width}"
    rows = []
    for name, layout, x, layer, onednn in variants:
        with onednn_enabled(onednn):
            times = best_ms(partial(forward_only, layer, x), repeats), best_ms(
                partial(forward_backward, layer, x, gradient, input_gradient), repeats
            )
        rows.append(Algorithm(shape, name, layout, *times, gflop))
    nnpack = partial(th._nnpack_spatial_convolution, x0.contiguous(), weight0.contiguous(), bias0, conv_padding, [1, 1])
    try:
        rows.append(Algorithm(shape, "NNPACK", "NCHW", best_ms(partial(forward_only, nnpack), repeats), None, gflop))
    except RuntimeError:  # NNPACK's own check refuses these shapes
        rows.append(Algorithm(shape, "NNPACK", "NCHW", None, None, gflop))
    return rows


@contextmanager
def onednn_enabled(enabled: bool) -> Iterator[None]:
    """
    Let PyTorch's convolutions use oneDNN or not (its own im2col and GEMM) inside the block.

    :param enabled: whether oneDNN may be used
    """
    previous = bool(th.backends.mkldnn.enabled)
    th.backends.mkldnn.set_flags(enabled)  # (``flags(enabled=...)`` also sets TF32 and warns of Intel GPUs)
    try:
        yield
    finally:
        th.backends.mkldnn.set_flags(previous)


def forward_only(layer: Callable[..., th.Tensor], *inputs: th.Tensor) -> None:
    """
    One forward pass without gradient.

    :param layer: the layer
    :param inputs: its inputs
    """
    with th.no_grad():
        layer(*inputs)


def forward_backward(layer: Callable[[th.Tensor], th.Tensor], x: th.Tensor, gradient: th.Tensor, input_gradient: bool) -> None:
    """
    One forward and backward pass (the parameters' gradients, and the input's where asked).

    :param layer: the layer
    :param x: its input
    :param gradient: the gradient of its output
    :param input_gradient: whether to compute the input's gradient
    """
    x.requires_grad_(input_gradient).grad = None
    layer(x).backward(gradient)


def rate_cells(gflop: float, forward_backward_ms: float | None, gemm: float) -> list[str]:
    """
    The GFLOP/s and share-of-GEMM cells of a measurement.

    :param gflop: its FLOPs (0: none counted)
    :param forward_backward_ms: its forward and backward time (None: not measured)
    :param gemm: the process's GEMM rate, GFLOP/s
    :return: the two cells, ``-`` where there is no rate
    """
    rate = gflop / (forward_backward_ms / 1000.0) if gflop > 0 and forward_backward_ms else None
    return [fmt(rate, 1), "-" if rate is None else f"{100 * rate / gemm:.0f} %"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--batch", type=int, default=64, help="images per call (default 64: s and s' of a batch of 32)")
    parser.add_argument("--repeats", type=int, default=30, help="timed calls per measurement (the best is kept)")
    parser.add_argument("--output", type=Path, default=None, help="also write the report here (Markdown)")
    args = parser.parse_args()
    th.set_num_threads(1)
    keep_freed_memory()  # as CRAR does when it sets up a model
    machine = machine_description()
    th.manual_seed(0)
    encoder = CRARCnnEncoder(spaces.Box(0, 1, (1, 48, 48), np.float32))
    rows, whole, inputs = measure(encoder, args.batch, args.repeats)
    algorithms = measure_algorithms(encoder, inputs, args.repeats)
    gemm = gemm_gflops()
    total = sum(row.forward_backward_ms for row in rows)
    cells = [
        [
            str(row.index),
            row.layer,
            row.input,
            fmt(row.forward_ms),
            fmt(row.forward_backward_ms),
            f"{100 * row.forward_backward_ms / total:.0f} %",
            fmt(row.gflop, 3) if row.gflop > 0 else "-",
            *rate_cells(row.gflop, row.forward_backward_ms, gemm),
        ]
        for row in rows
    ]
    columns = [
        ("#", "r"),
        ("layer", "l"),
        ("input (C×H×W)", "l"),
        ("forward ms", "r"),
        ("forward + backward ms", "r"),
        ("share", "r"),
        ("GFLOP (fwd + bwd)", "r"),
        ("GFLOP/s", "r"),
        ("of GEMM", "r"),
    ]
    algorithm_cells = [
        [
            algo.layer,
            algo.algorithm,
            algo.layout,
            fmt(algo.forward_ms),
            fmt(algo.forward_backward_ms),
            *rate_cells(algo.gflop, algo.forward_backward_ms, gemm),
        ]
        for algo in algorithms
    ]
    algorithm_columns = [
        ("convolution", "l"),
        ("algorithm", "l"),
        ("layout", "l"),
        ("forward ms", "r"),
        ("forward + backward ms", "r"),
        ("GFLOP/s", "r"),
        ("of GEMM", "r"),
    ]
    command = shlex.join(["python", "-m", "benchmarks.layers", *sys.argv[1:]])
    lines = [
        "# The CNN encoder, layer by layer (key maze, 48×48)",
        "",
        f"- Command: `{command}`",
        f"- Machine: {machine['cpu']}, {machine['cpu_count']} logical CPUs, load average at start "
        f"{machine['load_average_at_start']}; torch {th.__version__}, 1 thread",
        f"- Batch {args.batch}, best of {args.repeats} calls; 512×512 GEMM: {gemm:.0f} GFLOP/s",
        "",
        *table(columns, cells),
        "",
        f"Sum of the layers: {total:.1f} ms; the whole encoder (trunk and dense head), forward and backward: "
        f"{whole:.1f} ms.",
        "",
        "## Each convolution with each algorithm PyTorch offers",
        "",
        "The same inputs and parameters as above (the first layer's input zero-padded beforehand, except for "
        "`PatchConv2d`, which pads it itself); forward and backward compute the gradients training computes; GFLOP/s "
        "over the forward and backward passes; `-`: the algorithm refuses the layer (NNPACK's "
        "own shape check) or has no backward of its own (NNPACK's convolution refuses inputs that need a gradient).",
        "",
        *table(algorithm_columns, algorithm_cells),
    ]
    report = "\n".join(lines) + "\n"
    print(report)
    if args.output is not None:
        args.output.parent.mkdir(parents=True, exist_ok=True)
        args.output.write_text(report)


if __name__ == "__main__":
    main()
