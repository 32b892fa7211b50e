"""One reader per folder kind: each fills a :class:`~.folder.Content` from the folder's files (and,
for an inference, from the heart it ran on)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ...errors import InputFileError, PurkinferError, where
from .folder import (
    Content,
    Points,
    Trace,
    add_field,
    add_images,
    add_mesh,
    read_band,
    read_cohort_table,
    read_ecg,
    read_json,
    read_polylines,
    read_twin_band,
    read_vtu,
)


def _summary(content: Content) -> dict:
    path = content.folder / "summary.json"
    content.summary = read_json(path) if path.is_file() else {}
    return content.summary


def _mesh_of(content: Content, name: str) -> dict | None:
    """The point fields of the folder's VTU ``name``, its mesh made the display surface; None when
    the folder has no such file."""
    path = content.folder / name
    if not path.is_file():
        return None
    nodes, tets, pdata = read_vtu(path)
    add_mesh(content, nodes, tets, str(path))
    return pdata


def resolve_heart(content: Content, subject=None):
    """The heart of an inference folder: ``subject`` (a Heart, Subject or spec) when given, else the
    demo's synthetic heart (``mesh_spacing_mm``) or the subject the summary names; None (with a
    note on the page) when none loads."""
    from ...geometry.heart import Heart

    if isinstance(subject, Heart):
        return subject
    if subject is not None and hasattr(subject, "heart"):
        return subject.heart
    from ...subjects import load_subject

    s = content.summary
    if subject is None and "mesh_spacing_mm" in s and s.get("subject") == "synthetic":
        from ...geometry.synthetic import synthetic_biventricle

        return synthetic_biventricle(spacing_mm=float(s["mesh_spacing_mm"]))
    spec = subject if subject is not None else s.get("subject")
    if not spec:
        content.notes.append("No 3D view: the summary names no subject; rebuild with `purkinfer report DIR --subject SPEC`.")
        return None
    try:
        return load_subject(spec).heart
    except PurkinferError as exc:
        if subject is not None:
            raise
        content.notes.append(
            f"No 3D view: the subject {spec!r} does not load here ({exc}); rebuild with `purkinfer report DIR --subject SPEC`."
        )
        return None


#: Particles simulated at once for the posterior LAT mean and std.
BATCH = 256


def particles(post) -> list:
    """Every particle of a :class:`~purkinfer.infer.Posterior` as an Activation (fixed speeds
    included; inferred electrode parameters as its ``electrodes``)."""
    from ...forward.activation import ALL_SPEEDS, ELECTRODE_PARAMS, Activation

    out = []
    for i in range(post.n_particles):
        values = dict(zip(post.layout.continuous, post.continuous[i].tolist()))
        speeds = dict(post.fixed) | {n: float(v) for n, v in values.items() if n in ALL_SPEEDS}
        electrodes = {n: float(v) for n, v in values.items() if n in ELECTRODE_PARAMS}
        out.append(Activation(speeds, post.root_nodes_of(i), post.root_times_of(i), electrodes))
    return out


def inference(content: Content, heart=None, problem=None) -> None:
    """An inference folder: the best particle's LAT, the weighted population's LAT mean and std,
    the posterior root-node probability and the best particle's roots, target vs best ECG."""
    import torch

    from ...forward import Simulator
    from ...forward.activation import batch, electrode_batch
    from ...infer import Posterior

    s = _summary(content)
    add_images(content)
    post = Posterior.load(content.folder)
    target = read_ecg(content.folder / "target.csv", "target") if (content.folder / "target.csv").is_file() else None
    if target is not None:
        content.ecgs.append(target)
    heart = problem.heart if problem is not None else resolve_heart(content, heart)
    if heart is None:
        return
    if post.candidate_nodes is not None and int(np.max(post.candidate_nodes)) >= heart.n_nodes:
        raise InputFileError(
            f"{where(str(content.folder / 'posterior.npz'), 'candidate_nodes')}: nodes beyond the heart's {heart.n_nodes}: "
            "not this subject's posterior (pass --subject)"
        )
    best = post.best_index()
    acts = [problem.activation(post.theta[i]) for i in range(post.n_particles)] if problem is not None else particles(post)
    act = [acts[best]]
    if problem is not None:
        sim = problem.simulator
    else:
        from ...signals import ECG

        tgt = ECG.from_csv(content.folder / "target.csv") if target is not None else None
        kw = {"sampling_hz": tgt.sampling_hz} if tgt is not None else {}
        sim = Simulator(heart, None if tgt is None else tgt.leads, tgt, duration_ms=float(s.get("window_ms", 150.0)), **kw)
    with torch.no_grad():
        run = sim.simulate(*batch(act), electrode_batch(act))
    lat = run.lat[0].detach().cpu().numpy().astype(float)
    add_mesh(content, heart.nodes, heart.tetrahedra, str(content.folder))
    add_field(content, "lat_best", "Activation time, best particle", "ms", lat)
    lats = []
    with torch.no_grad():
        for a in range(0, len(acts), BATCH):
            lats.append(
                sim.simulate(*batch(acts[a : a + BATCH]), electrode_batch(acts[a : a + BATCH])).lat.detach().cpu().numpy()
            )
    lats = np.concatenate(lats).astype(np.float64)
    w = post.weights.numpy().astype(np.float64)
    w = w / w.sum()
    d = lats - lats[:1]  # deviations from one particle: exactly zero where all particles agree
    dm = w @ d
    add_field(content, "lat_mean", "Posterior LAT mean (weighted population)", "ms", lats[0] + dm)
    add_field(content, "lat_std", "Posterior LAT standard deviation (weighted population)", "ms", np.sqrt(w @ (d - dm) ** 2))
    n = int(run.qrs_duration_ms[0]) + 1 if np.isfinite(float(run.qrs_duration_ms[0])) else run.ecg.data.shape[2]
    ecg = run.ecg.data[0, :, :n].detach().cpu().numpy().astype(float)
    content.ecgs.append(Trace("best particle", np.arange(ecg.shape[1]) * 1000.0 / sim.sampling_hz, tuple(sim.leads), ecg))
    if post.candidate_nodes is not None:
        cands = np.asarray(post.candidate_nodes)
        w = post.weights.numpy().astype(float)
        prob = (w[:, None] * post.roots.numpy()).sum(0) / w.sum()
        content.points.append(
            Points("root-node probability", np.asarray(heart.nodes)[cands], prob, "posterior probability", "", cands)
        )
    roots = np.asarray(post.root_nodes_of(best), dtype=np.int64)
    times = np.asarray(post.root_times_of(best), dtype=float)
    content.points.append(Points("best particle's roots", np.asarray(heart.nodes)[roots], times, "root time", "ms", roots))


