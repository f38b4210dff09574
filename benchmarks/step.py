"""
Gradient-step benchmark: ``CRAR.train()`` against SB3's ``DQN.train()`` with the same encoder module, and against a
baseline commit of this repository.

Each source tree (this checkout, and the baseline's files from ``git archive``) is timed in a worker process of its
own, with the tree first on its ``sys.path`` (:func:`worker_environment`), so both trees are measured in the same run,
interleaved round by round, each with its own process-wide state (the memory allocator's settings among them). A
worker builds every configuration, fills each replay buffer with random transitions, counts the FLOPs of a step
(``torch.utils.flop_counter``), then answers the parent's timing requests; between rounds it measures its own
1-thread fp32 matrix-multiply rate, so a step's efficiency (achieved GFLOP/s ÷ GEMM GFLOP/s) compares like with like.

Run directly for this table alone::

    python -m benchmarks.step --baseline ed6c3d9            # full size
    python -m benchmarks.step --baseline ed6c3d9 --quick    # seconds
"""

import argparse
import json
import os
import resource
import shlex
import statistics
import subprocess
import sys
import tarfile
import time
from collections import defaultdict
from dataclasses import asdict, dataclass, field
from functools import partial
from io import BytesIO
from pathlib import Path
from typing import Any

from torch.utils._python_dispatch import TorchDispatchMode

from benchmarks.helpers import synchronize

ROOT = Path(__file__).resolve().parents[1]
BASELINE_DIR = ROOT / "benchmarks" / ".baseline"
BATCH_SIZE = 32
SEED = 0
#: Marks the worker's protocol lines on its standard output (anything else it prints is ignored).
PROTOCOL = "@step-worker "
#: Square matrix size of the GEMM rate measurement.
GEMM_SIZE = 512
#: The accepted ``--device`` values: SB3's ``device`` of every model built (``auto``: CUDA where there is one).
DEVICES = ("cpu", "cuda", "auto")

#: Operator groups of the time breakdown, by ATen operator name (a trailing ``*``: a prefix); the rest is "other".
OP_GROUPS: list[tuple[str, tuple[str, ...]]] = [
    ("convolution backward", ("convolution_backward",)),
    ("convolution forward", ("convolution",)),
    # maximum: layers.WindowMaxPool2d without gradient (the target encoder)
    ("max-pooling", ("max_pool2d_with_indices", "max_pool2d_with_indices_backward", "maximum")),
    ("tanh", ("tanh", "tanh_backward")),
    ("matrix products (dense layers, first convolution)", ("mm", "addmm", "bmm")),
    ("memory (copy, fill, pad, cat)", ("copy_", "fill_", "zero_", "constant_pad_nd", "cat", "stack", "_to_copy", "clone")),
    ("optimizer and clipping", ("_foreach*", "linalg_vector_norm")),
    # each a dispatch of its own (a few microseconds), many of them made by the autograd engine
    (
        "views (no data moved)",
        (
            "t",
            "transpose",
            "detach",
            "view",
            "_unsafe_view",
            "slice",
            "select",
            "permute",
            "unsqueeze",
            "squeeze",
            "expand",
            "as_strided",
            "alias",
            "split",
            "split_with_sizes",
            "unflatten",
            "lift_fresh",
        ),
    ),
]


@dataclass
class StepConfig:
    """
    One row of the gradient-step table.

    :param env_id: environment
    :param algo: ``"DQN"`` or ``"CRAR"``
    :param latent: ``"vector 3"`` or ``"structured 3x8x8"``
    :param loss_mode: CRAR's ``loss_mode`` (``"-"`` for DQN)
    :param options: extra CRAR keyword arguments (a tree that does not know one skips the row)
    :param baseline_row: label of the DQN row this row is compared to (None for DQN rows)
    """

    env_id: str
    algo: str
    latent: str
    loss_mode: str = "-"
    options: dict[str, Any] = field(default_factory=dict)
    baseline_row: str | None = None

    @property
    def label(self) -> str:
        """A unique name of the row."""
        extra = " ".join(f"{k}={v}" for k, v in self.options.items())
        return " ".join(p for p in [self.algo, self.env_id.removeprefix("CRAR/"), self.latent, self.loss_mode, extra] if p)


