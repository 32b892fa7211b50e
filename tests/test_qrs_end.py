"""J point (QRS end) of a single complex followed by an ST segment, against independent truth:
cardiologist marks (LUDB record 1), a synthetic beat with a known J point, the Eikonal's own
flat-tailed QRS, and the last activation of a virtual patient."""

from __future__ import annotations

import json

import numpy as np
import pytest

from purkinfer.errors import ConfigError, ECGError
from purkinfer.pipeline.targets import flat_tail_start, prepare_target
from purkinfer.signals import ECG, read_wfdb
from purkinfer.signals.qrs import detect_qrs_end
from purkinfer.subjects import data_root

LUDB = data_root() / "ecg-ludb-record1-annotated"
LEADS8 = ("I", "II", "V1", "V2", "V3", "V4", "V5", "V6")


def ludb_beats():
    """(record (12, T) mV, [(onset, offset)] samples at 500 Hz: the median over the 12 leads' marks)."""
    if not (LUDB / "ludb-ecg.hea").is_file():
        pytest.skip(f"LUDB record not found at {LUDB}")
    wfdb = pytest.importorskip("wfdb", reason="reading LUDB's annotations needs the wfdb package")
    ecg = read_wfdb(LUDB / "ludb-ecg")
    marks = []
    for lead in ecg.leads:
        ann = wfdb.rdann(str(LUDB / "ludb-ecg"), lead.lower())
        s, m = ann.symbol, ann.sample
        marks.append([(m[k], m[k + 2]) for k in range(len(s) - 2) if (s[k], s[k + 1], s[k + 2]) == ("(", "N", ")")])
    return np.asarray(ecg.data[0], float), np.median(np.asarray(marks, float), axis=0)


def test_ludb_single_beats_end_where_the_cardiologists_mark_it():
    """Each annotated beat cut from onset - 20 ms to offset + 80 ms: the detected J point is within
    10 ms of the median of the 12 leads' offsets (the leads' own marks spread by 21-45 ms per beat)."""
    x, truth = ludb_beats()
    errors, onset_errors = [], []
    for on, off in truth:
        i0, i1 = round(on) - 10, round(off) + 40 + 1
        found = detect_qrs_end(x[:, i0:i1], 500.0)
        assert found["st_found"] and found["method"] == "spatial-velocity"
        errors.append(found["end_ms"] - (off - i0) * 2.0)
        onset_errors.append(found["onset_ms"] - (on - i0) * 2.0)
    print(f"LUDB J-point errors (ms): {errors}; onset errors (ms): {onset_errors}")
    assert len(errors) == 6 and np.abs(errors).max() <= 10.0
    assert np.abs(onset_errors).max() <= 15.0


def _beat(j_ms: float, slope: np.ndarray, n: int = 200, fs: float = 1000.0) -> np.ndarray:
    """(8, n): a smooth biphasic QRS on [20, j_ms) (zero value and slope at both ends), then an
    ST ramp from 0 with ``slope`` (per lead, units/ms) from the J point on."""
    t = np.arange(n) * 1000.0 / fs
    u = np.clip((t - 20.0) / (j_ms - 20.0), 0.0, 1.0)
    shape = np.sin(np.pi * u) ** 2 * np.sin(2 * np.pi * u)  # C1 at both ends
    gains = np.linspace(-1.0, 1.5, 8)[:, None]
    return gains * shape + slope[:, None] * np.clip(t - j_ms, 0.0, None)


def test_a_synthetic_beat_ends_at_its_known_j_point():
    """A QRS ending at 110 ms then a ramp ST (0.002-0.008 units/ms): noise-free it is found exactly
    (a straight-line tail), with 35 dB white noise within 6 ms; the onset at 20 ms within 4 ms."""
    slope = np.linspace(0.002, 0.008, 8) * np.array([1, -1] * 4)
    x = _beat(110.0, slope)
    found = detect_qrs_end(x, 1000.0)
    assert found["method"] == "exact" and abs(found["end_ms"] - 110.0) <= 1.0
    assert 0.0 <= found["onset_ms"] - 20.0 <= 4.0  # the complex starts as u³: below 1e-3 of its peak for 3 ms
    rng = np.random.default_rng(3)
    noisy = x + rng.normal(size=x.shape) * np.sqrt((x**2).mean()) * 10 ** (-35 / 20)
    found = detect_qrs_end(noisy, 1000.0)
    assert found["method"] == "spatial-velocity" and abs(found["end_ms"] - 110.0) <= 6.0, found
    target, report = prepare_target(ECG(noisy[None], LEADS8, 1000.0, "ramp.csv"), crop="qrs")
    assert report["qrs_end_detected_ms"] == found["end_ms"] and target.samples == found["end_sample"]
    kept, report = prepare_target(ECG(noisy[None], LEADS8, 1000.0, "ramp.csv"), crop="flat")
    assert kept.samples == 200 and "qrs_end_detected_ms" not in report


