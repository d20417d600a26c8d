"""An autoregressive relaxed Bernoulli distribution: a MADE conditioned on a context.

WBU uses one kind of distribution over latent bits for the latent transition
``P̄(z' | z, a)``, the latent prior (stationary / initial distribution) and the belief
``b̄(z | β)`` ([Thesis §5.4.1]; [WBU code]): a *relaxed Bernoulli* (binary concrete,
Maddison et al. 2017) per bit, whose logit depends on a context and on the previous bits
through a masked autoregressive MLP (MADE, Germain et al. 2015).

Bit ``i`` is drawn as ``y_i = sigmoid((l_i + L_i) / λ)`` with logistic noise
``L_i = log U - log(1 - U)``, temperature ``λ`` and logit ``l_i = MADE(c, y_<i)_i``. Its
density on ``(0, 1)`` is the binary-concrete density

    q(y_i | l_i) = λ e^{l_i} y_i^{-λ-1} (1 - y_i)^{-λ-1} / (e^{l_i} y_i^{-λ} + (1 - y_i)^{-λ})²,

which this module evaluates in the numerically safer form
``log λ + log f_L(λ·logit(y_i) - l_i) - log y_i - log(1 - y_i)`` with
``log f_L(x) = -x - 2 softplus(-x)`` (the logistic log-density). The joint density is the
product over bits — exact, computed in one network pass, because the MADE's masks make
``l_i`` a function of ``y_<i`` only (the autoregressive change of variables has a
triangular Jacobian; there is no constant-Jacobian shortcut). Sampling takes ``d`` sequential steps that
together cost one network pass (step ``i`` computes only the units of degree ``i``). At zero temperature the
relaxed bits become hard bits with
``P(b_i = 1 | b_<i) = sigmoid(l_i)``: :meth:`AutoregressiveRelaxedBernoulliDistribution.sample_hard`
draws them and :meth:`~AutoregressiveRelaxedBernoulliDistribution.log_prob_hard` scores them.

Examples:
    >>> import torch
    >>> made = AutoregressiveRelaxedBernoulli(3, 4, hidden=(16,), temperature=0.5)
    >>> dist = made(torch.randn(2, 4))
    >>> y = dist.rsample((5,))
    >>> y.shape, dist.log_prob(y).shape
    (torch.Size([5, 2, 3]), torch.Size([5, 2]))
    >>> bool(((y > 0) & (y < 1)).all())
    True
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.distributions import Distribution, constraints

from torchrl_statebelief.modules.common import EMPTY_SHAPE

__all__ = [
    "AutoregressiveRelaxedBernoulli",
    "AutoregressiveRelaxedBernoulliDistribution",
    "binary_concrete_log_prob",
    "binary_concrete_log_prob_from_logit",
    "logistic_noise",
]


def binary_concrete_log_prob(value: Tensor, logits: Tensor, temperature: float) -> Tensor:
    """Elementwise log-density of the binary concrete (relaxed Bernoulli) distribution.

    Args:
        value: points in ``(0, 1)``; clamped to ``[eps, 1 - eps]`` of their dtype.
        logits: the Bernoulli logits ``l`` (broadcast against ``value``).
        temperature: ``λ > 0``.

    Returns:
        ``log q(value | logits)``, elementwise (no sum over bits).

    Examples:
        >>> import torch
        >>> y, l, lam = torch.tensor(0.3, dtype=torch.float64), torch.tensor(0.7, dtype=torch.float64), 0.5
        >>> numerator = lam * l.exp() * y ** (-lam - 1) * (1 - y) ** (-lam - 1)
        >>> by_hand = numerator / (l.exp() * y ** -lam + (1 - y) ** -lam) ** 2
        >>> bool(torch.isclose(binary_concrete_log_prob(y, l, lam).exp(), by_hand))
        True
    """
    eps = torch.finfo(value.dtype).eps
    value = value.clamp(eps, 1.0 - eps)
    return binary_concrete_log_prob_from_logit(torch.log(value) - torch.log1p(-value), logits, temperature)


def binary_concrete_log_prob_from_logit(logit_value: Tensor, logits: Tensor, temperature: float) -> Tensor:
    """The same density at ``y = sigmoid(u)``, from ``u = logit(y)``: finite where ``y`` rounds to 0 or 1.

    ``log q(y) = log λ + log f_L(λu - l) - log y - log(1 - y)`` with ``-log y = softplus(-u)``,
    ``-log(1 - y) = softplus(u)`` and ``log f_L(x) = -x - 2 softplus(-x)``.

    Examples:
        >>> import torch
        >>> u = torch.tensor([-3.0, 0.5, 40.0])
        >>> binary_concrete_log_prob_from_logit(u, torch.zeros(3), 0.1).isfinite().all().item()
        True
    """
    noise = temperature * logit_value - logits
    return (
        math.log(temperature)
        - noise
        - 2.0 * F.softplus(-noise)
        + F.softplus(-logit_value)
        + F.softplus(logit_value)
    )


def logistic_noise(shape: torch.Size, like: Tensor) -> Tensor:
    """Standard logistic noise ``log U - log(1 - U)``, ``U ~ U(0, 1)``, of ``like``'s dtype and device."""
    eps = torch.finfo(like.dtype).eps
    u = torch.rand(shape, dtype=like.dtype, device=like.device).clamp(eps, 1.0 - eps)
    return torch.log(u) - torch.log1p(-u)