def step_configs(separate_envs: tuple[str, ...], stop_gradient: bool = True) -> list[StepConfig]:
    """
    The rows of the table: per environment, DQN, then CRAR with the paper's semantics (and its stop-gradient variant).

    :param separate_envs: environments on which ``loss_mode="separate"`` (several times slower) is timed too
    :param stop_gradient: add the ``stop_gradient_next=True`` rows
    :return: the configurations, DQN first for each environment
    """
    configs: list[StepConfig] = []
    for env_id in ["CRAR/Catcher-v0", "CRAR/KeyMaze-v0"]:
        dqn = StepConfig(env_id, "DQN", "vector 3")
        configs.append(dqn)
        latents = ["vector 3", "structured 3x8x8"] if env_id == "CRAR/KeyMaze-v0" else ["vector 3"]
        for latent in latents:
            configs.append(StepConfig(env_id, "CRAR", latent, "sum", baseline_row=dqn.label))
            if stop_gradient and latent == "vector 3":
                configs.append(StepConfig(env_id, "CRAR", latent, "sum", {"stop_gradient_next": True}, dqn.label))
            if env_id in separate_envs:
                configs.append(StepConfig(env_id, "CRAR", latent, "separate", baseline_row=dqn.label))
    return configs


# -- inside a worker ------------------------------------------------------------------------------------------------
def build_model(config: StepConfig, buffer_fill: int, learning_starts: int | None = None, device: str = "cpu") -> Any:
    """
    Build a configuration with the ``sb3_crar`` of this process: SB3's DQN with CRAR's encoder (``CRARCnnEncoder``,
    3 features) and CRAR's Q head (dense 20, 50, 20, tanh), or CRAR with the paper's settings; batch 32, RMSprop.

    :param config: the row
    :param buffer_fill: replay buffer size (and ``learning_starts`` unless given)
    :param learning_starts: random transitions collected before training (default ``buffer_fill``)
    :param device: the model's device (SB3's ``device``: ``"cpu"``, ``"cuda"``, ``"auto"``)
    :return: the model, its buffer not filled yet
    """
    import torch as th
    from stable_baselines3 import DQN

    from sb3_crar import CRAR

    try:
        from sb3_crar.networks import CRARCnnEncoder
    except ImportError:  # a base tree from before sb3_crar.networks (6656e61 and older)
        from sb3_crar.policies import CRARCnnEncoder  # type: ignore[attr-defined, no-redef]

    common: dict[str, Any] = dict(
        buffer_size=buffer_fill,
        learning_starts=buffer_fill if learning_starts is None else learning_starts,
        batch_size=BATCH_SIZE,
        seed=SEED,
        device=device,
    )
    if config.algo == "DQN":
        policy_kwargs = dict(
            features_extractor_class=CRARCnnEncoder,
            features_extractor_kwargs=dict(latent_dim=3),
            net_arch=[20, 50, 20],
            activation_fn=th.nn.Tanh,
            normalize_images=True,
            optimizer_class=th.optim.RMSprop,
            optimizer_kwargs=dict(alpha=0.9, eps=1e-4),
        )
        return DQN(
            "CnnPolicy",
            config.env_id,
            learning_rate=5e-4,
            gamma=0.9,
            train_freq=1,  # one gradient step per environment step, as CRAR (DQN's default is 4)
            gradient_steps=1,
            target_update_interval=1000,
            max_grad_norm=1.0,
            policy_kwargs=policy_kwargs,
            **common,
        )
    latent = dict(latent_channels=3) if config.latent.startswith("structured") else dict(latent_dim=3)
    return CRAR(
        "CnnPolicy",
        config.env_id,
        target_update_interval=1000,
        loss_mode=config.loss_mode,
        policy_kwargs=latent,
        **config.options,
        **common,
    )


