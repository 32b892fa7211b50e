"""QRS processing against independent truth: cardiologist marks (LUDB), hand-computed factors."""

import numpy as np
import pytest
import torch

from purkinfer.errors import ECGError
from purkinfer.forward.qrs import (
    QRSNormaliser,
    detect_qrs,
    extract_qrs,
    lead_polarity,
    normalise_qrs,
    qrs_duration,
)
from purkinfer.signals import ECG, STANDARD_LEADS, read_wfdb
from purkinfer.subjects import data_root

LUDB = data_root() / "ecg-ludb-record1-annotated"


# ----------------------------------------------------------------------------- WFDB (LUDB)
def ludb_qrs_marks(lead):
    """(beats, 2) QRS onset/offset samples of one lead: the '(' 'N' ')' triplets (wfdb.rdann)."""
    wfdb = pytest.importorskip("wfdb", reason="reading LUDB's annotations needs the wfdb package")
    ann = wfdb.rdann(str(LUDB / "ludb-ecg"), lead)
    sym, smp = ann.symbol, ann.sample
    return np.array([(smp[k], smp[k + 2]) for k in range(len(sym) - 2) if (sym[k], sym[k + 1], sym[k + 2]) == ("(", "N", ")")])


@pytest.fixture(scope="module")
def ludb():
    if not (LUDB / "ludb-ecg.hea").is_file():
        pytest.skip(f"LUDB record not found at {LUDB}")
    pytest.importorskip("wfdb", reason="reading LUDB needs the wfdb package")
    ecg = read_wfdb(LUDB / "ludb-ecg")
    names = [name.lower() for name in ecg.leads]
    marks = {name: ludb_qrs_marks(name) for name in names}
    return ecg.data[0].T, ecg.sampling_hz, names, marks


def test_wfdb_readers_reproduce_the_documented_values(ludb):
    x, fs, names, marks = ludb
    assert fs == 500 and x.shape == (5000, 12) and names[1] == "ii"
    wfdb = pytest.importorskip("wfdb")
    assert len(wfdb.rdann(str(LUDB / "ludb-ecg"), "ii").sample) == 48  # SOURCE.md
    assert marks["ii"][:2].tolist() == [[644, 682], [1324, 1374]]
    assert 0.5 < np.ptp(x[:, 1]) < 5.0  # mV after the gain (header '1206(2)/mV')


def ludb_errors(ludb, **options):
    x, fs, names, marks = ludb
    ecg = ECG(x.T, tuple(names), fs, "ludb-ecg")
    detected = detect_qrs(ecg, **options)  # ms
    truth = np.median(np.stack([marks[n] for n in names]), axis=0) * 1000.0 / fs
    errors = []
    for on, off in truth:
        j = np.argmin(np.abs(detected[:, 0] - on))
        errors.append(detected[j] - (on, off))
    return np.array(errors), detected, truth


def test_qrs_detection_matches_cardiologist_marks(ludb):
    errors, detected, truth = ludb_errors(ludb)
    # every annotated beat is found, and no beat is invented between annotated ones
    inside = detected[(detected[:, 0] > truth[0, 0] - 50) & (detected[:, 0] < truth[-1, 1] + 50)]
    assert len(inside) == len(truth) == 6
    mae_on, mae_off = np.abs(errors).mean(axis=0)
    print(
        f"LUDB record 1: onset MAE {mae_on:.1f} ms, offset MAE {mae_off:.1f} ms; "
        f"errors (ms) onset {errors[:, 0].tolist()} offset {errors[:, 1].tolist()}"
    )
    # measured: onset 7.0 ms (late), offset 2.2 ms, against the median of 12 leads' marks; the
    # marks themselves spread by up to 13 samples (26 ms) across leads for one beat
    assert mae_on < 10.0 and mae_off < 5.0
    assert np.abs(errors).max() < 15.0
    qrs = (truth[:, 1] - truth[:, 0]).mean()
    assert abs((detected_duration := (inside[:, 1] - inside[:, 0]).mean()) - qrs) < 10.0, detected_duration


def test_extract_qrs_returns_one_beat_window(ludb):
    x, fs, names, _ = ludb
    ecg = ECG(x.T, tuple(names), fs, "ludb-ecg")
    beat = extract_qrs(ecg)
    assert beat.leads == ecg.leads and 60 <= beat.duration_ms <= 130
    with pytest.raises(ECGError, match="'beat'"):
        extract_qrs(ecg, beat=99)


