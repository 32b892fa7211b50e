"""The registered discrepancy terms (see :mod:`.base` for the interface and the registry).

| name | value per particle (lower is better) |
|---|---|
| ``soft-dtw`` | mean over leads of soft-DTW(sim, target) (squared signal units; may be < 0) |
| ``soft-dtw-divergence`` | mean over leads of the soft-DTW divergence (>= 0, 0 iff equal) |
| ``paper-dtw`` | the seed paper's DTW discrepancy (stopping target 0.35 in the paper) |
| ``pcc`` | 1 - lead-averaged PCC (0 = perfect correlation, 2 = inverted) |
| ``rmse`` | lead-averaged RMSE over the common length (signal units) |
| ``rmse-pcc`` | 100·mean_l (1 - PCC_l)² + 2·RMSE/abs(max target) (authors' refactored code) |
| ``qrs-duration`` | abs(N - M)/f_s in ms |
"""

from __future__ import annotations

import torch

from ..errors import ConfigError, ECGError, where
from .base import Discrepancy, register
from .correlation import pcc_per_lead, qrs_duration_difference, rmse_per_lead
from .paper_dtw import MAX_SLOPE, REFERENCE_VOLUME_ML, W_MAX, paper_dtw
from .soft_dtw import soft_dtw


class _SoftDTWBase(Discrepancy):
    differentiable = True

    def __init__(self, target, *, gamma: float = 1.0, band: int | None = None, backend: str = "auto", **kw):
        super().__init__(target, **kw)
        if not (float(gamma) > 0):
            raise ConfigError(f"{where(self.name, 'gamma')}: expected > 0, got {gamma}")
        self.gamma, self.band, self.backend = float(gamma), band, backend

    def _lengths(self, x, lengths):
        return None if bool((lengths == x.shape[2]).all()) else lengths


@register("soft-dtw")
class SoftDTWDiscrepancy(_SoftDTWBase):
    """Lead-averaged soft-DTW against the target, (B,); differentiable in the simulated ECG."""

    def evaluate(self, x, lengths):
        """See :meth:`Discrepancy.evaluate`: the mean over leads of soft-DTW(x, target), (B,)."""
        return soft_dtw(x, self.target_like(x), self.gamma, self.band, self.backend, self._lengths(x, lengths)).mean(1)


@register("soft-dtw-divergence")
class SoftDTWDivergenceDiscrepancy(_SoftDTWBase):
    """Lead-averaged soft-DTW divergence, (B,); sdtw(target, target) is computed once."""

    def __init__(self, target, **kw):
        super().__init__(target, **kw)
        with torch.no_grad():
            self._yy = soft_dtw(self.target, self.target, self.gamma, self.band, self.backend)

    def evaluate(self, x, lengths):
        """See :meth:`Discrepancy.evaluate`: the mean over leads of
        sdtw(x, target) - (sdtw(x, x) + sdtw(target, target)) / 2, (B,).
        """
        n = self._lengths(x, lengths)
        xy = soft_dtw(x, self.target_like(x), self.gamma, self.band, self.backend, n)
        xx = soft_dtw(x, x, self.gamma, self.band, self.backend, n, n)
        yy = self._yy.to(device=x.device, dtype=x.dtype)
        return (xy - 0.5 * (xx + yy)).mean(1)


@register("paper-dtw")
class PaperDTWDiscrepancy(Discrepancy):
    """The seed paper's DTW (see :mod:`.paper_dtw`), (B,) float64; not differentiable."""

    def __init__(
        self,
        target,
        *,
        mesh_volume_ml: float = REFERENCE_VOLUME_ML,
        small_c: float | None = None,
        max_slope: float = MAX_SLOPE,
        w_max: float = W_MAX,
        band: bool = True,
        **kw,
    ):
        super().__init__(target, **kw)
        self.options = {
            "mesh_volume_ml": mesh_volume_ml,
            "small_c": small_c,
            "max_slope": max_slope,
            "w_max": w_max,
            "band": band,
        }
        if self.target_length < 3 and band:
            raise ECGError(f"{where(self.name, 'target')}: the band needs >= 3 samples")

    def evaluate(self, x, lengths):
        """See :meth:`Discrepancy.evaluate`: the paper's DTW per particle, (B,) float64 on ``x``'s device
        (computed on ``x`` detached, so no gradient flows).
        """
        return paper_dtw(x.detach(), self.target, lengths, **self.options).to(x.device)


@register("pcc")
class PCCDiscrepancy(Discrepancy):
    """1 - lead-averaged Pearson correlation, (B,) in [0, 2]."""

    differentiable = True

    def __init__(self, target, *, pad: str = "edge", **kw):
        super().__init__(target, **kw)
        self.pad = pad

    def evaluate(self, x, lengths):
        """See :meth:`Discrepancy.evaluate`: 1 - the mean over leads of the PCC, (B,)."""
        return 1.0 - pcc_per_lead(x, self.target_like(x), lengths, pad=self.pad).mean(1)


@register("rmse")
class RMSEDiscrepancy(Discrepancy):
    """Lead-averaged RMSE over the common length, (B,), in signal units."""

    differentiable = True

    def evaluate(self, x, lengths):
        """See :meth:`Discrepancy.evaluate`: the mean over leads of the RMSE over the common length, (B,)."""
        return rmse_per_lead(x, self.target_like(x), lengths).mean(1)


@register("rmse-pcc")
class RMSEPCCDiscrepancy(Discrepancy):
    """100·mean_l(1 - PCC_l)² + 2·RMSE/abs(max target): the refactored authors' code's metric."""

    differentiable = True

    def __init__(self, target, *, pad: str = "edge", **kw):
        super().__init__(target, **kw)
        self.pad = pad
        self.scale = float(self.target.max().abs())
        if self.scale == 0:
            raise ECGError(f"{where(self.name, 'target')}: max(target) is 0; the RMSE term divides by it")

    def evaluate(self, x, lengths):
        """See :meth:`Discrepancy.evaluate`: 100·mean_l (1 - PCC_l)² + 2·mean_l RMSE_l / abs(max target), (B,)."""
        y = self.target_like(x)
        pcc = pcc_per_lead(x, y, lengths, pad=self.pad)
        return 100.0 * ((1.0 - pcc) ** 2).mean(1) + 2.0 * rmse_per_lead(x, y, lengths).mean(1) / self.scale


@register("qrs-duration")
class QRSDurationDiscrepancy(Discrepancy):
    """abs(simulated - target QRS duration) in ms, (B,); needs the sampling rate."""

    def __init__(self, target, **kw):
        super().__init__(target, **kw)
        if self.sampling_hz is None:
            raise ConfigError(f"{where(self.name, 'sampling_hz')}: give a target ECG or sampling_hz=")

    def evaluate(self, x, lengths):
        """See :meth:`Discrepancy.evaluate`: abs(N - M) / f_s in ms, (B,), from the lengths alone (the signal
        values are not read).
        """
        return qrs_duration_difference(lengths, self.target_length, self.sampling_hz).abs().to(device=x.device)