def gemm_gflops(size: int = GEMM_SIZE, repeats: int = 10, device: str = "cpu") -> float:
    """
    This process's fp32 matrix-multiply rate (best of a few ``size × size`` products) on a device.

    :param size: matrix size
    :param repeats: products timed
    :param device: where the matrices are (the models' device)
    :return: GFLOP/s
    """
    import torch as th
    from stable_baselines3.common.utils import get_device

    a, b = th.randn(size, size, device=get_device(device)), th.randn(size, size, device=get_device(device))
    a @ b
    best = min(_timed(lambda: a @ b) for _ in range(repeats))
    return 2 * size**3 / best / 1e9


def _timed(fn: Any) -> float:
    synchronize()
    start = time.perf_counter()
    fn()
    synchronize()  # a model on a GPU: until its queued work is done
    return time.perf_counter() - start


def op_group(name: str) -> str:
    """
    The :data:`OP_GROUPS` group of an ATen operator.

    :param name: the operator's name, e.g. ``convolution_backward``
    :return: its group, ``"other"`` if none
    """
    for group, names in OP_GROUPS:
        if any(name == n or (n.endswith("*") and name.startswith(n[:-1])) for n in names):
            return group
    return "other"


def breakdown(model: Any, gradient_steps: int) -> dict[str, Any]:
    """
    Where a step's time goes: every ATen operator call of ``gradient_steps`` steps timed around the call
    (:class:`OperatorTimer`), summed per operator group (:data:`OP_GROUPS`).

    :param model: a model ready to train
    :param gradient_steps: steps timed
    :return: ``shares``: group -> fraction of the operators' summed time; ``operators_ms_per_step``: that sum per step
    """
    timer = OperatorTimer()
    with timer:
        model.train(gradient_steps=gradient_steps, batch_size=BATCH_SIZE)
    totals: dict[str, float] = {name: 0.0 for name, _ in OP_GROUPS}
    totals["other"] = 0.0
    for name, seconds in timer.seconds.items():
        totals[op_group(name)] += seconds
    total = sum(totals.values()) or 1.0
    return {
        "shares": {name: value / total for name, value in totals.items()},
        "operators_ms_per_step": 1000.0 * total / gradient_steps,
    }


class OperatorTimer(TorchDispatchMode):
    """
    Wall time of every ATen operator called in the block, summed per operator name (``perf_counter`` around each
    call; the operators an operator calls inside are part of its time). It sees the operators where they run, below
    autograd, the backward pass's included. ``torch.profiler``'s self times, which the table used before, split an
    operator's inner calls into other groups (``max_pool2d``'s backward zero-fill counted as memory traffic); here
    each operator's whole time is charged to it. Each call's time includes the timer's own cost (the operator is
    called again from Python: a few microseconds), which matters for small operators only.
    """

    def __init__(self) -> None:
        super().__init__()
        self.seconds: dict[str, float] = defaultdict(float)

    def __torch_dispatch__(self, func: Any, types: Any, args: Any = (), kwargs: Any = None) -> Any:
        start = time.perf_counter()
        out = func(*args, **(kwargs or {}))
        self.seconds[func.overloadpacket.__name__] += time.perf_counter() - start
        return out


