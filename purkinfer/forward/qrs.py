"""QRS processing: the R-wave-progression normalisation, simulated QRS duration, clinical QRS
onset/offset detection and QRS-window extraction.

Normalisation (the authors' "R-wave progression" device, kept exactly in spirit):

1. zero-align each lead (``"onset"``: subtract the first sample; ``"camps"``: subtract
   ``(x[0] + x[-2]) / 2`` as the authors' code does; ``None``: nothing);
2. each lead's polarity comes from the **reference** (clinical) ECG: positive when
   ``|max| >= |min|``; a lead's amplitude is then ``|max|`` (positive) or ``|min|`` (negative)
   of the ECG being normalised;
3. limb leads are divided by the mean amplitude of the limb leads present and precordial leads by
   the mean amplitude of the precordial leads present, so relative amplitudes within each group
   (R-wave progression across V1-V6) survive; per-lead scaling would erase them.

Shapes: data (B, L, T) (batch first), torch or numpy. Times in ms.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from ..errors import ECGError, where
from ..signals import ECG, LIMB_LEADS, PRECORDIAL_LEADS, canonical_lead
from ..signals.qrs import detect_qrs, extract_qrs

__all__ = [
    "QRSNormaliser",
    "detect_qrs",
    "extract_qrs",
    "lead_polarity",
    "normalise_qrs",
    "qrs_duration",
    "zero_align",
]


def zero_align(data, mode: str | None = "onset"):
    """Subtract a per-lead offset along the last axis: ``"onset"`` (x[0]), ``"camps"``
    ((x[0] + x[-2]) / 2) or ``None``. Works on numpy or torch (..., T)."""
    if mode is None:
        return data
    if mode == "onset":
        return data - data[..., :1]
    if mode == "camps":
        return data - 0.5 * (data[..., :1] + data[..., -2:-1])
    raise ECGError(f"{where(None, 'zero_align')}: expected 'onset', 'camps' or None, got {mode!r}")


def lead_polarity(reference, window: int | None = None, zero_align_mode: str | None = "onset"):
    """(L,) bool: True where the reference lead's dominant deflection is positive (|max| ≥ |min|).

    Args:
        reference: an :class:`ECG` (first batch item used) or (L, T) / (1, L, T) array.
        window: only the first ``window`` samples are searched (default all).
        zero_align_mode: per-lead offset removed before the search (see :func:`zero_align`).
    """
    x = reference.data if isinstance(reference, ECG) else reference
    x = np.asarray(x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else x, np.float64)
    if x.ndim == 3:
        x = x[0]
    if x.ndim != 2:
        raise ECGError(f"{where(None, 'reference')}: expected (L, T), got shape {x.shape}")
    x = zero_align(x, zero_align_mode)[:, :window]
    return np.abs(x.max(axis=1)) >= np.abs(x.min(axis=1))


def _groups(leads: Sequence[str]) -> list[list[int]]:
    limb = [i for i, name in enumerate(leads) if name in LIMB_LEADS]
    prec = [i for i, name in enumerate(leads) if name in PRECORDIAL_LEADS]
    return [g for g in (limb, prec) if g]


def normalise_qrs(data, leads: Sequence[str], positive, *, zero_align_mode: str | None = "onset", window: int | None = None):
    """Normalise a batch of ECGs keeping R-wave progression (see module docstring).

    Args:
        data: (B, L, T) torch or numpy.
        leads: the L lead names (they split the leads into the limb and precordial groups).
        positive: (L,) bool polarity from the reference (:func:`lead_polarity`), or (B, L).
        zero_align_mode: per-lead offset removed before scaling (see :func:`zero_align`).
        window: amplitudes from the first ``window`` samples only (default all).

    Returns:
        Same type and shape; a group whose amplitudes are all zero (a flat ECG) stays zero.
    """
    leads = [canonical_lead(name) for name in leads]
    is_torch = isinstance(data, torch.Tensor)
    x = data if is_torch else torch.as_tensor(np.asarray(data, dtype=np.float64))
    if x.dim() == 2:
        x = x[None]
    if x.dim() != 3 or x.shape[1] != len(leads):
        raise ECGError(f"{where(None, 'data')}: expected (B, {len(leads)}, T), got {tuple(x.shape)}")
    pos = positive if isinstance(positive, torch.Tensor) else torch.as_tensor(np.asarray(positive, dtype=bool))
    pos = pos.to(device=x.device, dtype=torch.bool)
    if pos.shape[-1:] != (len(leads),) or pos.dim() > 2:
        raise ECGError(
            f"{where(None, 'positive')}: expected ({len(leads)},) or (B, {len(leads)}) polarities, got {tuple(pos.shape)}"
        )
    x = zero_align(x, zero_align_mode)
    part = x[..., :window]
    amp = torch.where(pos if pos.dim() == 2 else pos[None, :], part.amax(-1).abs(), part.amin(-1).abs())  # (B, L)
    scale = torch.ones_like(amp)
    for group in _groups(leads):
        mean = amp[:, group].mean(dim=1, keepdim=True)
        scale[:, group] = torch.where(mean > 0, 1.0 / torch.where(mean > 0, mean, 1.0), torch.zeros_like(mean))
    out = x * scale[..., None]
    return out if is_torch else out.numpy()


class QRSNormaliser:
    """Normalisation bound to a reference (clinical) ECG: polarity fixed once, applied to batches.

    Args:
        reference: the target :class:`ECG` (or None: each ECG's own polarity is used).
        leads: lead order of the data it will normalise (default the reference's).
        zero_align_mode, window: as :func:`normalise_qrs`.
    """

    def __init__(
        self,
        reference: ECG | None = None,
        leads: Sequence[str] | None = None,
        *,
        zero_align_mode: str | None = "onset",
        window: int | None = None,
    ):
        if reference is None and leads is None:
            raise ECGError(f"{where(None, 'leads')}: give a reference ECG or the lead names")
        self.leads = tuple(canonical_lead(n) for n in (leads if leads is not None else reference.leads))
        self.zero_align_mode, self.window = zero_align_mode, window
        self.positive = None
        if reference is not None:
            ref = reference.select(self.leads)
            self.positive = lead_polarity(ref, window, zero_align_mode)

    def __call__(self, data):
        """(B, L, T) -> normalised (B, L, T) (torch or numpy, as given)."""
        positive = self.positive
        if positive is None:  # no reference: each item's own dominant polarity per lead
            x = data if isinstance(data, torch.Tensor) else torch.as_tensor(np.asarray(data))
            x = zero_align(x if x.dim() == 3 else x[None], self.zero_align_mode)[..., : self.window]
            positive = x.amax(-1).abs() >= x.amin(-1).abs()  # (B, L)
        return normalise_qrs(data, self.leads, positive, zero_align_mode=self.zero_align_mode, window=self.window)

    def ecg(self, ecg: ECG) -> ECG:
        """Normalised copy of an :class:`ECG` (its leads reordered to this normaliser's)."""
        e = ecg.select(self.leads)
        return ECG(self(e.data), self.leads, e.sampling_hz, e.source)


def qrs_duration(lat, root_nodes=None, root_times=None):
    """(B,) simulated QRS duration, ms: max finite LAT minus the earliest root time.

    Args:
        lat: (B, N) or (N,) ms.
        root_nodes: (B, R) int, padded with -1 (padding ignored); None: every root time counts.
        root_times: (B, R) ms. Without root times, the earliest finite LAT is used instead.
    """
    lat = torch.as_tensor(lat)
    if lat.dim() == 1:
        lat = lat[None]
    latest = lat.amax(dim=1)  # one pass; masks only for items with unreached (inf) nodes
    if not torch.isfinite(latest).all():
        finite = torch.isfinite(lat)
        if not finite.any(dim=1).all():
            raise ECGError(f"{where(None, 'lat')}: a batch item has no finite activation time")
        latest = torch.where(finite, lat, torch.full_like(lat, -torch.inf)).amax(dim=1)
    if root_times is None:
        start = torch.where(torch.isfinite(lat), lat, torch.full_like(lat, torch.inf)).amin(dim=1)
    else:
        rt = torch.as_tensor(root_times, dtype=lat.dtype, device=lat.device).reshape(lat.shape[0], -1)
        valid = (
            torch.as_tensor(root_nodes, device=lat.device).reshape(rt.shape) >= 0
            if root_nodes is not None
            else torch.ones_like(rt, dtype=torch.bool)
        )
        if not valid.any(dim=1).all():
            raise ECGError(f"{where(None, 'root_nodes')}: a batch item has no root node")
        start = torch.where(valid, rt, torch.full_like(rt, torch.inf)).amin(dim=1)
    return latest - start


# clinical detection lives in purkinfer.signals.qrs (re-exported above)
