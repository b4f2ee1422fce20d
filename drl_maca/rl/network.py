"""The paper's policy and value networks (Long et al., ICRA 2018, Sec. IV-B and IV-C).

Both networks share one architecture (the *trunk*) but never share parameters (the paper
found two separate networks to work better)::

    scans (B, 3, 512) -> Conv1d(3->32, k=5, s=2) + ReLU -> Conv1d(32->32, k=3, s=2) + ReLU
                      -> flatten (32 * 126 = 4032) -> Linear(4032->256) + ReLU
    cat(features 256, goal 2, vel 2) -> Linear(260->128) + ReLU
    policy head: Linear(128->2) -> [sigmoid(.) * v_max, tanh(.) * w_max]  (the action mean)
    value head:  Linear(128->1), linear activation

With ``inverse=True`` (not in the paper; session 38) ``conv1`` takes ``2 * frames`` channels: the
frames' normalised ranges, then the same frames' normalised *inverse* ranges ``1 / max(r, floor)``
(:class:`~drl_maca.rl.normalizer.ObsNormalizer` ``inverse_floor`` computes them), which spread
the near field that decides a collision (0.1-0.5 m) over as many units as the whole far field.

The policy's Gaussian has a state-independent log standard deviation (``PolicyNet.log_std``, a
``(2,)`` parameter "updated solely during training"). All inputs must already be normalised
(see :mod:`drl_maca.rl.normalizer`).

Initialisation (not stated in the paper; standard on-policy practice, Andrychowicz et al. 2021,
"What matters in on-policy RL"): orthogonal hidden layers with gain sqrt(2) and zero biases, the
policy output layer with gain 0.01 so that the initial mean is ~(v_max / 2, 0) for every input,
the value output with gain 1.

``init_log_std`` defaults to ``log(0.5)`` for both action dimensions (std 0.5 m/s and
0.5 rad/s). Reason: v lives in an interval of width 1 (``[0, 1]`` m/s) around an initial mean of
0.5. With std 1 (log std 0, the usual PPO default for ``[-1, 1]`` actions) ~62 % of sampled
translational velocities fall outside ``[0, 1]`` and are clipped by the simulator, so most
exploration is wasted on the bounds and the log-probability of the executed action is far from
the one PPO optimises. With std 0.5 ~32 % are clipped while the whole interval is still
explored; the paper's tiny KL target (1.5e-3 per update) then shrinks it gradually.
"""
from __future__ import annotations

import math
from typing import Tuple, Optional, Sequence, Union

import torch
from torch import nn

#: Hidden sizes of the paper's network (Sec. IV-B).
CONV1_CHANNELS = 32
CONV1_KERNEL = 5
CONV1_STRIDE = 2
CONV2_CHANNELS = 32
CONV2_KERNEL = 3
CONV2_STRIDE = 2
FC1_UNITS = 256
FC2_UNITS = 128
GOAL_DIM = 2
VEL_DIM = 2
ACTION_DIM = 2
#: Default initial log standard deviation of the policy (std 0.5; see module docstring).
DEFAULT_INIT_LOG_STD = math.log(0.5)


def conv_output_length(length: int, kernel: int, stride: int) -> int:
    """Output length of an unpadded, undilated 1-D convolution."""
    return (length - kernel) // stride + 1


def flatten_size(num_beams: int) -> int:
    """Number of features after the two convolutions (32 * 126 = 4032 for 512 beams)."""
    l1 = conv_output_length(num_beams, CONV1_KERNEL, CONV1_STRIDE)
    l2 = conv_output_length(l1, CONV2_KERNEL, CONV2_STRIDE)
    return CONV2_CHANNELS * l2


def _check_dims(num_beams: int, frames: int) -> None:
    if int(num_beams) != num_beams or num_beams < CONV1_KERNEL + CONV1_STRIDE * (CONV2_KERNEL - 1):
        raise ValueError(
            f"num_beams must be an integer >= {CONV1_KERNEL + CONV1_STRIDE * (CONV2_KERNEL - 1)} "
            f"(the two convolutions need that many beams), got {num_beams!r}")
    if int(frames) != frames or frames < 1:
        raise ValueError(f"frames must be a positive integer, got {frames!r}")


