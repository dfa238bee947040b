"""Reward scaling by the running std of the discounted return (the authors' ``reward_norm``)."""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.envs.transforms import Transform
from torchrl.envs.transforms.rnd import RunningMeanStd

from torchrl_fmirl._validation import get_key


class DiscountedReturnNormalization(Transform):
    """Divides rewards by ``sqrt(Var[R])`` where ``R_t = γ R_{t−1} + r_t`` is the running
    discounted return per environment, reset on ``done`` (as OpenAI's VecNormalize ``ret``
    filter that the authors' code uses). Its whole state lives in ``state_dict()``: the
    statistics as torchrl's ``RunningMeanStd`` buffers, and the running discounted return of the
    open episodes (which the next batch continues) as the module's extra state
    (``get_extra_state``/``set_extra_state``: ``{"returns": tensor}``, or ``{}`` before the first
    call), so a checkpoint of it resumes the normalization exactly.

    Usable in an env (``_step``: reads/writes ``reward`` in the step output) or on batches
    (``forward``: a tensordict with time as its LAST batch dimension, shape ``(*envs, T)``, reads
    and writes ``("next", reward_key)``; returns carry over from one batch to the next, as the
    collector's consecutive batches continue the same episodes).

    Args:
        gamma: discount of the tracked return.
        reward_key, done_key: keys under ``"next"``.
        clip: optional symmetric clip of the normalized reward.
        eps: added to the variance.
        update_stats: update the running statistics on every call (set to ``False`` to
            freeze them, e.g. for evaluation). Transforms inside a ``TransformedEnv`` are not
            in training mode by default, so this flag, not ``.train()``, controls updates.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_fmirl import DiscountedReturnNormalization
        >>> norm = DiscountedReturnNormalization(gamma=0.99)
        >>> batch = TensorDict({"next": {"reward": torch.full((6, 1), 50.0),
        ...                              "done": torch.zeros(6, 1, dtype=torch.bool)}}, batch_size=[6])
        >>> bool(norm(batch)["next", "reward"].abs().max() < 50.0)  # divided by the running return's std
        True
    """

    def __init__(
        self,
        gamma: float = 0.99,
        *,
        reward_key: NestedKey = "reward",
        done_key: NestedKey = "done",
        clip: float | None = None,
        eps: float = 1e-8,
        update_stats: bool = True,
    ):
        if not 0.0 <= gamma <= 1.0:
            raise ValueError(f"gamma must lie in [0, 1], got {gamma}.")
        if clip is not None and not clip > 0:
            raise ValueError(f"clip must be > 0, got {clip}.")
        super().__init__(in_keys=[reward_key], out_keys=[reward_key])
        self.gamma = float(gamma)
        self.done_key = done_key
        self.clip = clip
        self.eps = eps
        self.update_stats = update_stats
        self.return_stats = RunningMeanStd(shape=())
        self._returns: torch.Tensor | None = None

    def _scale(self, reward: torch.Tensor) -> torch.Tensor:
        out = reward / (self.return_stats.var + self.eps).sqrt()
        return out.clamp(-self.clip, self.clip) if self.clip is not None else out

    def _running(self, batch_shape: torch.Size, like: torch.Tensor) -> torch.Tensor:
        if self._returns is None or self._returns.shape != batch_shape:
            self._returns = like.new_zeros(batch_shape)
        elif self._returns.device != like.device or self._returns.dtype != like.dtype:  # e.g. loaded on CPU
            self._returns = self._returns.to(like)
        return self._returns

    # the open episodes' running return is state too: in state_dict() under "_extra_state"
    def get_extra_state(self) -> dict:
        return {} if self._returns is None else {"returns": self._returns.detach().clone()}

    def set_extra_state(self, state: dict) -> None:
        returns = state.get("returns") if isinstance(state, dict) else None
        self._returns = returns.detach().clone() if isinstance(returns, torch.Tensor) else None

    def _load_from_state_dict(self, state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys,
                              error_msgs):
        # a state dict saved before the running return was part of it: the statistics load, the
        # open episodes' return starts from zero
        if prefix + "_extra_state" not in state_dict:
            self._returns = None
            state_dict = {**state_dict, prefix + "_extra_state": {}}
        super()._load_from_state_dict(state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys,
                                      error_msgs)

    @torch.no_grad()
    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        reward = get_key(next_tensordict, self.in_keys[0], "DiscountedReturnNormalization")
        done = next_tensordict.get(self.done_key, torch.zeros_like(reward, dtype=torch.bool))
        ret = self._running(reward.shape, reward) * self.gamma + reward
        if self.update_stats:
            self.return_stats.update(ret)
        self._returns = torch.where(done.reshape(ret.shape), torch.zeros_like(ret), ret)
        next_tensordict.set(self.out_keys[0], self._scale(reward))
        return next_tensordict

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        rkey = ("next", *self._as_tuple(self.in_keys[0]))
        dkey = ("next", *self._as_tuple(self.done_key))
        reward = get_key(tensordict, rkey, "DiscountedReturnNormalization")  # (*envs, T, 1)
        done = get_key(tensordict, dkey, "DiscountedReturnNormalization").reshape(reward.shape)
        steps = tensordict.batch_size[-1] if tensordict.batch_dims else 1
        reward_t = reward.reshape(*tensordict.batch_size, -1) if tensordict.batch_dims else reward.reshape(1, -1)
        done_t = done.reshape(reward_t.shape)
        ret = self._running(reward_t[..., 0, :].shape, reward_t)
        returns = []
        for i in range(steps):
            ret = ret * self.gamma + reward_t[..., i, :]
            returns.append(ret)
            ret = torch.where(done_t[..., i, :], torch.zeros_like(ret), ret)
        self._returns = ret
        if self.update_stats:
            self.return_stats.update(torch.stack(returns))
        tensordict.set(rkey, self._scale(reward))
        return tensordict

    @staticmethod
    def _as_tuple(key: NestedKey) -> tuple:
        return key if isinstance(key, tuple) else (key,)

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return tensordict_reset
