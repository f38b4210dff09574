"""
Abstract-state figures (the paper's Figs. 4, 6 and 7): every reachable state's abstract state, coloured by its true
state, with the predicted transition of each action drawn as a segment and, in a second panel, the estimated value
max_a Q(x, a) as colour. 2-D and 3-D abstract states; also a callback that logs the figure to TensorBoard.

The figures are drawn on matplotlib's Agg canvas directly (:class:`matplotlib.figure.Figure`, not ``pyplot``): no
display is needed, and importing this module leaves matplotlib's backend as the user set it.
"""

from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import Figure as LoggerFigure

from sb3_crar.metrics import encode_observations, predicted_next_states
from sb3_crar.policies import CRARPolicy


def new_figure(**kwargs: Any) -> Figure:
    """
    A figure on its own Agg canvas, outside ``pyplot`` (so nothing needs closing and the global backend is untouched).

    :param kwargs: keyword arguments of :class:`matplotlib.figure.Figure` (e.g. ``figsize``)
    :return: the figure
    """
    fig = Figure(**kwargs)
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig: Figure, path: str | Path, dpi: int = 110) -> Path:
    """
    Write a figure to a PNG file, creating its folder.

    :param fig: the figure
    :param path: the PNG path
    :param dpi: resolution
    :return: the path
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    return path


def _scatter(ax: Any, points: np.ndarray, **kwargs: Any) -> Any:
    """Scatter 2-D or 3-D points on a 2-D or 3-D axis."""
    return ax.scatter(*(points[:, i] for i in range(points.shape[1])), **kwargs)


def _segment(ax: Any, start: np.ndarray, end: np.ndarray, **kwargs: Any) -> None:
    ax.plot(*(np.array([a, b]) for a, b in zip(start, end, strict=True)), **kwargs)


def abstract_state_figure(
    policy: CRARPolicy,
    observations: np.ndarray,
    labels: list[str] | np.ndarray,
    title: str = "",
    show_transitions: bool = True,
    show_values: bool = True,
) -> Figure:
    """
    Scatter the abstract states of ``observations`` (the first 2 or 3 features of a vector abstract state).

    :param policy: a CRAR policy
    :param observations: raw observations of the states to show, ``(N, *observation_shape)``
    :param labels: a category per state (e.g. "left", "doorway", "right"), used for the colours
    :param title: the figure's title
    :param show_transitions: draw x -> x + τ(x, a) for every action, one grey level per action
    :param show_values: add a panel coloured by max_a Q(x, a)
    :return: the matplotlib figure
    """
    x = encode_observations(policy, observations)
    n_dims = min(x.shape[1], 3)
    if n_dims < 2:
        raise ValueError(f"policy: the abstract state needs at least 2 features to plot, got {x.shape[1]}")
    projection = "3d" if n_dims == 3 else None
    n_panels = 2 if show_values else 1
    fig = new_figure(figsize=(5.5 * n_panels, 5))
    labels = np.asarray(labels)
    ax = fig.add_subplot(1, n_panels, 1, projection=projection)
    for i, category in enumerate(dict.fromkeys(labels.tolist())):
        _scatter(ax, x[labels == category, :n_dims], label=str(category), color=f"C{i}", s=25)
    if show_transitions:
        n_actions = policy.n_actions
        for action in range(n_actions):
            nxt = predicted_next_states(policy, observations, action)[:, :n_dims]
            grey = str(0.15 + 0.6 * action / max(n_actions - 1, 1))
            for start, end in zip(x[:, :n_dims], nxt, strict=True):
                _segment(ax, start, end, color=grey, linewidth=0.7, alpha=0.8)
    ax.set_title(title or "abstract states")
    ax.legend(loc="best", fontsize=8)
    if show_values:
        with th.no_grad():
            q = policy.q_values(policy.encode(th.as_tensor(observations, device=policy.device))).max(dim=1).values
        ax2 = fig.add_subplot(1, 2, 2, projection=projection)
        points = _scatter(ax2, x[:, :n_dims], c=q.cpu().numpy(), cmap="viridis", s=25)
        fig.colorbar(points, ax=ax2, shrink=0.8, label="max_a Q(x, a)")
        ax2.set_title("estimated value")
    fig.tight_layout()
    return fig


def save_abstract_state_figure(path: str | Path, *args, **kwargs) -> Path:
    """
    Write :func:`abstract_state_figure` to a PNG file.

    :param path: the PNG path (folders are created)
    :param args: positional arguments of :func:`abstract_state_figure`
    :param kwargs: keyword arguments of :func:`abstract_state_figure`
    :return: the path
    """
    return save_figure(abstract_state_figure(*args, **kwargs), path)


class AbstractStatePlotCallback(BaseCallback):
    """
    Log the abstract-state figure to TensorBoard (as an image, key ``abstract_states``) every ``plot_freq`` calls.

    :param observations: raw observations of the states to show
    :param labels: a category per state
    :param plot_freq: interval in calls of the callback (environment steps, or gradient steps offline)
    :param verbose: verbosity level
    """

    def __init__(self, observations: np.ndarray, labels: list[str] | np.ndarray, plot_freq: int = 1000, verbose: int = 0):
        super().__init__(verbose)
        self.observations = observations
        self.labels = labels
        self.plot_freq = plot_freq

    def _on_step(self) -> bool:
        if self.n_calls % self.plot_freq == 0:
            policy = self.model.policy
            assert isinstance(policy, CRARPolicy)
            fig = abstract_state_figure(policy, self.observations, self.labels, title=f"step {self.num_timesteps}")
            self.logger.record("abstract_states", LoggerFigure(fig, close=True), exclude=("stdout", "log", "json", "csv"))
            self.logger.dump(self.num_timesteps)
        return True