class MaskedLinear(nn.Linear):
    """A linear layer whose weight is multiplied by a fixed 0/1 mask (MADE's connectivity).

    Args:
        in_features: input size.
        out_features: output size.
        mask: ``[out_features, in_features]`` 0/1 tensor.

    Keyword Args:
        bias: whether the layer has a bias. Defaults to ``True``.

    Examples:
        >>> import torch
        >>> layer = MaskedLinear(2, 2, torch.tensor([[1.0, 0.0], [1.0, 1.0]]))
        >>> layer.masked_weight()[0, 1].item() == 0
        True
    """

    def __init__(self, in_features: int, out_features: int, mask: Tensor, *, bias: bool = True) -> None:
        super().__init__(in_features, out_features, bias=bias)
        if mask.shape != (out_features, in_features):
            raise ValueError(f"mask must have shape {(out_features, in_features)}, got {tuple(mask.shape)}.")
        self.register_buffer("mask", mask.to(self.weight.dtype))

    def masked_weight(self) -> Tensor:
        """The effective weight ``weight * mask``."""
        return self.weight * self.mask

    def forward(self, x: Tensor) -> Tensor:
        return F.linear(x, self.masked_weight(), self.bias)


class AutoregressiveRelaxedBernoulli(nn.Module):
    """A MADE that maps a context to an autoregressive relaxed Bernoulli over ``[0, 1]^d``.

    The first hidden layer reads the context (unmasked, so every bit may depend on it) and
    the bits (masked); the next layers and the output layer are masked so that logit ``i``
    depends on the context and on bits ``0..i-1`` only. Hidden units get degrees
    ``k mod d`` (MADE's cyclic assignment).

    Args:
        event_dim: the number of bits ``d`` (≥ 1).
        context_dim: the size of the conditioning vector (0 for an unconditional
            distribution; pass a ``[*B, 0]`` context).

    Keyword Args:
        hidden: hidden layer widths (at least one). Defaults to ``(128, 128)`` (the authors').
        temperature: the relaxation temperature ``λ > 0``.
        activation: the hidden activation class. Defaults to :class:`torch.nn.ELU`.
        logit_clip: soft bound ``c`` on the logits, ``l ↦ c · tanh(l / c)`` (the authors' belief MADE
            uses 7): no bit's probability saturates beyond ``sigmoid(±c)``, so gradients keep reaching
            every bit. ``None`` (default): raw logits.

    Raises:
        ValueError: a non-positive size, temperature or logit clip, or no hidden layer.

    Examples:
        >>> import torch
        >>> made = AutoregressiveRelaxedBernoulli(2, 3, hidden=(8,), temperature=0.67)
        >>> dist = made(torch.zeros(4, 3))
        >>> dist.batch_shape, dist.event_shape
        (torch.Size([4]), torch.Size([2]))
        >>> dist.sample_hard((10,)).unique().tolist() in ([0.0], [1.0], [0.0, 1.0])
        True
    """

    def __init__(
        self,
        event_dim: int,
        context_dim: int,
        *,
        hidden: Sequence[int] = (128, 128),
        temperature: float,
        activation: type[nn.Module] = nn.ELU,
        logit_clip: float | None = None,
    ) -> None:
        super().__init__()
        if isinstance(event_dim, bool) or not isinstance(event_dim, int) or event_dim < 1:
            raise ValueError(f"event_dim must be a positive int, got {event_dim!r}.")
        if isinstance(context_dim, bool) or not isinstance(context_dim, int) or context_dim < 0:
            raise ValueError(f"context_dim must be a non-negative int, got {context_dim!r}.")
        hidden = tuple(int(h) for h in hidden)
        if not hidden or min(hidden) < 1:
            raise ValueError(f"hidden must hold at least one positive width, got {hidden!r}.")
        if not float(temperature) > 0.0:
            raise ValueError(f"temperature must be > 0, got {temperature!r}.")
        if logit_clip is not None and not float(logit_clip) > 0.0:
            raise ValueError(f"logit_clip must be > 0 or None, got {logit_clip!r}.")
        self.logit_clip = None if logit_clip is None else float(logit_clip)
        self.event_dim = event_dim
        self.context_dim = context_dim
        self.hidden = hidden
        self.temperature = float(temperature)
        self.activation = activation()

        d = event_dim
        input_degrees = torch.arange(1, d + 1)
        degrees = [torch.arange(h) % d for h in hidden]
        self.context_layer = nn.Linear(context_dim, hidden[0]) if context_dim > 0 else None
        self.first_bias = nn.Parameter(torch.zeros(hidden[0])) if context_dim == 0 else None
        first_mask = (degrees[0][:, None] >= input_degrees[None, :]).float()
        self.event_layer = MaskedLinear(d, hidden[0], first_mask, bias=False)
        layers = []
        for previous, current in zip(degrees[:-1], degrees[1:], strict=True):
            mask = (current[:, None] >= previous[None, :]).float()
            layers.append(MaskedLinear(len(previous), len(current), mask))
        self.hidden_layers = nn.ModuleList(layers)
        output_mask = (input_degrees[:, None] > degrees[-1][None, :]).float()
        self.output_layer = MaskedLinear(hidden[-1], d, output_mask)
        # sampling computes the units of degree i at pass i only (see _sample_bits): each layer's units sorted
        # by degree, and how many have degree <= i
        for layer, degree in enumerate(
            degrees
        ):  # buffers, not state: they follow .to() and stay out of checkpoints
            self.register_buffer(f"_unit_order_{layer}", torch.argsort(degree, stable=True), persistent=False)
        self._degree_ends = [torch.bincount(degree, minlength=d).cumsum(0).tolist() for degree in degrees]

    def extra_repr(self) -> str:
        return (
            f"event_dim={self.event_dim}, context_dim={self.context_dim}, hidden={self.hidden}, "
            f"temperature={self.temperature}, logit_clip={self.logit_clip}"
        )

    def _tensors(self, detach: bool) -> list[tuple[Tensor, Tensor | None]]:
        """The effective (masked) weights and biases of the layers after the first."""
        out = [(layer.masked_weight(), layer.bias) for layer in [*self.hidden_layers, self.output_layer]]
        out.insert(0, (self.event_layer.masked_weight(), None))
        if detach:
            out = [(w.detach(), None if b is None else b.detach()) for w, b in out]
        return out

    def forward(
        self, context: Tensor, *, detach_parameters: bool = False
    ) -> AutoregressiveRelaxedBernoulliDistribution:
        """The distribution conditioned on ``context`` ``[*B, context_dim]``.

        Args:
            context: the conditioning vectors.

        Keyword Args:
            detach_parameters: build the distribution on detached copies of the weights, so that
                gradients reach ``context`` and samples but never this module's parameters (a
                frozen model). Defaults to ``False``.

        Raises:
            ValueError: ``context``'s last dimension is not ``context_dim``.
        """
        if context.ndim < 1 or context.shape[-1] != self.context_dim:
            raise ValueError(
                f"{type(self).__name__} expects a context of shape [*B, {self.context_dim}], "
                f"got {tuple(context.shape)}."
            )
        if self.context_layer is not None:
            weight, bias = self.context_layer.weight, self.context_layer.bias
            if detach_parameters:
                weight, bias = weight.detach(), bias.detach()
            context_term = F.linear(context, weight, bias)
        else:
            bias = self.first_bias.detach() if detach_parameters else self.first_bias
            context_term = bias.expand(*context.shape[:-1], bias.shape[0])
        return AutoregressiveRelaxedBernoulliDistribution(
            context_term,
            self._tensors(detach_parameters),
            self.activation,
            self.temperature,
            self.event_dim,
            logit_clip=self.logit_clip,
            unit_orders=[
                (getattr(self, f"_unit_order_{layer}"), ends) for layer, ends in enumerate(self._degree_ends)
            ],
        )


