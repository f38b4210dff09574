"""
No-grad speed paths of the CRAR networks: the same functions as the plain modules, computed with less Python overhead
when no gradient is needed (acting, planning, the targets of a gradient step). Each is pinned by a test against the
module it stands for (``tests/test_inference_path.py``).

- :class:`MLP`: the dense layers every head is built of, whose forward skips the module calls;
- :class:`FusedModelStep`: the transition, reward and discount heads of a vector abstract state as one computation,
  what the planner calls at every tree level;
- :class:`InferenceWeights`: tensors derived from parameters (fused weights), rebuilt when the parameters change.
"""

from typing import TYPE_CHECKING, Any

import torch as th
from torch import nn
from torch.nn import functional as F

if TYPE_CHECKING:
    from sb3_crar.networks import ActionConditionedHead


class InferenceWeights:
    """
    Tensors derived from some parameters for inference (e.g. concatenated weights), rebuilt whenever one of the
    parameters changes through an in-place operation on it (an optimizer step, ``load_state_dict``: each bumps the
    parameter's version counter) or moves to another device (which swaps its storage). A write through ``.data``
    (SB3's ``polyak_update`` does so) bumps nothing and is not seen: use it only for parameters that are not written
    that way.

    :param parameters: the parameters the tensors derive from (the same objects live through all of the above)
    :param build: computes the derived tensors from the parameters' current values (called without gradient)
    """

    def __init__(self, parameters: list[nn.Parameter], build: Any):
        self.parameters = parameters
        self.build = build
        self._key: list[tuple[int, int]] | None = None
        self._value: Any = None

    def get(self) -> Any:
        """:return: the derived tensors, up to date with the parameters"""
        key = [(param.data_ptr(), param._version) for param in self.parameters]
        if key != self._key:
            with th.no_grad():
                self._value = self.build()
            self._key = key
        return self._value


class MLP(nn.Sequential):
    """
    Dense layers: an ``nn.Sequential`` of ``Linear`` and activation modules (so its parameters keep the usual names),
    whose forward calls ``F.linear`` and ``th.tanh`` directly instead of calling each module. The same function with
    less Python overhead per layer: these heads are small, and the planner calls them on a few nodes at a time.

    Without gradient (acting, planning, the targets of a step) on a batch of vectors, each layer is one ``th.addmm``
    on the live parameters, read from a list made once (no module attribute lookups, no ``aten::linear`` wrapper).
    Nothing derived from the weights is kept, so every write reaches it, including the ``.data`` copies of SB3's
    ``polyak_update``, which bump no version counter.
    """

    _inference: list[tuple[th.Tensor | None, th.Tensor, bool]] | None = None

    def _inference_layers(self) -> list[tuple[th.Tensor | None, th.Tensor, bool]] | None:
        """:return: ``(bias, weight, tanh after it)`` per linear layer (the parameters themselves), or None when the
        layers are not Linear, each followed by at most one Tanh"""
        layers: list[tuple[th.Tensor | None, th.Tensor, bool]] = []
        previous: type[nn.Module] | None = None
        for module in self:
            kind = type(module)
            if kind is nn.Linear:
                assert isinstance(module, nn.Linear)
                layers.append((module.bias, module.weight, False))
            elif kind is nn.Tanh and previous is nn.Linear:
                layers[-1] = (*layers[-1][:2], True)
            else:
                return None
            previous = kind
        return layers

    def forward(self, x: th.Tensor) -> th.Tensor:
        if x.dim() == 2 and not th.is_grad_enabled():
            if self._inference is None:
                self._inference = self._inference_layers() or []
            if self._inference:
                for bias, weight, tanh in self._inference:
                    x = F.linear(x, weight) if bias is None else th.addmm(bias, x, weight.t())
                    if tanh:
                        x = th.tanh(x)
                return x
        for module in self:
            if isinstance(module, nn.Linear):
                x = F.linear(x, module.weight, module.bias)
            elif isinstance(module, nn.Tanh):
                x = th.tanh(x)
            else:
                x = module(x)
        return x


