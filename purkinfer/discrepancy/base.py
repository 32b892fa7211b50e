"""The ``Discrepancy`` interface, weighted sums of terms, and the registry recipes name them by.

A discrepancy holds one target ECG, fixed at construction, and maps a batch of simulated ECGs to
one number per particle (lower is better)::

    d = make_discrepancy("soft-dtw-divergence", target_ecg, gamma=0.1)
    scores = d(simulated_ecg)                     # (B,) torch tensor
    combo = d + 0.5 * make_discrepancy("pcc", target_ecg)

Inputs: a :class:`purkinfer.signals.ECG` (data (B, L, T)) or a plain tensor / array (B, L, T)
or (L, T). With ECGs on both sides the simulated leads are matched to the target's by name (a
superset is reduced to the target's leads, in its order); with plain tensors the lead count must
equal the target's. Per-particle QRS lengths are given as ``lengths`` (B,), or, for tensors, by
trailing NaN padding (each particle's valid samples are its leading finite ones).

Recipes (``inference/*.toml``) name a term by its registry name and pass its options::

    [discrepancy]
    name = "sum"
    terms = [{ name = "soft-dtw-divergence", gamma = 0.1 }, { name = "pcc", weight = 0.5 }]
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from ..errors import ConfigError, ECGError, where
from ..signals import ECG

_REGISTRY: dict[str, type[Discrepancy]] = {}


def register(name: str) -> Callable[[type], type]:
    """Class decorator: make a :class:`Discrepancy` subclass constructible by ``name``."""

    def deco(cls):
        if name in _REGISTRY and _REGISTRY[name] is not cls:
            raise ConfigError(
                f"{where('discrepancy registry', 'name')}: {name!r} is already registered to {_REGISTRY[name].__name__}"
            )
        _REGISTRY[name] = cls
        cls.name = name
        return cls

    return deco


def available_discrepancies() -> tuple[str, ...]:
    """Registered names, sorted."""
    return tuple(sorted(_REGISTRY))


def make_discrepancy(name, target=None, **options) -> Discrepancy:
    """Build a registered discrepancy: ``make_discrepancy("pcc", target, pad="edge")``.

    ``name`` may also be a mapping ``{"name": ..., **options}`` (as a recipe's TOML table gives);
    ``"sum"`` takes ``terms`` = list of such mappings, each with an optional ``weight``.
    """
    if isinstance(name, dict):
        spec = dict(name)
        spec.update(options)
        if "name" not in spec:
            raise ConfigError(
                f"{where('discrepancy', 'name')}: a discrepancy table needs a 'name' (one of {list(available_discrepancies())})"
            )
        name = spec.pop("name")
        options = spec
    options.pop("weight", None)  # a term's weight belongs to the enclosing sum
    if name not in _REGISTRY:
        raise ConfigError(f"{where('discrepancy', 'name')}: unknown {name!r}; expected one of {list(available_discrepancies())}")
    cls = _REGISTRY[name]
    try:
        return cls(target, **options)
    except TypeError as exc:
        raise ConfigError(f"{where('discrepancy ' + repr(name), 'options')}: {exc}") from None


class Discrepancy:
    """Base class: target fixed at construction; ``__call__(simulated, lengths=None) -> (B,)``.

    Subclasses implement :meth:`evaluate` on prepared tensors: ``x`` (B, L, T) in the target's
    lead order, ``lengths`` (B,) long (valid samples per particle).
    """

    name = "discrepancy"
    #: The value is torch-differentiable in the simulated ECG (gradient samplers need this).
    differentiable = False

    def __init__(self, target, *, target_length: int | None = None, sampling_hz: float | None = None):
        if target is None:
            raise ECGError(f"{where(self.name, 'target')}: a target ECG is required")
        if isinstance(target, ECG):
            data, self.leads, fs = target.data, target.leads, float(target.sampling_hz)
            self.source = target.source
        else:
            data, self.leads, fs, self.source = target, None, None, None
        if sampling_hz is not None:
            if fs is not None and abs(fs - float(sampling_hz)) > 1e-9 * fs:
                raise ECGError(
                    f"{where(self.source or self.name, 'sampling_hz')}: target ECG is at {fs} Hz, option says {sampling_hz}"
                )
            fs = float(sampling_hz)
        self.sampling_hz = fs
        y = torch.as_tensor(np.asarray(data) if not isinstance(data, torch.Tensor) else data)
        y = y.detach().to(torch.float64)
        if y.ndim == 2:
            y = y[None]
        if y.ndim != 3 or y.shape[0] != 1:
            raise ECGError(
                f"{where(self.source or self.name, 'target')}: expected one ECG (L, M) or (1, L, M), got {tuple(y.shape)}"
            )
        if not torch.isfinite(y).all():
            raise ECGError(f"{where(self.source or self.name, 'target')}: contains NaN or inf")
        m = y.shape[2] if target_length is None else int(target_length)
        if not 2 <= m <= y.shape[2]:
            raise ECGError(f"{where(self.source or self.name, 'target_length')}: expected 2..{y.shape[2]}, got {m}")
        self.target = y[:, :, :m].contiguous()  # (1, L, M) float64
        self.target_length = m

    @property
    def n_leads(self) -> int:
        """Number of target leads L."""
        return int(self.target.shape[1])

    # ------------------------------------------------------------------ inputs
    def prepare(self, simulated, lengths=None) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, L, T) float tensor in the target's lead order, and lengths (B,) long."""
        source = "simulated"
        if isinstance(simulated, ECG):
            source = simulated.source or source
            if self.leads is not None and simulated.leads != self.leads:
                simulated = simulated.select(self.leads)
            if self.sampling_hz is not None and abs(simulated.sampling_hz - self.sampling_hz) > (1e-9 * self.sampling_hz):
                raise ECGError(
                    f"{where(source, 'sampling_hz')}: simulated ECG at "
                    f"{simulated.sampling_hz} Hz, target at {self.sampling_hz} Hz"
                )
            simulated = simulated.data
        x = simulated if isinstance(simulated, torch.Tensor) else torch.as_tensor(np.asarray(simulated))
        if not torch.is_floating_point(x):
            x = x.double()
        if x.ndim == 2:
            x = x[None]
        if x.ndim != 3 or x.shape[1] != self.n_leads:
            raise ECGError(
                f"{where(source, 'data')}: expected (batch, {self.n_leads} leads, time) to match the target, got {tuple(x.shape)}"
            )
        b, _, t = x.shape
        if lengths is None:
            finite = torch.isfinite(x).all(1)  # (B, T)
            if bool(finite.all()):
                n = torch.full((b,), t, dtype=torch.long)
            else:
                n = finite.long().cumprod(1).sum(1).cpu()
                tail_ok = (~finite) | (torch.arange(t, device=x.device)[None] < n[:, None].to(x.device))
                if not bool(tail_ok.all()) or bool((torch.isfinite(x) != finite[:, None]).any()) or int(n.min()) < 2:
                    raise ECGError(
                        f"{where(source, 'data')}: NaN/inf only allowed as trailing "
                        f"padding of whole time steps, with >= 2 valid samples"
                    )
                idx = torch.minimum(torch.arange(t, device=x.device)[None], (n.to(x.device) - 1)[:, None])
                x = torch.gather(x, 2, idx[:, None, :].expand_as(x))
        else:
            n = torch.as_tensor(lengths).long().reshape(-1).cpu()
            if n.shape != (b,) or int(n.min()) < 2 or int(n.max()) > t:
                raise ECGError(f"{where(source, 'lengths')}: expected {b} lengths in 2..{t}")
            if not bool(torch.isfinite(x).all()):
                raise ECGError(f"{where(source, 'data')}: contains NaN or inf")
        return x, n

    def target_like(self, x: torch.Tensor) -> torch.Tensor:
        """The target (1, L, M) in ``x``'s dtype and device."""
        return self.target.to(device=x.device, dtype=x.dtype)

    # ------------------------------------------------------------------ evaluation
    def evaluate(self, x: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
        """Discrepancy per particle of prepared simulated ECGs; each subclass implements it.

        Args:
            x: (B, L, T) simulated ECGs in the target's lead order (as :meth:`prepare` returns them).
            lengths: (B,) long, the valid samples of each particle (2..T).

        Returns:
            (B,) tensor, lower is better.
        """
        raise NotImplementedError

    def __call__(self, simulated, lengths=None) -> torch.Tensor:
        """Discrepancy of ``simulated`` against the target: :meth:`prepare`, then :meth:`evaluate`.

        Args:
            simulated: :class:`~purkinfer.signals.ECG` (data (B, L, T)) or tensor / array (B, L, T) or (L, T).
            lengths: (B,) valid samples per particle; None takes them from trailing NaN padding (no
                padding: the full length T).

        Returns:
            (B,) tensor, lower is better.
        """
        x, n = self.prepare(simulated, lengths)
        return self.evaluate(x, n)

    # ------------------------------------------------------------------ algebra
    def __mul__(self, weight) -> WeightedSum:
        return WeightedSum([(float(weight), self)])

    __rmul__ = __mul__

    def __add__(self, other) -> WeightedSum:
        if not isinstance(other, Discrepancy):
            return NotImplemented
        left = self.terms if isinstance(self, WeightedSum) else [(1.0, self)]
        right = other.terms if isinstance(other, WeightedSum) else [(1.0, other)]
        return WeightedSum(left + right)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, leads={self.n_leads}, target_length={self.target_length})"


@register("sum")
class WeightedSum(Discrepancy):
    """Σ_k w_k · term_k(simulated), (B,). Each term keeps its own target and options.

    Built by ``a + b``, ``w * a``, or ``make_discrepancy("sum", target, terms=[{...}, ...])``.
    """

    def __init__(self, target=None, terms=None):
        if terms is None and isinstance(target, (list, tuple)):
            terms, target = target, None  # WeightedSum([(w, term), ...])
        if terms is None:
            raise ConfigError(f"{where('sum', 'terms')}: expected a list of terms")
        built = []
        for item in terms:
            if isinstance(item, dict):
                spec = dict(item)
                weight = float(spec.pop("weight", 1.0))
                built.append((weight, make_discrepancy(spec, target)))
            else:
                weight, term = item
                if not isinstance(term, Discrepancy):
                    raise ConfigError(f"{where('sum', 'terms')}: expected Discrepancy objects, got {type(term).__name__}")
                built.append((float(weight), term))
        if not built:
            raise ConfigError(f"{where('sum', 'terms')}: expected at least one term")
        for weight, _ in built:
            if not np.isfinite(weight):
                raise ConfigError(f"{where('sum', 'weight')}: expected finite, got {weight}")
        self.terms = built
        self.differentiable = all(term.differentiable for _, term in built)
        first = built[0][1]
        self.target, self.leads, self.sampling_hz = first.target, first.leads, first.sampling_hz
        self.target_length, self.source = first.target_length, first.source

    def __call__(self, simulated, lengths=None) -> torch.Tensor:
        """Σ_k w_k · term_k(simulated, lengths), (B,); each term prepares the input against its own target."""
        total = None
        for weight, term in self.terms:
            value = weight * term(simulated, lengths)
            total = value if total is None else total + value.to(total.dtype)
        return total

    def evaluate(self, x, lengths):
        """Σ_k w_k · term_k.evaluate(x, lengths), (B,), on an input already prepared (see
        :meth:`Discrepancy.evaluate`); every term reads it as is, so the terms share one lead order.
        """
        total = None
        for weight, term in self.terms:
            value = weight * term.evaluate(x, lengths)
            total = value if total is None else total + value.to(total.dtype)
        return total

    def __repr__(self) -> str:
        inner = " + ".join(f"{w:g}*{t.name}" for w, t in self.terms)
        return f"WeightedSum({inner})"