# ----------------------------------------------------------------------------- normalisation
def test_normalisation_scales_limb_and_precordial_groups_by_their_mean_amplitude():
    leads = ("I", "II", "V1", "V2")
    ref = np.array([[0, 2.0, -1.0, 0], [0, -1.0, -3.0, 0], [0, 1.0, -4.0, 0], [0, 5.0, 1.0, 0]])
    positive = lead_polarity(ref)
    assert positive.tolist() == [True, False, False, True]
    sim = np.array([[[1.0, 3.0, -2.0, 1.0], [1.0, 2.0, -1.0, 1.0], [0.5, 2.5, -0.5, 0.5], [0.0, 4.0, 1.0, 0.0]]])
    got = normalise_qrs(sim, leads, positive)
    z = sim - sim[..., :1]  # zero-aligned at onset
    # amplitudes by reference polarity: I max 2, II |min| 2, V1 |min| 1, V2 max 4
    limb, prec = (2 + 2) / 2, (1 + 4) / 2
    np.testing.assert_allclose(got[0, :2], z[0, :2] / limb)
    np.testing.assert_allclose(got[0, 2:], z[0, 2:] / prec)
    # R-wave progression survives: V2/V1 amplitude ratio unchanged, unlike per-lead scaling
    assert got[0, 3].max() / -got[0, 2].min() == pytest.approx(4.0)


def test_normaliser_matches_between_torch_and_numpy_and_is_scale_invariant():
    rng = np.random.default_rng(0)
    ref = ECG(rng.normal(size=(12, 90)).cumsum(-1), STANDARD_LEADS)
    norm = QRSNormaliser(ref)
    sim = rng.normal(size=(5, 12, 90)).cumsum(-1)
    a = norm(torch.as_tensor(sim)).numpy()
    np.testing.assert_allclose(a, norm(sim))
    scaled = sim.copy()
    scaled[:, :6] *= 7.0
    scaled[:, 6:] *= 0.01
    np.testing.assert_allclose(norm(scaled), a, atol=1e-12)
    flat = norm(np.zeros((1, 12, 90)))
    assert np.all(flat == 0)
    camps = QRSNormaliser(ref, zero_align_mode="camps")
    offset = (sim[..., :1] + sim[..., -2:-1]) / 2
    np.testing.assert_allclose(camps(sim), normalise_qrs(sim - offset, STANDARD_LEADS, camps.positive, zero_align_mode=None))


def test_qrs_duration_uses_the_earliest_valid_root():
    lat = torch.tensor([[3.0, 10.0, 95.0, 50.0], [1.0, 2.0, 3.0, 4.0]])
    nodes = torch.tensor([[0, 1, -1], [2, -1, -1]])
    times = torch.tensor([[3.0, 1.5, -1.0], [0.5, -1.0, -1.0]])
    torch.testing.assert_close(qrs_duration(lat, nodes, times), torch.tensor([93.5, 3.5]))
    torch.testing.assert_close(qrs_duration(lat), torch.tensor([92.0, 3.0]))
    with pytest.raises(ECGError, match="root"):
        qrs_duration(lat, torch.full((2, 1), -1), torch.zeros(2, 1))


def test_qrs_duration_ignores_unreached_nodes():
    lat = torch.tensor([[0.0, 40.0, torch.inf], [1.0, 2.0, 5.0]])
    torch.testing.assert_close(
        qrs_duration(lat, torch.tensor([[0], [0]]), torch.tensor([[0.0], [1.0]])), torch.tensor([40.0, 4.0])
    )
    with pytest.raises(ECGError, match="no finite"):
        qrs_duration(torch.full((1, 3), torch.inf))


def test_qrs_detection_on_dti004_full_beat_matches_the_authors_qrs_window():
    """The authors ship DTI004's QRS (89 samples at 1 kHz) and its full beat; SOURCE.md finds the
    QRS best aligned at sample 101 of the full beat."""
    folder = data_root() / "camps-dti004-biv-clinical-ecg" / "clinical_data"
    path = folder / "DTI004_clinical_full_ecg.csv"
    if not path.is_file():
        pytest.skip(f"DTI004 clinical ECG not found at {path}")
    full = ECG(np.loadtxt(path, delimiter=","), ("I", "II", "V1", "V2", "V3", "V4", "V5", "V6"), 1000.0, str(path))
    marks = detect_qrs(full)
    assert len(marks) == 1
    onset, offset = marks[0]
    assert abs(onset - 101) <= 5 and abs((offset - onset) - 89) <= 5