def predict(content: Content) -> None:
    """A predict folder: posterior LAT mean / std / quantiles, root probability, ECG band."""
    _summary(content)
    add_images(content)
    f = content.folder
    pdata = _mesh_of(content, "lat_uncertainty.vtu")
    if pdata is not None:
        labels = {
            "lat_mean": "Posterior LAT mean",
            "lat_std": "Posterior LAT standard deviation",
            "lat_q05": "Posterior LAT 5 % quantile",
            "lat_q95": "Posterior LAT 95 % quantile",
        }
        for key, label in labels.items():
            if key in pdata:
                add_field(content, key, label, "ms", pdata[key])
    if (f / "root_probability.vtp").is_file():
        pts, _, _, pf = read_polylines(f / "root_probability.vtp")
        nodes = pf["node"].astype(np.int64) if "node" in pf else None
        content.points.append(Points("root-node probability", pts, pf["probability"], "posterior probability", "", nodes))
    inference_folder = Path(str(content.summary.get("posterior", "")))
    if (f / "ecg_band.csv").is_file():
        band = read_band(f / "ecg_band.csv")
        target = inference_folder / "target.csv"
        if str(inference_folder) and target.is_file():
            content.ecgs.append(read_ecg(target, "target"))
        content.ecgs.append(band)


