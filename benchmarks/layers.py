"""
Where the CNN encoder's time goes, layer by layer: the forward pass and the forward and backward passes of each
module of the paper's trunk (``CRARCnnEncoder``'s ``trunk``, channels-last as in training), on the key maze's
48x48 images, batch 64 (s and s' of a training batch of 32), 1 torch thread.

Each layer runs on the activations the previous one produced, the gradient of its output random; the backward pass
computes what training computes (the first convolution's weight gradient only: observations need none). Best of
``--repeats`` calls after a warm-up (the best is the least disturbed by other processes on a busy machine), the
FLOPs of convolutions (``torch.utils.flop_counter``), the achieved GFLOP/s and their ratio to the same process's
1-thread GEMM rate::

    python benchmarks/layers.py --output benchmarks/results/layers.md
"""

import argparse
import shlex
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch as th
from gymnasium import spaces
from helpers import count_flops, fmt, machine_description, repeat, table
from step import gemm_gflops

from sb3_crar.allocator import keep_freed_memory
from sb3_crar.policies import CRARCnnEncoder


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


def measure(batch: int, repeats: int) -> tuple[list[Layer], float]:
    """
    Time every layer of the key maze's encoder trunk, then the whole encoder.

    :param batch: images per call
    :param repeats: timed calls per measurement
    :return: one row per layer, and the whole encoder's forward and backward time (ms)
    """
    th.manual_seed(0)
    encoder = CRARCnnEncoder(spaces.Box(0, 1, (1, 48, 48), np.float32))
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

    return rows, best_ms(whole, repeats)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--batch", type=int, default=64, help="images per call (default 64: s and s' of a batch of 32)")
    parser.add_argument("--repeats", type=int, default=30, help="timed calls per measurement (the best is kept)")
    parser.add_argument("--output", type=Path, default=None, help="also write the report here (Markdown)")
    args = parser.parse_args()
    th.set_num_threads(1)
    keep_freed_memory()  # as CRAR does when it sets up a model
    machine = machine_description()
    rows, whole = measure(args.batch, args.repeats)
    gemm = gemm_gflops()
    total = sum(row.forward_backward_ms for row in rows)
    cells = []
    for row in rows:
        rate = row.gflop / (row.forward_backward_ms / 1000.0) if row.gflop > 0 else None
        cells.append(
            [
                str(row.index),
                row.layer,
                row.input,
                fmt(row.forward_ms),
                fmt(row.forward_backward_ms),
                f"{100 * row.forward_backward_ms / total:.0f} %",
                fmt(row.gflop, 3) if row.gflop > 0 else "-",
                fmt(rate, 1),
                "-" if rate is None else f"{100 * rate / gemm:.0f} %",
            ]
        )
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
    command = shlex.join(["python", "benchmarks/layers.py", *sys.argv[1:]])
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
    ]
    report = "\n".join(lines) + "\n"
    print(report)
    if args.output is not None:
        args.output.parent.mkdir(parents=True, exist_ok=True)
        args.output.write_text(report)


if __name__ == "__main__":
    main()
