"""``purkinfer simulate``: one Eikonal + pseudo-ECG simulation of an activation JSON, on disk."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch

from ..errors import ECGError, where
from ..forward.activation import Activation, batch, electrode_batch
from ..forward.simulator import Simulator, available_leads
from ..signals.leads import complete_limb_leads


def check_parameters(path) -> Activation:
    """Read and validate an activation JSON before any heavy work (node range is checked later,
    against the heart)."""
    return Activation.read(path)


def load_parameters(path, heart) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Read and validate an activation JSON (:mod:`purkinfer.forward.activation`) for ``heart``.

    Returns speeds (5,) float32 in SPEED_NAMES order, root_nodes (R,) int64, root_times (R,)
    float32 ms.
    """
    activation = Activation.read(path).check_nodes(heart.n_nodes, str(path))
    speeds, nodes, times = batch([activation], str(path))
    return speeds[0], nodes[0], times[0]


def simulated_qrs(heart, activation: Activation, **simulator_options):
    """The raw (unnormalised) pseudo-ECG of ``activation`` on ``heart``, cut at the end of its
    QRS: a synthetic target for :func:`purkinfer.pipeline.infer`. ``simulator_options`` go to
    :class:`~purkinfer.forward.Simulator` (e.g. ``duration_ms``). The QRS is never truncated:
    without ``duration_ms`` a QRS longer than the default window is simulated again in a window
    that holds it; with an explicit ``duration_ms`` shorter than the QRS it is an error."""
    from ..signals import ECG

    sim = Simulator(heart, normalise=False, **simulator_options)
    run = sim.simulate(*batch([activation.check_nodes(heart.n_nodes)]), electrode_batch([activation]))
    qrs = float(run.qrs_duration_ms[0])
    if qrs > sim.duration_ms:
        if "duration_ms" in simulator_options:
            raise ECGError(
                f"{where('simulated_qrs', 'duration_ms')}: the QRS lasts {qrs:.0f} ms, longer "
                f"than the {sim.duration_ms:.0f} ms window; raise duration_ms or leave it out"
            )
        sim = Simulator(heart, normalise=False, duration_ms=float(np.ceil(qrs)) + 10.0, **simulator_options)
        run = sim.simulate(*batch([activation.check_nodes(heart.n_nodes)]), electrode_batch([activation]))
    n = int(min(round(float(run.qrs_duration_ms[0]) * sim.sampling_hz / 1000.0) + 1, run.ecg.samples))
    return ECG(run.ecg.data[:, :, :n].detach().numpy().astype(np.float64), run.ecg.leads, run.ecg.sampling_hz, "simulated")


def simulate_to_folder(
    subject,
    params_path,
    out,
    *,
    backend: str = "auto",
    duration_ms: float = 200.0,
    lowpass_hz: float | None = None,
    normalise: bool = True,
) -> dict:
    """Run one simulation from an activation JSON and write DIR/activation.vtu (node field
    ``lat``, ms), DIR/ecg.csv (the whole window), DIR/qrs.csv (the same ECG cut at the end of its
    QRS: the target to infer from), DIR/ecg.png (12-lead clinical layout, with the subject's ECG
    if it has one) and DIR/summary.json (``qrs_duration_ms``: where the QRS ends). Returns the
    summary dict.

    ``subject`` is a :class:`purkinfer.subjects.Subject`. With a clinical ECG the output is
    normalised with its polarities; otherwise with each lead's own polarity (``normalise=False``
    writes the raw pseudo-ECG).
    """
    from ..geometry.io import write_vtu
    from ..plotting import plot_ecgs
    from ..signals import ECG
    from .outputs import write_json

    start = time.perf_counter()
    heart = subject.heart
    speeds, nodes, times = load_parameters(params_path, heart)
    electrodes = electrode_batch([Activation.read(params_path)])  # a displacement of V1-V6, if given
    leads = available_leads(heart)
    if not leads:
        raise ECGError(f"{where(heart.source, 'electrodes')}: the heart has no RA/LA/LL electrodes")
    target = subject.ecg
    if target is not None:
        target = complete_limb_leads(target)
        if any(name not in target.leads for name in leads):
            target = None  # it cannot give every lead's polarity: use each lead's own
    sim = Simulator(
        heart,
        leads,
        target,
        duration_ms=duration_ms,
        sampling_hz=target.sampling_hz if target is not None else 1000.0,
        backend=backend,
        lowpass_hz=lowpass_hz,
        normalise=normalise,
    )
    run = sim.simulate(speeds[None], nodes[None], times[None], electrodes)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    lat = run.lat[0].detach().cpu().numpy()
    write_vtu(out / "activation.vtu", heart.nodes, heart.tetrahedra, {"lat": lat})
    run.ecg.to_csv(out / "ecg.csv")
    qrs_ms = float(run.qrs_duration_ms[0])
    n_qrs = int(min(round(qrs_ms * sim.sampling_hz / 1000.0) + 1, run.ecg.samples))
    ECG(run.ecg.data[:, :, :n_qrs], run.ecg.leads, run.ecg.sampling_hz, run.ecg.source).to_csv(out / "qrs.csv")
    ecgs, labels = [run.ecg], ["simulated"]
    if sim.target is not None:
        ecgs.append(sim.target)
        labels.append(f"{subject.name} (clinical)")
    plot_ecgs(
        ecgs,
        labels,
        out / "ecg.png",
        title=f"{subject.name}: pseudo-ECG" + (" (normalised)" if normalise else ""),
        ylabel="normalised amplitude" if normalise else "amplitude (lead-field units)",
    )
    finite = np.isfinite(lat)
    summary = {
        "subject": subject.name,
        "qrs_duration_ms": qrs_ms,
        "qrs_end_sample": n_qrs,
        "window_ms": float(sim.duration_ms),
        "max_lat_ms": float(lat[finite].max()),
        "unreached_nodes": int((~finite).sum()),
        "backend": run.backend,
        "wall_time_s": run.wall_time_s,
        "total_time_s": time.perf_counter() - start,
        "leads": list(run.ecg.leads),
        "normalised": bool(normalise),
        "normalised_with_clinical_polarity": sim.target is not None and normalise,
    }
    write_json(out / "summary.json", summary)
    return summary