class _Trunk(nn.Module):
    """Shared architecture (not parameters) of the policy and the value network."""

    def __init__(self, num_beams: int, frames: int, inverse: bool = False):
        super().__init__()
        _check_dims(num_beams, frames)
        if not isinstance(inverse, bool):
            raise ValueError(f"inverse must be True or False (inverse-range input channels), got {inverse!r}")
        self.num_beams = int(num_beams)
        self.frames = int(frames)
        #: conv1 also takes the frames' inverse ranges (``2 * frames`` input channels)
        self.inverse = inverse
        self.conv1 = nn.Conv1d(self.scan_channels, CONV1_CHANNELS, CONV1_KERNEL, stride=CONV1_STRIDE)
        self.conv2 = nn.Conv1d(CONV1_CHANNELS, CONV2_CHANNELS, CONV2_KERNEL, stride=CONV2_STRIDE)
        self.fc1 = nn.Linear(flatten_size(self.num_beams), FC1_UNITS)
        self.fc2 = nn.Linear(FC1_UNITS + GOAL_DIM + VEL_DIM, FC2_UNITS)

    @property
    def scan_channels(self) -> int:
        """Input channels of conv1: ``frames``, or ``2 * frames`` with the inverse ranges."""
        return self.frames * (2 if self.inverse else 1)

    def features(self, scans: torch.Tensor, goal: torch.Tensor, vel: torch.Tensor) -> torch.Tensor:
        """(B, 128) last hidden layer for normalised inputs (scans (B, scan_channels, beams))."""
        x = torch.relu(self.conv1(scans))
        x = torch.relu(self.conv2(x))
        x = torch.relu(self.fc1(x.flatten(1)))
        x = torch.cat((x, goal, vel), dim=1)
        return torch.relu(self.fc2(x))

    def _init_trunk(self, generator: Optional[torch.Generator]) -> None:
        for layer in (self.conv1, self.conv2, self.fc1, self.fc2):
            nn.init.orthogonal_(layer.weight, gain=math.sqrt(2.0), generator=generator)
            nn.init.zeros_(layer.bias)

    def _trunk_architecture(self) -> dict:
        return {
            "num_beams": self.num_beams,
            "frames": self.frames,
            "inverse_channels": self.inverse,
            "conv1": {"channels": CONV1_CHANNELS, "kernel": CONV1_KERNEL, "stride": CONV1_STRIDE},
            "conv2": {"channels": CONV2_CHANNELS, "kernel": CONV2_KERNEL, "stride": CONV2_STRIDE},
            "flatten": flatten_size(self.num_beams),
            "fc1": FC1_UNITS,
            "fc2": FC2_UNITS,
            "goal_dim": GOAL_DIM,
            "vel_dim": VEL_DIM,
        }


def _generator(seed: Optional[int]) -> Optional[torch.Generator]:
    if seed is None:
        return None
    g = torch.Generator()
    g.manual_seed(int(seed))
    return g


def check_v_gain(v_gain) -> float:
    """``v_gain`` as a float; ValueError unless a number in [0.5, 2] (:class:`PolicyNet`)."""
    if (isinstance(v_gain, bool) or not isinstance(v_gain, (int, float))
            or not (math.isfinite(v_gain) and 0.5 <= v_gain <= 2)):
        raise ValueError(f"v_gain must be a number in [0.5, 2] (1 = the paper's mean "
                         f"sigmoid(.) * v_max), got {v_gain!r}")
    return float(v_gain)