class FusedModelStep:
    """
    The transition, reward and discount heads of a vector abstract state as one inference-only computation: what the
    planner calls at every tree level, in fewer and larger operations. The same function as the three heads (up to
    floating-point rounding): their first layers, which all read the same input (x, one-hot a), become one matrix
    product whose one-hot part is a row lookup, ``W [x; e_a] + b = W_x x + (W_a^T + b)[a]``; the reward and discount
    networks (of equal depth) then run as one network with block-diagonal weights.

    The fused weights are rebuilt whenever a parameter of the heads changes (:class:`InferenceWeights`: optimizer
    steps and ``load_state_dict`` bump the version counters; a write through ``.data`` would not be seen, and none
    reaches these online heads: the polyak updates write the target networks).

    :param transition: τ's head
    :param reward: ρ's head
    :param discount: g's head
    """

    def __init__(
        self, transition: "ActionConditionedHead", reward: "ActionConditionedHead", discount: "ActionConditionedHead"
    ):
        self.heads = (transition, reward, discount)
        self.weights = InferenceWeights([param for head in self.heads for param in head.parameters()], self._build)

    @staticmethod
    def supports(transition: nn.Module, reward: nn.Module, discount: nn.Module) -> bool:
        """
        :return: whether the three heads are dense tanh networks of a vector abstract state, each with a hidden
            layer, with reward and discount of the same depth (what the fusion handles)
        """
        layers = []
        for head in (transition, reward, discount):
            body = getattr(head, "body", None)
            if not isinstance(body, MLP) or len(getattr(head, "latent_shape", ())) != 1:
                return False
            kinds = [type(m) for m in body]
            if kinds[-1] is not nn.Linear or any(k not in (nn.Linear, nn.Tanh) for k in kinds):
                return False
            if any(kinds[i] is kinds[i + 1] for i in range(len(kinds) - 1)):
                return False
            if kinds.count(nn.Linear) < 2:  # no hidden layer: the fused first layer would be the output, with a tanh
                return False
            layers.append(kinds.count(nn.Linear))
        return layers[1] == layers[2]

    def _build(self) -> dict[str, Any]:
        bodies = [head.body for head in self.heads]
        assert all(isinstance(body, MLP) for body in bodies)  # see supports()
        transition, reward, discount = ([m for m in body.children() if isinstance(m, nn.Linear)] for body in bodies)
        latent = self.heads[0].latent_shape[0]
        first = [transition[0], reward[0], discount[0]]
        weight = th.cat([layer.weight for layer in first])  # (H_τ + H_ρ + H_g, latent + n_actions)
        bias = th.cat([layer.bias for layer in first])
        split, width = transition[0].out_features, weight.shape[0]
        chains: dict[str, list[tuple[th.Tensor, th.Tensor]]] = {
            "transition": [(layer.bias, layer.weight.t().contiguous()) for layer in transition[1:]],
            "reward_discount": [
                (th.cat([r.bias, g.bias]), th.block_diag(r.weight, g.weight).t().contiguous())
                for r, g in zip(reward[1:], discount[1:], strict=True)
            ],
        }
        # Each chain's first layer reads the whole shared hidden layer, with zero weights on the other chain's part
        # (no slicing of the hidden layer).
        for name, rows in (("transition", slice(0, split)), ("reward_discount", slice(split, width))):
            layer_bias, weight_t = chains[name][0]
            padded = weight_t.new_zeros(width, weight_t.shape[1])
            padded[rows] = weight_t
            chains[name][0] = (layer_bias, padded)
        return {
            "first_x": weight[:, :latent].t().contiguous(),
            "first_table": (weight[:, latent:].t() + bias).contiguous(),  # (n_actions, H): W_a^T + b
            **chains,
        }

    def __call__(self, x: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """
        :param x: abstract states ``(batch, latent_dim)``
        :param actions: one action per state ``(batch,)``
        :return: ρ(x, a) ``(batch,)``, g(x, a) ``(batch,)`` and x + τ(x, a)
        """
        w = self.weights.get()
        hidden = th.tanh(th.addmm(w["first_table"].index_select(0, actions.flatten()), x, w["first_x"]))
        out = []
        for chain in (w["transition"], w["reward_discount"]):
            h = hidden
            for j, (bias, weight_t) in enumerate(chain):
                h = th.addmm(bias, h, weight_t)
                if j < len(chain) - 1:
                    h = th.tanh(h)
            out.append(h)
        tau, reward_discount = out
        reward, discount = reward_discount.unbind(1)
        return reward, discount, x + tau