def handle_command(command: dict[str, Any], models: dict[str, Any]) -> dict[str, Any] | None:
    """
    Carry out one command of the worker protocol (what :func:`worker_main` does with each line it reads).

    :param command: the command: ``setup`` (build every configuration on ``command["device"]``, fill its buffer,
        count its FLOPs, warm up), ``time``, ``breakdown`` or ``exit``
    :param models: the worker's models by label, filled by ``setup``
    :return: the answer, None for ``exit``
    """
    import numpy as np
    import torch as th
    from stable_baselines3.common.logger import configure
    from torch.utils.flop_counter import FlopCounterMode

    import sb3_crar

    if command["cmd"] == "setup":
        th.set_num_threads(command["threads"])
        th.manual_seed(SEED)
        np.random.seed(SEED)
        flops: dict[str, float] = {}
        skipped: dict[str, str] = {}
        devices: dict[str, str] = {}
        for raw in command["configs"]:
            config = StepConfig(**raw)
            try:
                model = build_model(config, command["buffer_fill"], device=command.get("device", "cpu"))
            except TypeError as error:  # an option this tree does not have
                skipped[config.label] = str(error)
                continue
            model.learn(command["buffer_fill"])
            model.set_logger(configure(None, [""]))
            with FlopCounterMode(display=False) as counter:
                model.train(gradient_steps=command["k"], batch_size=BATCH_SIZE)
            flops[config.label] = counter.get_total_flops() / command["k"]
            model.train(gradient_steps=command["warmup"], batch_size=BATCH_SIZE)
            models[config.label] = model
            devices[config.label] = str(model.device)
        return {"flops": flops, "skipped": skipped, "devices": devices, "sb3_crar": str(Path(sb3_crar.__file__).parent)}
    if command["cmd"] == "time":
        seconds, faults = {}, {}
        for label, model in models.items():
            before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
            seconds[label] = _timed(partial(model.train, gradient_steps=command["k"], batch_size=BATCH_SIZE))
            faults[label] = (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before) / command["k"]
        return {"seconds": seconds, "page_faults": faults, "gemm_gflops": gemm_gflops(device=command.get("device", "cpu"))}
    if command["cmd"] == "breakdown":
        return {"breakdown": {label: breakdown(models[label], command["k"]) for label in command["labels"]}}
    return None


def worker_main() -> None:
    """The worker loop: read one JSON command per line on stdin, answer on stdout after :data:`PROTOCOL`."""
    models: dict[str, Any] = {}
    for line in sys.stdin:
        answer = handle_command(json.loads(line), models)
        if answer is None:  # exit
            return
        print(PROTOCOL + json.dumps(answer), flush=True)


# -- in the parent --------------------------------------------------------------------------------------------------
def worker_environment(tree: Path) -> dict[str, str]:
    """
    The environment of a worker process that imports the ``sb3_crar`` of ``tree``: this process's, with ``tree`` then
    this checkout (for the ``benchmarks`` package) first on ``PYTHONPATH``, before the installed ``sb3_crar``. Run the
    worker with ``python -m`` from ``tree``: ``-m`` puts the working directory first on ``sys.path``.

    :param tree: a source tree holding ``sb3_crar/`` (this checkout, or a baseline from :func:`checkout_baseline`)
    :return: the environment variables
    """
    env = dict(os.environ)
    paths = [str(tree), str(ROOT), env.get("PYTHONPATH", "")]
    env["PYTHONPATH"] = os.pathsep.join(path for path in paths if path)
    return env


