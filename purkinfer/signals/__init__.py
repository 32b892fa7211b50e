"""Signals: the :class:`ECG` container and lead conventions shared by every layer, ECG readers,
explicit resampling and raw-record -> target-QRS preparation.

Modules: :mod:`.ecg` (container, lead names), :mod:`.readers` (rows/table CSV, WFDB),
:mod:`.resample` (anti-aliased rate changes), :mod:`.qrs` (clinical QRS onset/offset detector),
:mod:`.prepare` (median beat and target QRS). Imports only :mod:`purkinfer.errors`,
:mod:`purkinfer.units` and third-party libraries.
"""

from .ecg import (
    ECG,
    LIMB_LEADS,
    PRECORDIAL_LEADS,
    STANDARD_ELECTRODES,
    STANDARD_LEADS,
    canonical_lead,
)
from .prepare import prepare_ecg
from .readers import read_ecg_record, read_ecg_rows, read_ecg_table, read_wfdb
from .resample import resample_ecg

__all__ = [
    "ECG",
    "LIMB_LEADS",
    "PRECORDIAL_LEADS",
    "STANDARD_ELECTRODES",
    "STANDARD_LEADS",
    "canonical_lead",
    "prepare_ecg",
    "read_ecg_record",
    "read_ecg_rows",
    "read_ecg_table",
    "read_wfdb",
    "resample_ecg",
]