class AutoregressiveRelaxedBernoulliDistribution(Distribution):
    """The distribution an :class:`AutoregressiveRelaxedBernoulli` returns for a context.

    ``batch_shape`` is the context's batch shape, ``event_shape`` is ``(d,)``. ``rsample`` is
    reparameterised (gradients reach the context and the MADE's weights), ``log_prob`` is the
    exact joint density (one pass), ``sample_hard`` / ``log_prob_hard`` are the
    zero-temperature (binary) counterparts.

    Not constructed directly: call the module.

    Examples:
        >>> import torch
        >>> dist = AutoregressiveRelaxedBernoulli(2, 1, hidden=(4,), temperature=0.5)(torch.zeros(3, 1))
        >>> dist.rsample((6,)).shape, dist.sample_hard().shape, dist.log_prob_hard(torch.ones(2)).shape
        (torch.Size([6, 3, 2]), torch.Size([3, 2]), torch.Size([3]))
    """

    arg_constraints: dict = {}
    support = constraints.independent(constraints.unit_interval, 1)
    has_rsample = True

    def __init__(
        self,
        context_term: Tensor,
        tensors: list[tuple[Tensor, Tensor | None]],
        activation: nn.Module,
        temperature: float,
        event_dim: int,
        *,
        logit_clip: float | None = None,
        unit_orders: list[tuple[Tensor, list[int]]],
    ) -> None:
        # unit_orders: per hidden layer, its units sorted by degree and the number of units of degree <= i
        self._context_term = context_term
        self._logit_clip = logit_clip
        self._unit_orders = unit_orders
        self._tensors = tensors
        self._activation = activation
        self.temperature = temperature
        self._d = event_dim
        super().__init__(
            batch_shape=context_term.shape[:-1], event_shape=torch.Size([event_dim]), validate_args=False
        )

    def _check(self, value: Tensor, name: str) -> None:
        if value.ndim < 1 or value.shape[-1] != self._d:
            raise ValueError(
                f"{name} must end with the event size {self._d}, got shape {tuple(value.shape)}."
            )

    def logits(self, value: Tensor) -> Tensor:
        """Bit ``i``'s logit given bits ``< i`` of ``value`` ``[*S, *B, d]`` (one network pass).

        Examples:
            >>> import torch
            >>> made = AutoregressiveRelaxedBernoulli(2, 1, hidden=(4,), temperature=1.0)
            >>> dist = made(torch.ones(1))
            >>> a, b = dist.logits(torch.tensor([0.0, 0.0])), dist.logits(torch.tensor([1.0, 0.0]))
            >>> bool(a[0] == b[0])   # the first bit's logit never depends on the bits
            True
        """
        self._check(value, "value")
        (w_event, _), *rest = self._tensors
        h = self._context_term + F.linear(value, w_event)
        for weight, bias in rest:
            h = F.linear(self._activation(h), weight, bias)
        if self._logit_clip is not None:
            h = self._logit_clip * torch.tanh(h / self._logit_clip)
        return h

    def log_prob(self, value: Tensor) -> Tensor:
        """Exact log-density of ``value`` ``[*S, *B, d]`` in ``(0, 1)^d``, summed over bits (one pass)."""
        logits = self.logits(value)
        return binary_concrete_log_prob(value, logits, self.temperature).sum(-1)

    def log_prob_logit(self, logit_value: Tensor) -> Tensor:
        """:meth:`log_prob` of ``sigmoid(logit_value)``, computed from the logit (stable at any temperature).

        The density is still the one on ``(0, 1)^d``; only its argument is given as ``u = logit(y)``,
        so that a sample that rounds to 0 or 1 in float32 keeps its exact density (and gradient).
        """
        self._check(logit_value, "logit_value")
        logits = self.logits(torch.sigmoid(logit_value))
        return binary_concrete_log_prob_from_logit(logit_value, logits, self.temperature).sum(-1)

    def _sample_bits(self, sample_shape: torch.Size, hard: bool) -> tuple[Tensor, Tensor]:
        """Samples ``y`` and, for relaxed samples, their logits ``u = (l + L) / λ``.

        Bit ``i`` needs the hidden units of degree ``<= i``, and a unit of degree ``m`` depends on bits
        ``< m`` only: so pass ``i`` computes just the units of degree ``i`` of every layer (from the units of
        degree ``<= i`` below, computed at earlier passes) and logit ``i``. The ``d`` passes together cost one
        network pass, not ``d`` (MADE's masks make the other entries zero; the result equals one
        :meth:`logits` pass per bit up to float rounding).
        """
        shape = torch.Size(sample_shape) + self.batch_shape
        (w_event, _), *rest = self._tensors
        orders = self._unit_orders
        # the layers with their units sorted by degree: rows of each layer, and columns of the next
        first_order = orders[0][0]
        context = self._context_term[..., first_order].expand(*shape, -1)
        w_first = w_event[first_order]
        layers = []
        for (weight, bias), (order, _), (previous, _) in zip(rest[:-1], orders[1:], orders[:-1], strict=True):
            layers.append((weight[order][:, previous], bias[order]))
        w_out, b_out = rest[-1]
        w_out = w_out[:, orders[-1][0]]
        ends = [order_ends for _, order_ends in orders]
        chunks: list[list[Tensor]] = [[] for _ in orders]
        bits: list[Tensor] = []
        us: list[Tensor] = []
        for i in range(self._d):
            start, stop = (ends[0][i - 1] if i else 0), ends[0][i]
            pre = context[..., start:stop]
            if i:
                pre = pre + F.linear(torch.cat(bits, -1), w_first[start:stop, :i])
            chunks[0].append(self._activation(pre))
            below = torch.cat(chunks[0], -1)
            for layer, (weight, bias) in enumerate(layers, 1):
                start, stop = (ends[layer][i - 1] if i else 0), ends[layer][i]
                chunks[layer].append(
                    self._activation(F.linear(below, weight[start:stop, : below.shape[-1]], bias[start:stop]))
                )
                below = torch.cat(chunks[layer], -1)
            logit = F.linear(below, w_out[i : i + 1, : below.shape[-1]], b_out[i : i + 1])
            if self._logit_clip is not None:
                logit = self._logit_clip * torch.tanh(logit / self._logit_clip)
            if hard:
                bit = torch.bernoulli(torch.sigmoid(logit))
            else:
                u = (logit + logistic_noise(logit.shape, logit)) / self.temperature
                bit = torch.sigmoid(u)
                us.append(u)
            bits.append(bit)
        return torch.cat(bits, -1), (torch.cat(us, -1) if us else None)

    def rsample(self, sample_shape: torch.Size | Sequence[int] = EMPTY_SHAPE) -> Tensor:
        """A reparameterised relaxed sample ``[*sample_shape, *B, d]`` (``d`` steps, one network pass)."""
        return self._sample_bits(torch.Size(sample_shape), hard=False)[0]

    def rsample_logit(self, sample_shape: torch.Size | Sequence[int] = EMPTY_SHAPE) -> Tensor:
        """A reparameterised sample as its logit ``u`` (``y = sigmoid(u)``); see :meth:`log_prob_logit`."""
        return self._sample_bits(torch.Size(sample_shape), hard=False)[1]

    def rsample_with_log_prob(
        self, sample_shape: torch.Size | Sequence[int] = EMPTY_SHAPE, *, logit: bool = False
    ) -> tuple[Tensor, Tensor]:
        """A reparameterised sample (``y``, or its logit ``u`` with ``logit=True``) and its exact log-density.

        The density is computed in logit space (one more pass), so it stays finite where a
        float32 sample rounds to 0 or 1; it equals ``log_prob(sample)`` wherever the sample is
        representable.

        Examples:
            >>> import torch
            >>> made = AutoregressiveRelaxedBernoulli(3, 2, hidden=(8,), temperature=0.5).double()
            >>> dist = made(torch.randn(4, 2, dtype=torch.float64))
            >>> y, log_q = dist.rsample_with_log_prob((2,))
            >>> torch.allclose(log_q, dist.log_prob(y))
            True
        """
        y, u = self._sample_bits(torch.Size(sample_shape), hard=False)
        log_q = self.log_prob_logit(u)
        return (u if logit else y), log_q

    @torch.no_grad()
    def sample(self, sample_shape: torch.Size | Sequence[int] = EMPTY_SHAPE) -> Tensor:
        """A relaxed sample without gradients."""
        return self.rsample(sample_shape)

    @torch.no_grad()
    def sample_hard(self, sample_shape: torch.Size | Sequence[int] = EMPTY_SHAPE) -> Tensor:
        """Binary bits ``{0., 1.}`` with ``P(b_i = 1 | b_<i) = sigmoid(l_i(b_<i))`` (zero temperature)."""
        return self._sample_bits(torch.Size(sample_shape), hard=True)[0]

    def log_prob_hard(self, bits: Tensor) -> Tensor:
        """Log-probability of binary ``bits`` ``[*S, *B, d]`` under the zero-temperature distribution.

        Examples:
            >>> import itertools, torch
            >>> made = AutoregressiveRelaxedBernoulli(3, 1, hidden=(8,), temperature=0.5)
            >>> dist = made(torch.ones(1))
            >>> every = torch.tensor(list(itertools.product([0.0, 1.0], repeat=3)))
            >>> round(dist.log_prob_hard(every).exp().sum().item(), 5)
            1.0
        """
        logits = self.logits(bits)
        return -F.binary_cross_entropy_with_logits(logits, bits.expand_as(logits), reduction="none").sum(-1)