def test_eikonal_windows_keep_their_flat_tail_crop(synthetic_subject, synthetic_truth):
    """The Eikonal's pseudo-ECG in ``purkinfer simulate``'s window (flat once every node is
    activated): the J point is today's flat-tail crop within a sample, so its targets do not change."""
    from purkinfer.forward import Simulator
    from purkinfer.forward.activation import batch

    sim = Simulator(synthetic_subject.heart, normalise=False, duration_ms=200.0)
    run = sim.simulate(*batch([synthetic_truth]))
    x = run.ecg.data.detach().numpy().astype(np.float64)[0]
    found = detect_qrs_end(x, 1000.0)
    flat = flat_tail_start(x)
    assert found["method"] == "exact" and abs(found["end_sample"] - flat) <= 1, (found, flat)
    ecg = ECG(x[None], run.ecg.leads, 1000.0, "window.csv")
    a, _ = prepare_target(ecg, crop="qrs")
    b, _ = prepare_target(ecg, crop="flat")
    assert a.samples == b.samples == flat


def test_eikonal_virtual_patient_target_ends_at_its_last_activation(tmp_path, synthetic_heart):
    """``synthesize --model eikonal`` (QRS + 40 ms ST, 30 dB noise): the J point is the truth's
    LAT max within 5 ms (measured: 3.9 ms late, noise lifts the threshold), and prepare_target crops the ECG there."""
    from purkinfer.forward.activation import Activation
    from purkinfer.pipeline.virtual_patient import VirtualPatientOptions, synthesize

    lv, rv = np.flatnonzero(synthetic_heart.lv_endocardium), np.flatnonzero(synthetic_heart.rv_endocardium)
    speeds = {"fibre": 0.6, "sheet": 0.42, "normal": 0.3, "endo_dense": 1.5, "endo_sparse": 1.0}
    act = Activation(speeds, [int(lv[len(lv) // 2]), int(rv[len(rv) // 3])], [0.0, 4.0])
    synthesize(
        "synthetic:4", params=act, out=tmp_path / "vp", options=VirtualPatientOptions(model="eikonal", snr_db=30.0, seed=1)
    )
    truth = json.loads((tmp_path / "vp" / "truth.json").read_text())
    ecg = ECG.from_csv(tmp_path / "vp" / "ecg.csv")
    target, report = prepare_target(ecg, crop="qrs")
    assert ecg.duration_ms >= truth["lat_ms"]["max"] + 35.0
    assert abs(report["qrs_end_detected_ms"] - truth["lat_ms"]["max"]) <= 5.0, (report, truth["lat_ms"])
    assert target.duration_ms == report["qrs_end_detected_ms"]


def test_a_clinical_qrs_without_st_is_kept_whole():
    """DTI004's clinical QRS ends inside its complex (no slow tail): not cropped."""
    from purkinfer.subjects import load_subject

    try:
        ecg = load_subject("dti004").ecg
    except Exception as exc:  # noqa: BLE001 - the data set is optional
        pytest.skip(f"dti004 not available: {exc}")
    found = detect_qrs_end(ecg)
    assert not found["st_found"] and found["end_sample"] == ecg.samples
    target, report = prepare_target(ecg, crop="qrs")
    assert target.samples == ecg.samples and report["qrs_end_detected_ms"] is None


def test_the_crop_option_is_checked():
    from purkinfer.pipeline.recipes import Recipe

    assert Recipe.from_dict({}, "r.toml").target_crop == "qrs"
    assert Recipe.from_dict({"target": {"crop": "flat"}}, "r.toml").target_crop == "flat"
    with pytest.raises(ConfigError, match=r"r.toml: field 'target.crop'"):
        Recipe.from_dict({"target": {"crop": "st"}}, "r.toml")
    with pytest.raises(ECGError, match="crop"):
        prepare_target(ECG(_beat(110.0, np.zeros(8))[None], LEADS8, 1000.0, "x.csv"), crop="none")