def twin(content: Content) -> None:
    """A twin folder: per configuration the monodomain LAT, its difference from the Eikonal's, the
    network with its PMJs and the ECG; the Eikonal LAT; the clinical and Eikonal ECGs."""
    s = _summary(content)
    add_images(content)
    f = content.folder
    configs = list(s.get("configurations", {})) or sorted(p.stem[len("activation_") :] for p in f.glob("activation_*.vtu"))
    for name, label in (("ecg_clinical.csv", "clinical target"), ("ecg_eikonal.csv", "Eikonal (best particle)")):
        if (f / name).is_file():
            content.ecgs.append(read_ecg(f / name, label))
    for c in configs:
        if (f / c / "ecg.csv").is_file():
            content.ecgs.append(read_ecg(f / c / "ecg.csv", f"monodomain, {c}"))
    for c in configs:
        vtu = f / f"activation_{c}.vtu"
        if not vtu.is_file():
            content.notes.append(f"Configuration {c!r}: no activation_{c}.vtu in the folder.")
            continue
        nodes, tets, pdata = read_vtu(vtu)
        if content.surface is None:
            add_mesh(content, nodes, tets, str(vtu))
            add_field(content, "lat_eikonal", "Eikonal LAT (the inferred activation)", "ms", pdata["lat_eikonal"])
        add_field(content, f"lat_monodomain_{c}", f"Monodomain LAT, {c} (-1: not activated)", "ms", pdata["lat_monodomain"])
        add_field(content, f"lat_difference_{c}", f"Monodomain - Eikonal LAT, {c}", "ms", pdata["lat_difference"])
    for c in configs:
        vtp = f / f"network_{c}.vtp"
        if vtp.is_file():
            pts, lines, _, pf = read_polylines(vtp)
            pmj = pf.get("is_pmj", np.zeros(len(pts))) > 0.5
            nodes = pf["heart_node"].astype(np.int64) if "heart_node" in pf else None
            content.points.append(
                Points(f"Purkinje network, {c}", pts, pf["lat"], "Purkinje LAT (-1: not activated)", "ms", nodes, lines, pmj)
            )
    act = s.get("activation", {})
    if "root_nodes" in act and content.surface is not None:
        content.notes.append(
            "The roots configuration stimulates the inferred root nodes; the networks' PMJs are drawn as markers."
        )


def virtual_patient(content: Content) -> None:
    """A virtual patient (``purkinfer synthesize``): its true LAT fields, its ECG and, when scored,
    ``score.json`` and ``score.png``."""
    _summary(content)
    add_images(content)
    f = content.folder
    pdata = _mesh_of(content, "truth_lat.vtu")
    if pdata is not None:
        for key, values in pdata.items():
            if np.asarray(values).ndim == 1:
                add_field(content, key, f"True {key}", "ms" if "lat" in key else "", values)
    if (f / "ecg.csv").is_file():
        content.ecgs.append(read_ecg(f / "ecg.csv", "virtual patient ECG"))
    if (f / "score.json").is_file():
        content.tables.append(("Score (score.json)", read_json(f / "score.json")))


def score(content: Content) -> None:
    """A score folder (``purkinfer score``): ``score.json`` as a table, ``score.png``, and links to
    the reports of the virtual patient and the inference it compares (relative where they lie
    beside it)."""
    import os

    content.summary = read_json(content.folder / "score.json")
    add_images(content)
    for key, label in (("truth", "Virtual patient"), ("posterior", "Inference")):
        target = content.summary.get(key)
        if isinstance(target, str) and (Path(target) / "report.html").is_file():
            content.links.append((label, os.path.relpath(Path(target) / "report.html", content.folder)))


def cohort(content: Content) -> None:
    """A cohort folder: ``cohort.csv`` as a sortable table linking to each job's report."""
    _summary(content)
    add_images(content)
    content.cohort = read_cohort_table(content.folder)


def twin_particles(content: Content) -> None:
    """A folder of twins of K particles: the population's monodomain LAT mean and std per
    configuration beside the Eikonal's, its ECG band per configuration, the selection (when one
    was made) and links to each particle's report."""
    _summary(content)
    f = content.folder
    pdata = _mesh_of(content, "lat_uncertainty.vtu")
    if pdata is not None:
        names = {"lat_mean_": "Twin population LAT mean", "lat_std_": "Twin population LAT standard deviation"}
        for key, values in pdata.items():
            for prefix, label in names.items():
                if key.startswith(prefix) and np.asarray(values).ndim == 1:
                    add_field(content, key, f"{label}, {key[len(prefix) :]} (-1: not activated)", "ms", values)
    if (f / "ecg_band.csv").is_file():
        content.ecgs.extend(read_twin_band(f / "ecg_band.csv"))
    if (f / "selected.json").is_file():
        content.tables.append(("Selected particle (selected.json)", read_json(f / "selected.json")))
    for p in sorted(content.folder.glob("particle_*")):
        if (p / "summary.json").is_file():
            content.links.append((p.name, f"{p.name}/report.html"))