class PolicyNet(_Trunk):
    """Gaussian policy of the paper: mean from the network, state-independent log std.

    Args:
        num_beams: laser beams per frame (512).
        frames: consecutive scan frames stacked as input channels (3).
        v_max: translational speed bound [m/s]; mean v = sigmoid(.) * v_gain * v_max.
        w_max: rotational speed bound [rad/s]; mean w = tanh(.) * w_max in (-w_max, w_max).
        v_gain: scale of the v mean (1 = the paper, mean v in (0, v_max)). Above 1 the mean
            reaches v_max before the sigmoid saturates (1.05: at sigmoid(x) = 0.952, x = 3,
            where ``PPOConfig.preact_margin`` 3 stops it); whatever executes the action clips
            it to [0, v_max] (the simulator, :class:`~drl_maca.rl.policy.LearnedPolicy`).
            Not in the paper.
        init_log_std: initial log std, a float (both dims) or a pair (v, w); default log(0.5).
        seed: if given, parameters are initialised from a private ``torch.Generator`` seeded
            with it (reproducible without touching torch's global RNG); otherwise from the
            global RNG.
        inverse: conv1 also takes the frames' inverse ranges (see the module docstring).
    """

    def __init__(self, num_beams: int = 512, frames: int = 3, v_max: float = 1.0,
                 w_max: float = 1.0,
                 init_log_std: Union[float, Sequence[float]] = DEFAULT_INIT_LOG_STD,
                 seed: Optional[int] = None, *, v_gain: float = 1.0, inverse: bool = False,
                 _skip_init: bool = False):
        super().__init__(num_beams, frames, inverse)
        if not (math.isfinite(v_max) and v_max > 0):
            raise ValueError(f"v_max must be a finite positive speed [m/s], got {v_max!r}")
        v_gain = check_v_gain(v_gain)
        if not (math.isfinite(w_max) and w_max > 0):
            raise ValueError(f"w_max must be a finite positive rate [rad/s], got {w_max!r}")
        ls = torch.as_tensor(init_log_std, dtype=torch.float32).flatten()
        if ls.numel() == 1:
            ls = ls.repeat(ACTION_DIM)
        if ls.numel() != ACTION_DIM or not bool(torch.isfinite(ls).all()):
            raise ValueError(
                f"init_log_std must be a finite float or a pair (v, w), got {init_log_std!r}")
        self.v_max = float(v_max)
        self.w_max = float(w_max)
        self.v_gain = v_gain
        self.init_log_std = [float(x) for x in ls]
        self.head = nn.Linear(FC2_UNITS, ACTION_DIM)
        self.log_std = nn.Parameter(ls.clone())
        if _skip_init:  # weights are about to be loaded (model_io): skip the QR decompositions
            return
        g = _generator(seed)
        self._init_trunk(g)
        nn.init.orthogonal_(self.head.weight, gain=0.01, generator=g)
        nn.init.zeros_(self.head.bias)

    def forward(self, scans: torch.Tensor, goal: torch.Tensor, vel: torch.Tensor) -> torch.Tensor:
        """Action mean (B, 2) = (v, w) for normalised inputs (B, frames, beams), (B, 2), (B, 2)."""
        return self.mean_and_preactivation(scans, goal, vel)[0]

    def mean_and_preactivation(self, scans: torch.Tensor, goal: torch.Tensor,
                               vel: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        """(mean (B, 2), pre-activation (B, 2)): the head's outputs before sigmoid / tanh (the
        trainer's ``preact_penalty`` keeps them out of saturation)."""
        out = self.head(self.features(scans, goal, vel))
        v = torch.sigmoid(out[:, 0:1]) * (self.v_gain * self.v_max)
        w = torch.tanh(out[:, 1:2]) * self.w_max
        return torch.cat((v, w), dim=1), out

    def distribution(self, scans: torch.Tensor, goal: torch.Tensor,
                     vel: torch.Tensor) -> torch.distributions.Normal:
        """Diagonal Gaussian N(mean, exp(log_std)); use :func:`log_prob` / :func:`entropy`."""
        mean = self.forward(scans, goal, vel)
        std = torch.exp(self.log_std).expand_as(mean)
        return torch.distributions.Normal(mean, std, validate_args=False)

    def architecture(self) -> dict:
        """JSON-serialisable description used by :mod:`drl_maca.rl.model_io`."""
        arch = self._trunk_architecture()
        arch.update({"action_dim": ACTION_DIM, "v_max": self.v_max, "w_max": self.w_max,
                     "v_gain": self.v_gain,
                     "mean_activation": ["sigmoid*v_gain*v_max", "tanh*w_max"],
                     "log_std": "state-independent parameter (2,)",
                     "init_log_std": list(self.init_log_std)})
        return arch


class ValueNet(_Trunk):
    """State-value network: the policy's architecture with one linear output unit.

    Args:
        num_beams: laser beams per frame (512).
        frames: consecutive scan frames (3).
        seed: optional private initialisation seed (see :class:`PolicyNet`).
        inverse: conv1 also takes the frames' inverse ranges (see :class:`PolicyNet`).
    """

    def __init__(self, num_beams: int = 512, frames: int = 3, seed: Optional[int] = None, *,
                 inverse: bool = False, _skip_init: bool = False):
        super().__init__(num_beams, frames, inverse)
        self.head = nn.Linear(FC2_UNITS, 1)
        if _skip_init:
            return
        g = _generator(seed)
        self._init_trunk(g)
        nn.init.orthogonal_(self.head.weight, gain=1.0, generator=g)
        nn.init.zeros_(self.head.bias)

    def forward(self, scans: torch.Tensor, goal: torch.Tensor, vel: torch.Tensor) -> torch.Tensor:
        """State value (B,) for normalised inputs."""
        return self.head(self.features(scans, goal, vel)).squeeze(-1)

    def architecture(self) -> dict:
        """JSON-serialisable description used by :mod:`drl_maca.rl.model_io`."""
        arch = self._trunk_architecture()
        arch["output"] = 1
        return arch


def _copy_with_conv1(net: _Trunk, frames: int, inverse: bool, conv1_weight: torch.Tensor) -> _Trunk:
    """A copy of ``net`` for ``frames`` / ``inverse`` with every tensor kept but conv1's weight."""
    if isinstance(net, PolicyNet):
        out = PolicyNet(net.num_beams, frames, net.v_max, net.w_max, net.init_log_std,
                        v_gain=net.v_gain, inverse=inverse, _skip_init=True)
    else:
        out = ValueNet(net.num_beams, frames, inverse=inverse, _skip_init=True)
    state = {k: v.detach().clone() for k, v in net.state_dict().items()}
    state["conv1.weight"] = conv1_weight
    out.load_state_dict(state)
    return out.train(net.training)


def widen_frames(net: _Trunk, frames: int) -> _Trunk:
    """A copy of ``net`` (a :class:`PolicyNet` or :class:`ValueNet`) that takes ``frames``
    stacked scans instead of ``net.frames``: the added frames are the *older* ones (inputs are
    oldest first) and enter ``conv1`` with zero weights, so the copy computes exactly what
    ``net`` computes on the newest ``net.frames`` frames, whatever the older frames hold.
    Training then learns how to use them (the gradient of those weights is not zero). With
    inverse channels both blocks (ranges, inverse ranges) get their older frames.

    Not in the paper (3 frames); used to continue a 3-frame model with a longer memory
    (``PPOConfig.frames``). Raises ValueError if ``frames`` < ``net.frames``.
    """
    if not isinstance(net, (PolicyNet, ValueNet)):
        raise TypeError(f"widen_frames takes a PolicyNet or a ValueNet, got {type(net).__name__}")
    _check_dims(net.num_beams, frames)
    old = net.frames
    if frames < old:
        raise ValueError(f"cannot widen a {old}-frame network to {frames} frames (fewer); "
                         f"train a new one instead")
    w = net.conv1.weight.detach()  # (channels, blocks x old frames, kernel)
    blocks = [w[:, i * old:(i + 1) * old] for i in range(2 if net.inverse else 1)]
    zeros = w.new_zeros(w.shape[0], frames - old, w.shape[2])
    return _copy_with_conv1(net, frames, net.inverse, torch.cat([t for b in blocks for t in (zeros, b)], dim=1))


def add_inverse_channels(net: _Trunk) -> _Trunk:
    """A copy of ``net`` (without inverse channels) that also takes the frames' inverse ranges:
    they enter ``conv1`` with zero weights, so the copy computes exactly what ``net`` computes
    whatever they hold, and training learns to use them (``drl-maca distill --inverse-floor``;
    the PPO trainer continues and resumes such a model). Raises ValueError if ``net`` already has them."""
    if not isinstance(net, (PolicyNet, ValueNet)):
        raise TypeError(f"add_inverse_channels takes a PolicyNet or a ValueNet, got {type(net).__name__}")
    if net.inverse:
        raise ValueError("the network already takes inverse-range channels")
    w = net.conv1.weight.detach()
    return _copy_with_conv1(net, net.frames, True, torch.cat((w, torch.zeros_like(w)), dim=1))


def log_prob(dist: torch.distributions.Normal, actions: torch.Tensor) -> torch.Tensor:
    """Log density (B,) of actions (B, 2) under a diagonal Gaussian, summed over dimensions."""
    return dist.log_prob(actions).sum(dim=-1)


def entropy(dist: torch.distributions.Normal) -> torch.Tensor:
    """Entropy (B,) of a diagonal Gaussian, summed over dimensions."""
    return dist.entropy().sum(dim=-1)
