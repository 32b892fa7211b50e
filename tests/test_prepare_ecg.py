"""Raw clinical ECG -> target QRS against independent truth: LUDB cardiologist QRS marks (record 1,
500 Hz), the DTI004 authors' own QRS window cut from their full beat, the PTB record's beats
counted by wfdb's XQRS detector, the same 10 s at 1 kHz and decimated to 500 Hz by scipy, and
analytic sines for the anti-aliasing.

Tolerances for onset/offset: the CSE working party's limits (Willems et al. 1985, the ones
IEC 60601-2-51 uses for global QRS onset/offset against referee marks): onset ±6.5 ms, offset
±11.6 ms, and duration within 10 ms.
"""

import json

import numpy as np
import pytest
from scipy.signal import decimate

from purkinfer.errors import ECGError
from purkinfer.pipeline.prepare_ecg import prepare_ecg_to_file
from purkinfer.signals import ECG, prepare_ecg, read_ecg_record, read_wfdb, resample_ecg
from purkinfer.signals.prepare import detect_r_peaks, remove_baseline
from purkinfer.subjects import data_root

LUDB = data_root() / "ecg-ludb-record1-annotated"
PTB = data_root() / "ecg-ptbdb-s0010_re"
DTI = data_root() / "camps-dti004-biv-clinical-ecg" / "clinical_data"
CSE_ONSET_MS, CSE_OFFSET_MS, DURATION_MS = 6.5, 11.6, 10.0


def need(path):
    if not path.exists():
        pytest.skip(f"data not found at {path} (set $PURKINFER_DATA)")


@pytest.fixture(scope="module")
def ludb():
    need(LUDB / "ludb-ecg.hea")
    wfdb = pytest.importorskip("wfdb", reason="LUDB annotations are read with the wfdb package")
    marks = []
    for lead in ("i", "ii", "iii", "avr", "avl", "avf", "v1", "v2", "v3", "v4", "v5", "v6"):
        ann = wfdb.rdann(str(LUDB / "ludb-ecg"), lead)
        s, k = ann.symbol, ann.sample
        marks.append([(k[j], k[j + 2]) for j in range(len(s) - 2) if (s[j], s[j + 1], s[j + 2]) == ("(", "N", ")")])
    # global marks per beat: the median over the 12 leads, in ms (500 Hz)
    return np.median(np.array(marks, dtype=float), axis=0) * 2.0


def test_ludb_qrs_window_within_cse_tolerances(ludb, tmp_path):
    qrs, rep = prepare_ecg(LUDB / "ludb-ecg.hea", figure=tmp_path / "ludb.png")
    assert rep["source_rate_hz"] == 500.0 and rep["resampled_from_hz"] == 500.0
    assert rep["target_hz"] == 1000.0 and qrs.sampling_hz == 1000.0
    assert rep["beats_averaged"] == 7 and rep["beats_rejected"] == 0  # 7 beats in 10 s at 42 bpm
    # the marks relative to each beat's R peak (the median beat's time axis)
    clean = resample_ecg(remove_baseline(read_wfdb(LUDB / "ludb-ecg")), 1000.0)
    peaks = detect_r_peaks(clean)
    rel = np.array([(on - peaks[np.argmin(np.abs(peaks - on))], off - peaks[np.argmin(np.abs(peaks - on))]) for on, off in ludb])
    truth_on, truth_off = np.median(rel, axis=0)
    err_on, err_off = rep["qrs_onset_ms"] - truth_on, rep["qrs_offset_ms"] - truth_off
    print(
        f"LUDB 1: onset {rep['qrs_onset_ms']} vs {truth_on} ms, offset {rep['qrs_offset_ms']} vs "
        f"{truth_off} ms (errors {err_on:+.1f}, {err_off:+.1f} ms)"
    )
    # measured: +4.0 ms, +5.0 ms (threshold 0.03; the detector's single-beat 0.05 gives +7, +2)
    assert abs(err_on) <= CSE_ONSET_MS and abs(err_off) <= CSE_OFFSET_MS
    assert abs(rep["qrs_duration_ms"] - (truth_off - truth_on)) <= DURATION_MS
    assert qrs.samples == round(rep["qrs_duration_ms"]) + 1
    np.testing.assert_allclose(qrs.data[0, :, 0], 0.0)  # isoelectric level at onset
    assert (tmp_path / "ludb.png").stat().st_size > 10_000


def test_dti004_full_beat_gives_the_authors_qrs(tmp_path):
    """DTI004 ships the full clinical beat and the authors' QRS cut from it (89 samples at 1 kHz,
    starting at sample 101 of the beat, see tests/test_qrs.py): a second 'expert' window."""
    full_path, qrs_path = DTI / "DTI004_clinical_full_ecg.csv", DTI / "DTI004_clinical_qrs_ecg.csv"
    need(full_path)
    leads = ("I", "II", "V1", "V2", "V3", "V4", "V5", "V6")
    full = ECG(np.loadtxt(full_path, delimiter=","), leads, 1000.0, str(full_path))
    theirs = np.loadtxt(qrs_path, delimiter=",")
    qrs, rep = prepare_ecg(full)
    assert rep["beats_averaged"] == 1 and rep["resampled_from_hz"] is None
    onset = 144 + rep["qrs_onset_ms"]  # the R peak of this beat is at sample 144
    peaks = detect_r_peaks(remove_baseline(full))
    assert peaks.tolist() == [144]
    assert abs(onset - 101) <= CSE_ONSET_MS and abs(rep["qrs_duration_ms"] - 89) <= DURATION_MS
    # (their QRS samples are processed: even the raw beat correlates with them at most 0.88 on
    # some lead at any lag, so only the window is compared, not the waveform)
    assert theirs.shape == (8, 89) and qrs.samples == round(rep["qrs_duration_ms"]) + 1