class Worker:
    """
    A worker process timing the configurations with one source tree's ``sb3_crar``.

    :param name: ``"new"`` or ``"baseline"``
    :param tree: the source tree whose ``sb3_crar`` the worker imports (None: this checkout)
    """

    def __init__(self, name: str, tree: Path | None):
        self.name = name
        tree = ROOT if tree is None else tree
        self.process = subprocess.Popen(
            [sys.executable, "-m", "benchmarks.step", "--worker"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
            env=worker_environment(tree),
            cwd=tree,
        )

    def ask(self, command: dict[str, Any]) -> dict[str, Any]:
        """
        Send a command and wait for its answer.

        :param command: the JSON command
        :return: the worker's answer
        """
        assert self.process.stdin is not None and self.process.stdout is not None
        self.process.stdin.write(json.dumps(command) + "\n")
        self.process.stdin.flush()
        for line in self.process.stdout:
            if line.startswith(PROTOCOL):
                return json.loads(line.removeprefix(PROTOCOL))
        raise RuntimeError(f"step worker {self.name!r} exited with code {self.process.wait()}")

    def close(self) -> None:
        """Ask the worker to exit."""
        if self.process.poll() is None:
            assert self.process.stdin is not None
            self.process.stdin.write(json.dumps({"cmd": "exit"}) + "\n")
            self.process.stdin.close()
            self.process.wait(timeout=60)


def checkout_baseline(commit: str) -> Path:
    """
    The files of ``commit`` (``git archive``), extracted once under ``benchmarks/.baseline/<commit>``.

    :param commit: a commit of this repository
    :return: the extracted tree
    """
    sha = subprocess.run(["git", "rev-parse", commit], cwd=ROOT, capture_output=True, text=True, check=True).stdout.strip()
    tree = BASELINE_DIR / sha[:12]
    if not (tree / "sb3_crar" / "__init__.py").exists():
        archive = subprocess.run(["git", "archive", sha, "sb3_crar"], cwd=ROOT, capture_output=True, check=True).stdout
        tree.mkdir(parents=True, exist_ok=True)
        with tarfile.open(fileobj=BytesIO(archive)) as tar:
            tar.extractall(tree, filter="data")
    return tree


def bench_gradient_steps(
    buffer_fill: int,
    k: int,
    warmup: int,
    rounds: int,
    separate_envs: tuple[str, ...],
    threads: int = 1,
    baseline: str | None = None,
    breakdown_steps: int = 0,
    device: str = "cpu",
) -> dict[str, Any]:
    """
    Time ``train(gradient_steps=k)`` of every configuration, round-robin over configurations and trees.

    :param buffer_fill: random transitions in each replay buffer
    :param k: gradient steps per timed call
    :param warmup: gradient steps before timing
    :param rounds: timed calls per configuration and tree
    :param separate_envs: environments with a ``loss_mode="separate"`` row
    :param threads: torch threads of each worker
    :param baseline: a commit to compare with (None: this checkout only)
    :param breakdown_steps: if > 0, time the operators of this many steps of every CRAR row of this checkout
    :param device: the models' device (SB3's ``device``); the GEMM rate is measured there too
    :return: the section of the results
    """
    configs = step_configs(separate_envs)
    trees: dict[str, Path | None] = {"new": None}
    commit = None
    if baseline is not None:
        trees["baseline"] = checkout_baseline(baseline)
        commit = subprocess.run(
            ["git", "rev-parse", "--short", baseline], cwd=ROOT, capture_output=True, text=True, check=True
        ).stdout.strip()
    workers = {name: Worker(name, tree) for name, tree in trees.items()}
    try:
        setup = {
            "cmd": "setup",
            "configs": [asdict(c) for c in configs],
            "buffer_fill": buffer_fill,
            "k": k,
            "warmup": warmup,
            "threads": threads,
            "device": device,
        }
        ready = {name: worker.ask(setup) for name, worker in workers.items()}
        samples: dict[str, dict[str, list[float]]] = {name: {label: [] for label in ready[name]["flops"]} for name in workers}
        gemm: dict[str, list[float]] = {name: [] for name in workers}
        faults: dict[str, dict[str, list[float]]] = {name: {} for name in workers}
        for _ in range(rounds):
            for name, worker in workers.items():
                answer = worker.ask({"cmd": "time", "k": k, "device": device})
                for label, seconds in answer["seconds"].items():
                    samples[name][label].append(1000.0 * seconds / k)
                    faults[name].setdefault(label, []).append(answer["page_faults"][label])
                gemm[name].append(answer["gemm_gflops"])
        shares = {}
        if breakdown_steps > 0:
            crar_rows = [c.label for c in configs if c.label in ready["new"]["flops"]]
            shares = workers["new"].ask({"cmd": "breakdown", "k": breakdown_steps, "labels": crar_rows})["breakdown"]
    finally:
        for worker in workers.values():
            worker.close()

    gemm_rate = {name: statistics.median(values) for name, values in gemm.items()}
    medians = {name: {label: statistics.median(v) for label, v in rows.items()} for name, rows in samples.items()}
    rows = []
    for config in configs:
        label = config.label
        if label not in medians["new"]:
            continue
        ms = medians["new"][label]
        gflop = ready["new"]["flops"][label] / 1e9
        achieved = gflop / (ms / 1000.0)
        base_ms = medians.get("baseline", {}).get(label)
        dqn = config.baseline_row
        rows.append(
            {
                "label": label,
                "env": config.env_id,
                "algo": config.algo,
                "latent": config.latent,
                "loss_mode": config.loss_mode,
                "options": config.options,
                "device": ready["new"]["devices"][label],
                "ms_per_step": ms,
                "min_ms_per_step": min(samples["new"][label]),
                "steps_per_s": 1000.0 / ms,
                "ratio_to_dqn": None if dqn is None else ms / medians["new"][dqn],
                "gflop_per_step": gflop,
                "flop_ratio_to_dqn": None if dqn is None else ready["new"]["flops"][label] / ready["new"]["flops"][dqn],
                "achieved_gflops": achieved,
                "efficiency": achieved / gemm_rate["new"],
                "baseline_ms_per_step": base_ms,
                "speedup_vs_baseline": None if base_ms is None else base_ms / ms,
                "baseline_efficiency": (
                    None
                    if base_ms is None
                    else ready["baseline"]["flops"][label] / 1e9 / (base_ms / 1000.0) / gemm_rate["baseline"]
                ),
                "page_faults_per_step": statistics.median(faults["new"][label]),
                "baseline_page_faults_per_step": (
                    statistics.median(faults["baseline"][label]) if label in faults.get("baseline", {}) else None
                ),
                "samples_ms_per_step": samples["new"][label],
                "baseline_samples_ms_per_step": samples.get("baseline", {}).get(label),
                "time_breakdown": shares[label]["shares"] if label in shares else None,
                "operators_ms_per_step": shares[label]["operators_ms_per_step"] if label in shares else None,
            }
        )
    return {
        "batch_size": BATCH_SIZE,
        "gradient_steps_per_call": k,
        "rounds": rounds,
        "separate_envs": list(separate_envs),
        "buffer_fill": buffer_fill,
        "device": device,
        "baseline_commit": commit,
        "baseline_skipped": ready["baseline"]["skipped"] if "baseline" in ready else {},
        "gemm_gflops": gemm_rate,
        "gemm_size": GEMM_SIZE,
        "breakdown_steps": breakdown_steps,
        "rows": rows,
    }


def _fmt(value: float | None, spec: str = ".2f") -> str:
    return "-" if value is None else format(value, spec)


def markdown_table(section: dict[str, Any]) -> list[str]:
    """
    The gradient-step section of the report.

    :param section: what :func:`bench_gradient_steps` returned
    :return: Markdown lines
    """
    commit = section["baseline_commit"]
    lines = [
        f"Median over {section['rounds']} round-robin rounds of `train(gradient_steps={section['gradient_steps_per_call']})`,"
        f" per gradient step, batch {section['batch_size']}, models on {section.get('device', 'cpu')}; buffers filled "
        f"with {section['buffer_fill']} random transitions. Each source tree runs in a worker process of its own "
        "(`benchmarks.step`), the trees interleaved round by round"
        + (f"; **baseline**: commit `{commit}` (its `sb3_crar/`, from `git archive`)." if commit else ".")
        + " Ratio to DQN: ratio of medians to SB3's DQN with the same encoder module (`CRARCnnEncoder`) and Q head, "
        "in the same worker (for the structured abstract state, whose heads differ, to the vector DQN). GFLOP: "
        "matrix products and convolutions of a step, forward and backward (`torch.utils.flop_counter`). Efficiency: "
        "achieved GFLOP/s ÷ the same worker's fp32 GEMM rate on the models' device (1 thread on the CPU); page faults: "
        "minor faults of the worker per step (`getrusage`), the cost of memory given back to the kernel and taken again "
        f"({GEMM_SIZE}×{GEMM_SIZE} matmul: "
        + ", ".join(f"{name} {rate:.0f} GFLOP/s" for name, rate in section["gemm_gflops"].items())
        + ").",
        "",
        "| env | algo | abstract state | loss mode | option | ms / step | baseline ms / step | speed-up | ratio to DQN "
        "| GFLOP / step | FLOP ratio | GFLOP/s | efficiency | baseline efficiency | page faults / step (baseline) |",
        "|---|---|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in section["rows"]:
        option = ", ".join(f"`{k}={v}`" for k, v in r["options"].items()) or "-"
        speedup = "-" if r["speedup_vs_baseline"] is None else f"{r['speedup_vs_baseline']:.2f}×"
        base_eff = "-" if r["baseline_efficiency"] is None else f"{100 * r['baseline_efficiency']:.0f} %"
        lines.append(
            f"| {r['env']} | {r['algo']} | {r['latent']} | {r['loss_mode']} | {option} | {r['ms_per_step']:.1f} | "
            f"{_fmt(r['baseline_ms_per_step'], '.1f')} | {speedup} | {_fmt(r['ratio_to_dqn'])} | {r['gflop_per_step']:.3f} | "
            f"{_fmt(r['flop_ratio_to_dqn'])} | {r['achieved_gflops']:.1f} | {100 * r['efficiency']:.0f} % | {base_eff} | "
            f"{r['page_faults_per_step']:.0f} ({_fmt(r['baseline_page_faults_per_step'], '.0f')}) |"
        )
    shares = [r for r in section["rows"] if r["time_breakdown"] and r["algo"] == "CRAR" and r["loss_mode"] == "sum"]
    if shares:
        groups = list(shares[0]["time_breakdown"])
        lines += [
            "",
            f"Where a step's time goes: {section['breakdown_steps']} steps of each row of this checkout, every ATen "
            "operator call timed around the call (`step.OperatorTimer`, below autograd, the backward pass included), "
            "share of the operators' summed time per group (`step.OP_GROUPS`); the last columns compare that sum per "
            "step with the row's median step time above. Each call's time includes the timer's own cost (a call from "
            "Python, microseconds), which overstates the groups of many small calls (views, the optimizer's "
            "per-tensor loops, other) and can make the sum exceed the step.",
            "",
            "| row | " + " | ".join(groups) + " | operators' sum, ms / step | ms / step |",
            "|---|" + "---:|" * (len(groups) + 2),
        ]
        for r in shares:
            cells = [f"{100 * r['time_breakdown'][g]:.0f} %" for g in groups]
            cells += [f"{r['operators_ms_per_step']:.1f}", f"{r['ms_per_step']:.1f}"]
            lines.append(f"| {r['label']} | " + " | ".join(cells) + " |")
    return lines


def main(argv: list[str] | None = None) -> None:
    """
    Run the gradient-step benchmark alone and print its table (``--worker``: be a worker).

    :param argv: command-line arguments
    """
    parser = argparse.ArgumentParser(description="CRAR gradient-step benchmark (see the module docstring)")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--baseline", help="a commit to compare with, e.g. ed6c3d9")
    parser.add_argument("--quick", action="store_true", help="a few rounds of single steps")
    parser.add_argument("--threads", type=int, default=1, help="torch threads per worker (default 1)")
    parser.add_argument("--device", default="cpu", choices=DEVICES, help="the models' device (default cpu)")
    parser.add_argument("--output", type=Path, help="also write the section as JSON here")
    args = parser.parse_args(argv)
    if args.worker:
        worker_main()
        return
    sizes = (
        dict(buffer_fill=300, k=1, warmup=1, rounds=3) if args.quick else dict(buffer_fill=1000, k=10, warmup=20, rounds=10)
    )
    section = bench_gradient_steps(
        **sizes,
        separate_envs=(),
        threads=args.threads,
        baseline=args.baseline,
        breakdown_steps=0 if args.quick else 10,
        device=args.device,
    )
    section["command"] = shlex.join(["python", "-m", "benchmarks.step", *(sys.argv[1:] if argv is None else argv)])
    print("\n".join(markdown_table(section)))
    if args.output:
        args.output.write_text(json.dumps(section, indent=2) + "\n")


if __name__ == "__main__":
    main()