def test_ptb_beats_match_xqrs_and_500_hz_gives_the_same_target_within_one_percent(tmp_path):
    need(PTB / "s0010_re.hea")
    processing = pytest.importorskip("wfdb.processing")
    full = read_wfdb(PTB / "s0010_re")
    assert full.sampling_hz == 1000.0 and len(full.leads) == 12  # vx vy vz dropped
    summary = prepare_ecg_to_file(PTB / "s0010_re.hea", tmp_path / "ptb" / "qrs.csv")
    back = ECG.from_csv(tmp_path / "ptb" / "qrs.csv")
    assert back.sampling_hz == pytest.approx(1000.0) and back.leads == full.leads
    assert json.loads((tmp_path / "ptb" / "qrs_report.json").read_text())["beats_averaged"] == summary["beats_averaged"]
    assert (tmp_path / "ptb" / "qrs_median_beat.png").is_file()
    # beats: wfdb's XQRS on V2 (it finds none on the low-amplitude limb leads of this record)
    xqrs = processing.XQRS(sig=np.ascontiguousarray(full.data[0, 7]), fs=1000.0)
    xqrs.detect(verbose=False)
    assert abs(summary["beats_found"] - len(xqrs.qrs_inds)) <= 1, (
        summary["beats_found"],
        len(xqrs.qrs_inds),
    )
    assert summary["beats_averaged"] >= summary["beats_found"] - 2
    assert 90.0 <= summary["qrs_duration_ms"] <= 160.0  # wide QRS (late R' in V1) of this MI patient
    # the same 10 s at 1 kHz and at 500 Hz (scipy's FIR decimation, zero phase)
    ten = ECG(full.data[:, :, :10_000], full.leads, 1000.0, "ptb-10s")
    half = ECG(
        decimate(ten.data, 2, ftype="fir", axis=-1, zero_phase=True),
        ten.leads,
        500.0,
        "ptb-10s@500",
    )
    a, ra = prepare_ecg(ten)
    b, rb = prepare_ecg(half)
    assert rb["resampled_from_hz"] == 500.0 and ra["resampled_from_hz"] is None
    assert (ra["qrs_onset_ms"], ra["qrs_offset_ms"]) == (rb["qrs_onset_ms"], rb["qrs_offset_ms"])
    rel = np.linalg.norm(a.data - b.data) / np.linalg.norm(a.data)
    print(f"PTB 10 s: 1 kHz vs 500 Hz target differ by {100 * rel:.2f} % (L2)")
    # measured 0.91 %; low-passing the 1 kHz record at 240 Hz alone changes it by 0.84 %, so the
    # difference is the content above 250 Hz that a 500 Hz record cannot hold
    assert rel < 0.01


def test_resample_is_anti_aliased_and_explicit():
    t = np.arange(2000) / 1000.0
    x = np.stack([np.sin(2 * np.pi * 50 * t), np.sin(2 * np.pi * 400 * t)])
    ecg = ECG(x, ("I", "II"), 1000.0)
    half = resample_ecg(ecg, 500.0)
    assert half.sampling_hz == 500.0 and half.samples == 1000
    mid = slice(100, 900)
    t2 = np.arange(1000) / 500.0
    np.testing.assert_allclose(half.data[0, 0, mid], np.sin(2 * np.pi * 50 * t2[mid]), atol=5e-3)
    assert np.abs(half.data[0, 1, mid]).max() < 0.01  # 400 Hz removed, not folded to 100 Hz
    assert np.abs(x[1, ::2][mid]).max() > 0.5  # plain decimation would have kept an alias
    assert resample_ecg(ecg, 1000.0) is ecg
    assert resample_ecg(ecg, 360.0).sampling_hz == 360.0
    with pytest.raises(ECGError, match="ratio of integers"):
        resample_ecg(ECG(x, ("I", "II"), 1000.3), 1000.0)


def test_csv_at_any_rate_and_unsupported_formats(tmp_path, ludb):
    raw = read_wfdb(LUDB / "ludb-ecg")
    path = tmp_path / "ludb.csv"
    t_s = np.arange(raw.samples) / raw.sampling_hz
    header = "time_s," + ",".join(raw.leads)
    np.savetxt(
        path,
        np.column_stack([t_s, raw.data[0].T]),
        delimiter=",",
        header=header,
        comments="",
        fmt="%.9g",
    )
    csv = read_ecg_record(path)
    assert csv.sampling_hz == pytest.approx(500.0) and csv.leads == raw.leads
    _, rep_csv = prepare_ecg(path)
    _, rep_wfdb = prepare_ecg(LUDB / "ludb-ecg.hea")
    assert (rep_csv["qrs_onset_ms"], rep_csv["qrs_offset_ms"]) == (
        rep_wfdb["qrs_onset_ms"],
        rep_wfdb["qrs_offset_ms"],
    )
    sub, rep = prepare_ecg(path, leads=["V1", "II"])
    assert sub.leads == ("V1", "II") and rep["leads"] == ["V1", "II"]
    (tmp_path / "ecg.xml").write_text("<AnnotatedECG/>")
    with pytest.raises(ECGError, match="XML.*not supported"):
        read_ecg_record(tmp_path / "ecg.xml")
    (tmp_path / "bad.csv").write_text("a,b\n1,2\n")
    with pytest.raises(ECGError, match="no time column"):
        read_ecg_record(tmp_path / "bad.csv")
    with pytest.raises(ECGError, match="inside the record"):
        prepare_ecg(path, start_s=0.0, duration_s=30.0)  # the record is 10 s
