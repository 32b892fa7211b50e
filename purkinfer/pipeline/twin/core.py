"""The :class:`Twin`: one particle's activation, its calibrations, grid, networks and monodomain
runs, and the configurations it has simulated."""

from __future__ import annotations

import math
import shutil
import sys
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from ...errors import ConfigError, where
from ...forward.activation import Activation
from ...signals import ECG
from .assembly import (
    coupled_solver,
    coupling_mode,
    n_pmj_cells,
    network_activation,
    pmj_spheres,
    resampled_network,
    root_spheres,
    run_solver,
    tissue_cell_model,
    tissue_solver,
)
from .calibration import (
    cache_folder,
    conductivity_calibration,
    pmj_calibration,
    transmural_calibration,
    with_transmural_factor,
)
from .figures import write_figures
from .grid import twin_grid, with_rv_ratio
from .metrics import ecg_agreement, endocardial_lags, lat_agreement, monodomain_qrs, run_lat
from .options import CONFIGURATIONS, QUIET_MS, TwinOptions, tissue_model_spec
from .progress import TwinStages, progress_modes
from .result import ConfigurationResult
from .runs import read_configuration, read_run, run_path, write_configuration, write_run, write_summary
from .search import balanced_factor_search


class Twin:
    """A subject's activation ready to be translated; :meth:`run` simulates one configuration.

    Build it with :func:`~purkinfer.pipeline.twin.build`. Attributes: ``heart``, ``activation``
    (onset-free root times as inferred), ``target`` (prepared clinical QRS), ``conduction``,
    ``options``, ``out`` (None: nothing written), ``eikonal`` (dict: ``lat`` (N,) ms, ``ecg``
    normalised, ``length`` (its QRS samples), ``qrs_duration_ms``), ``results`` (configuration
    name -> :class:`ConfigurationResult`), ``stages`` (:class:`~.progress.TwinStages`).
    ``progress``: False (silent), ``"auto"`` / ``"bar"`` / ``"log"`` (the stages: a bar on a
    terminal, one line per stage otherwise), True or ``"steps"`` (the stages, and each
    monodomain run's time-step bar and result line).
    """

    def __init__(
        self,
        heart,
        activation: Activation,
        target: ECG,
        conduction,
        options: TwinOptions | None = None,
        *,
        out=None,
        cache=None,
        system=None,
        name: str = "",
        progress: bool | str = False,
        resume: bool = False,
    ):
        from ...forward import Simulator
        from ...forward.activation import batch
        from ..heart_problem import conduction_system
        from ..targets import prepare_target

        self.heart, self.conduction = heart, conduction
        self.options = options or TwinOptions()
        self.activation = activation.check_nodes(heart.n_nodes, name or heart.name)
        if np.any(self.activation.electrode_vector() != 0):
            raise ConfigError(
                f"{where(name or heart.name, 'electrodes')}: this particle moves the electrodes "
                "(inferred electrode positions); the twin's ECGs use the heart's own electrodes, "
                "so move them in the subject's electrode file and pass the particle without them"
            )
        self.name = name or heart.name
        self.out = None if out is None else Path(out)
        self.cache = cache_folder(cache)
        stage_mode, self.progress = progress_modes(progress)  # self.progress: the per-step display
        self.resume = resume
        self.stages = TwinStages(stage_mode, f"twin {self.name}", ())
        self.target, self.target_report = prepare_target(target, 1000.0)
        self.system = system if system is not None else conduction_system(heart, conduction)
        window = max(150.0, self.target.duration_ms + 30.0)
        self.simulator = Simulator(heart, self.target.leads, self.target, duration_ms=window)
        sim = self.simulator.simulate(*batch([self.activation]))
        eik_len = int(min(round(float(sim.qrs_duration_ms[0])) + 1, sim.ecg.samples))
        self.eikonal = {
            "lat": sim.lat[0].double().numpy(),
            "ecg": sim.ecg,
            "length": eik_len,
            "qrs_duration_ms": float(sim.qrs_duration_ms[0]),
        }
        self._grid = self._calibration = self._rv_layer = None
        self._pmj = {}  # endocardial factor -> PMJ calibration
        self._purkinje_times: dict[str, np.ndarray] = {}
        #: ms: a run stops once no tissue cell has activated for this long (:func:`~.assembly.run_solver`).
        self.quiet_ms = QUIET_MS
        self.results: dict[str, ConfigurationResult] = {}

    # ------------------------------------------------------------------ inputs
    @property
    def clinical_qrs_ms(self) -> float:
        """QRS duration of the clinical target, ms (as prepared for the fit)."""
        return float(self.target_report["qrs_duration_target_ms"])

    @property
    def t_end_ms(self) -> float:
        """ms: how long a monodomain run may last (it stops earlier once quiet)."""
        return 60.0 + 2.0 * self.clinical_qrs_ms

    @property
    def eikonal_qrs(self) -> ECG:
        """The Eikonal QRS of the particle (normalised, cropped to its QRS duration)."""
        eik = self.eikonal["ecg"]
        return ECG(eik.data[:, :, : self.eikonal["length"]], eik.leads, eik.sampling_hz, "eikonal")

    @property
    def purkinje_speed(self) -> float | None:
        """mm/ms (= m/s): the particle's own if it carries one, else the configuration's."""
        v = self.activation.speeds.get("purkinje")
        if v is not None and math.isfinite(v):
            return float(v)
        return None if self.conduction.simultaneous else float(self.conduction.purkinje_speed)

    @property
    def grid(self):
        """The heart voxelised at ``dx`` with the Eikonal's fast endocardial layer (:func:`~.grid.twin_grid`)."""
        if self._grid is None:
            sp = self.activation.speeds
            self._grid = twin_grid(self.heart, self.options, sp["endo_dense"], sp["endo_sparse"])
        return self._grid

    @property
    def rv_layer(self) -> np.ndarray:
        """(n_cells,) bool: the RV's cubes of the :attr:`grid`'s fast layer
        (:func:`~purkinfer.monodomain.regions.rv_layer_cells`)."""
        if self._rv_layer is None:
            from ...monodomain.regions import rv_layer_cells

            self._rv_layer = rv_layer_cells(self.grid, self.heart)
        return self._rv_layer

    def layer_grid(self, rv_ratio: float = 1.0):
        """:attr:`grid` with its RV layer's conductivity factor × ``rv_ratio``."""
        return self.grid if rv_ratio == 1.0 else with_rv_ratio(self.grid, self.rv_layer, rv_ratio)

    def layer_lags(self, run: dict) -> dict:
        """ms: each ventricle's endocardial lag of ``run`` behind the Eikonal (:func:`~.metrics.endocardial_lags`)."""
        return endocardial_lags(run, self.grid, self.heart, self.eikonal["lat"])

    # ------------------------------------------------------------------ calibration
    def calibration(self) -> dict:
        """The calibrated conductivities (S/m; ``endo_factor``; ``purkinje``), from the cache when
        it holds this calibration (:func:`~.calibration.conductivity_calibration`), with the
        transmural factor (:func:`~.calibration.transmural_calibration`) under ``"transmural"``."""
        if self._calibration is not None:
            return self._calibration
        from ...monodomain.regions import transmural_axis

        sp = self.activation.speeds
        speeds = {"fibre": sp["fibre"], "sheet": sp["sheet"], "normal": sp["normal"], "endocardial": sp["endo_dense"]}
        if self.purkinje_speed is not None:
            speeds["purkinje"] = self.purkinje_speed
        cal = conductivity_calibration(self.options, speeds, self.cache)
        cal["transmural"] = transmural_calibration(
            self.options, sp, transmural_axis(self.heart), cal["conductivity"], Path(cal["path"])
        )
        self._calibration = cal
        return cal

    def tissue_conductivity(self) -> dict:
        """S/m: the calibrated fibre / sheet / normal conductivities with the transmural factor applied."""
        return with_transmural_factor(self.calibration())

    def pmj(self, factor: float | None = None) -> dict:
        """The PMJ coupling at this dx and endocardial factor (default: the calibrated one):
        N_PMJ = :attr:`n_pmj`, R_PMJ calibrated per factor (:func:`~.calibration.pmj_calibration`)."""
        cal = self.calibration()
        factor = float(cal["conductivity"]["endo_factor"] if factor is None else factor)
        if factor not in self._pmj:
            self._pmj[factor] = pmj_calibration(self.options, factor, self.n_pmj, self.tissue_conductivity(), Path(cal["path"]))
        return self._pmj[factor]

    def junction(self, factor: float, rv_ratio: float = 1.0) -> dict:
        """:meth:`pmj` for a run at LV factor ``factor`` and RV ratio ``rv_ratio``: one R for all
        junctions, calibrated into the faster of the two layers (the block threshold falls as the
        layer's factor grows, so no junction is driven closer to block than the margin)."""
        return self.pmj(factor * max(1.0, rv_ratio))

    @property
    def n_pmj(self) -> int:
        """Tissue cubes per PMJ (:func:`~.assembly.n_pmj_cells`)."""
        return n_pmj_cells(self.options)

    @property
    def pmj_coupling(self) -> str:
        """``"two-way"`` or ``"one-way"`` (:func:`~.assembly.coupling_mode`)."""
        return coupling_mode(self.options)

    def tissue_model(self):
        """The tissue's cell model on :attr:`grid` (:func:`~.assembly.tissue_cell_model`)."""
        return tissue_cell_model(self.options, self.grid)

    @property
    def tissue_model_name(self) -> str:
        """The tissue model as :func:`~purkinfer.monodomain.get_cell_model` (or, transmural, the
        family alone) names it: what :meth:`tissue_model` runs."""
        return tissue_model_spec(self.options)

    # ------------------------------------------------------------------ conduction systems
    def network(self, configuration: str):
        """The minimal or full :class:`~purkinfer.conduction.PurkinjeNetwork` of the particle."""
        from ...conduction import FullNetworkConfig, grow_full_network

        if self.purkinje_speed is None:
            raise ConfigError(
                f"{where(self.conduction.source or self.conduction.name, 'simultaneous')}: the "
                f"{configuration} network needs a Purkinje speed; {self.conduction.name} fires its "
                "roots simultaneously (use the roots configuration, or a pk200/pk400 inference)"
            )
        config = replace(self.conduction, purkinje_speed=self.purkinje_speed)
        minimal = self.system.network_for_nodes(self.activation.root_nodes, config)
        if configuration == "minimal":
            return minimal
        return grow_full_network(self.system, minimal, self.eikonal["lat"], FullNetworkConfig()).network

    def purkinje_domain(self, network):
        """The network resampled at ``purkinje_dx`` with the calibrated Purkinje conductivity."""
        return resampled_network(network, self.options, self.calibration()["conductivity"]["purkinje"])

    def root_stimuli(self):
        """Spheres of ``stimulus_radius_mm`` at the roots, at their times from the first root's."""
        return root_spheres(self.grid, self.heart, self.activation, self.options.stimulus_radius_mm)

    def purkinje_times(self, configuration: str, domain) -> np.ndarray:
        """(n_elements,) ms: the network alone in the monodomain, from the His pulse (cached)."""
        if configuration not in self._purkinje_times:
            self._purkinje_times[configuration] = network_activation(domain, self.options, self.t_end_ms)
        return self._purkinje_times[configuration]

    # ------------------------------------------------------------------ simulation
    def _solver(self, configuration: str, factor: float, network, rv_ratio: float = 1.0):
        """(solver, Purkinje domain or None) of one run at LV factor ``factor`` and RV ratio ``rv_ratio``."""
        from ...monodomain import Conductivity

        o, c = self.options, self.tissue_conductivity()
        sigma = Conductivity(c["fibre"], c["sheet"], c["normal"], factor, endo_isotropic=True)
        grid = self.layer_grid(rv_ratio)
        if configuration == "roots":
            return tissue_solver(grid, self.tissue_model(), sigma, self.root_stimuli(), o), None
        domain = self.purkinje_domain(network)
        if self.pmj_coupling == "one-way":
            stims = pmj_spheres(self.grid, domain, self.purkinje_times(configuration, domain), o, configuration)
            return tissue_solver(grid, self.tissue_model(), sigma, stims, o), domain
        pmj = self.junction(factor, rv_ratio)
        return coupled_solver(grid, self.tissue_model(), sigma, domain, o, pmj), domain

    def _simulate(self, configuration: str, factor: float, network, rv_ratio: float = 1.0) -> dict:
        """One monodomain run at endocardial factor ``factor``: tissue LAT, QRS duration, ECG frames.
        With ``out``, the run (tissue, or two-way coupled) checkpoints to
        ``<configuration>/search/k<factor>.ckpt`` and a finished run is kept as ``k<factor>.npz``
        (Vm frames in float32) until its configuration is written, so ``resume`` repeats no
        finished run and continues an interrupted one."""
        done = run_path(self.out, configuration, factor, rv_ratio, ".npz")
        if self.resume and done is not None and done.is_file():
            out = read_run(done)
            out["domain"] = None if network is None else self.purkinje_domain(network)
            self.stages.run_done(out["wall_time_s"])
            return out
        if network is not None and self.pmj_coupling == "two-way" and factor * max(1.0, rv_ratio) not in self._pmj:
            self.stages.stage(f"PMJ calibration, endocardial factor {factor * max(1.0, rv_ratio):.3g}")
            self.junction(factor, rv_ratio)
        self.stages.run(factor, rv_ratio)
        out = self._simulate_now(configuration, factor, network, rv_ratio)
        self.stages.run_done()
        if done is not None:
            write_run(done, out)
        return out

    def _simulate_now(self, configuration: str, factor: float, network, rv_ratio: float = 1.0) -> dict:
        solver, domain = self._solver(configuration, factor, network, rv_ratio)
        ckpt = run_path(self.out, configuration, factor, rv_ratio, ".ckpt")
        if ckpt is not None and not self.resume:
            ckpt.unlink(missing_ok=True)  # a fresh twin does not continue another's run
        one_way = domain is not None and self.pmj_coupling == "one-way"
        run = run_solver(
            solver,
            self.t_end_ms,
            self.options,
            domain=domain,
            purkinje_lat=self.purkinje_times(configuration, domain) if one_way else None,
            progress=self.progress,
            checkpoint=ckpt,
            quiet_ms=self.quiet_ms,
        )
        return {"factor": float(factor), "rv_ratio": float(rv_ratio), **run}

    def run(self, configuration: str) -> ConfigurationResult:
        """Translate and simulate one configuration; writes its files when the twin has ``out``
        (and, on a rerun, returns the finished one from there)."""
        if configuration not in CONFIGURATIONS:
            raise ConfigError(f"{where('twin', 'configuration')}: expected one of {CONFIGURATIONS}, got {configuration!r}")
        self.stages.configuration(configuration)
        done = read_configuration(self.out, configuration) if self.out is not None and self.resume else None
        if done is not None:
            self.results[configuration] = done
            runs = done.metrics.get("search", [])
            self.stages.configuration_done(done.metrics.get("monodomain_runs", len(runs)), [r["wall_time_s"] for r in runs])
            return done
        t0 = time.perf_counter()
        network = None if configuration == "roots" else self.network(configuration)
        o = self.options
        k0 = float(self.calibration()["conductivity"].get("endo_factor", 1.0))
        balance = o.balance_ventricles and self.rv_layer.any()
        found, best = balanced_factor_search(
            lambda k, r: self._simulate(configuration, k, network, r),
            self.clinical_qrs_ms,
            k0,
            o.endo_factor_bounds,
            o.qrs_tolerance_ms,
            o.max_runs,
            lags=self.layer_lags if balance else None,
            log=self._log(configuration),
        )
        result = self._compare(configuration, best, found, network, time.perf_counter() - t0)
        self.results[configuration] = result
        self.stages.configuration_done(len(found))
        if self.out is not None:
            write_configuration(self.out, result, best, self.heart, self.eikonal["lat"])
            shutil.rmtree(self.out / configuration / "search", ignore_errors=True)
        return result

    def run_all(self, configurations=CONFIGURATIONS) -> dict:
        """Run several configurations and write ``summary.json`` and the figures; returns the summary.
        The networks need a Purkinje speed: under a simultaneous configuration ``minimal`` and
        ``full`` are reported as skipped when asked for among others, an error when asked alone."""
        skipped = {}
        for name in configurations:
            if name != "roots" and self.purkinje_speed is None and len(configurations) > 1:
                skipped[name] = f"{self.conduction.name} has no Purkinje speed (simultaneous roots)"
        self.stages.configurations = [name for name in configurations if name not in skipped]
        self.stages.stage("grid and calibration")
        self.calibration()
        _ = self.rv_layer if self.options.balance_ventricles else self.grid  # made in this stage, not in the first run's
        for name in self.stages.configurations:
            self.run(name)
        self.stages.stage("outputs and figures")
        summary = self.summary(skipped)
        if self.out is not None:
            if self.results:
                write_figures(
                    self.out, self.name, self.heart, self.simulator.target, self.eikonal_qrs, self.eikonal["lat"], self.results
                )
            write_summary(self.out, summary, self.simulator.target, self.eikonal_qrs)
        return summary

    def export(self, configuration: str, kind: str, folder) -> dict:
        """Write a finished configuration (its conductivities and endocardial factor, network, PMJs
        and stimuli) as ``kind`` = ``"monoalg3d"`` or ``"opencarp"`` input into ``folder``
        (:mod:`purkinfer.monodomain.export`; openCARP takes the tissue and root stimuli only). The
        conductivities are the twin's (transmural factor included); the fast layer is exported as
        MonoAlg3D's, all three tissue conductivities × the endocardial factor, since its input has
        no isotropic layer — the exported layer is anisotropic where the twin's is isotropic — and
        at one factor: the sparse region's and the RV's own factors are not carried, and the
        written header says so. A one-way (coarse) twin's network is exported with the paper's
        500 kΩ junctions and N_PMJ scaled to ``dx``: run such an export at ``dx`` ≤ 0.5 mm."""
        from ...monodomain import Conductivity, his_stimulus
        from ...monodomain.export import write_monoalg3d, write_opencarp

        if configuration not in self.results:
            raise ConfigError(f"{where('twin export', 'configuration')}: {configuration!r} has not been run")
        result = self.results[configuration]
        c = result.conductivities
        sigma = Conductivity(c["fibre"], c["sheet"], c["normal"], c["endo_factor"])
        grid = self.layer_grid(result.rv_layer_ratio)
        o = self.options
        common = {"tissue_model": self.tissue_model_name, "dt": o.dt, "t_end": self.t_end_ms}
        if configuration == "roots":
            stims = self.root_stimuli()
            if kind == "opencarp":
                return write_opencarp(folder, grid, sigma, stimuli=stims, **common)
            return write_monoalg3d(folder, grid, sigma, stimuli=stims, purkinje_model=o.purkinje_model, **common)
        if kind == "opencarp":
            raise ConfigError(
                f"{where('twin export', '--export')}: openCARP input carries no Purkinje network; "
                f"export the roots configuration, or {configuration} to monoalg3d"
            )
        network = self.network(configuration)
        domain = self.purkinje_domain(network)
        pmj = (
            self.junction(c["endo_factor"], result.rv_layer_ratio)
            if self.pmj_coupling == "two-way"
            else {"r_pmj": 500.0, "n_pmj": self.n_pmj}
        )
        n_pmj = min(pmj["n_pmj"], self.grid.n_cells // max(1, int(network.is_pmj.sum())))
        return write_monoalg3d(
            folder,
            grid,
            sigma,
            network=network,
            purkinje_sigma=c["purkinje"],
            r_pmj=pmj["r_pmj"],
            n_pmj=n_pmj,
            his=his_stimulus(domain),
            purkinje_model=o.purkinje_model,
            purkinje_dx=o.purkinje_dx,
            **common,
        )

    def summary(self, skipped: dict | None = None) -> dict:
        """The twin's ``summary.json``: subject, conduction, activation, options, grid, calibration,
        PMJ calibrations, QRS durations, target report and each configuration's metrics."""
        cal = self.calibration()
        return {
            "subject": self.name,
            "conduction": self.conduction.name,
            "activation": self.activation.to_dict(),
            "options": {
                k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self.options).items() if k != "checkpoint_every_s"
            },
            "grid": {
                "cells": int(self.grid.n_cells),
                "endocardial_cells": int(self.grid.endocardium.sum()),
                "dx_mm": self.grid.dx,
                "myocardial_volume_ml": self.grid.n_cells * self.grid.cell_volume / 1000.0,
                "mesh_volume_ml": float(self.heart.volume_ml) if self.heart.tetrahedra is not None else None,
            },
            "calibration": {
                k: cal[k]
                for k in ("conductivity", "measured", "target", "cached", "path", "iterations", "wall_time_s", "transmural")
            },
            "pmj": list(self._pmj.values()),
            "eikonal_qrs_duration_ms": self.eikonal["qrs_duration_ms"],
            "qrs_duration_clinical_ms": self.clinical_qrs_ms,
            "target": self.target_report,
            "configurations": {name: r.metrics for name, r in self.results.items()},
            "skipped": skipped or {},
        }

    # ------------------------------------------------------------------ comparison
    def _compare(self, configuration, best: dict, found: list, network, wall: float) -> ConfigurationResult:
        """The kept run ``best`` of the search ``found`` compared with the clinical QRS and the Eikonal."""
        qrs = best["qrs_duration_ms"]
        ecg = monodomain_qrs(
            best, configuration, simulator=self.simulator, grid=self.grid, heart=self.heart, frame_ms=self.options.frame_ms
        )
        target, eik = self.simulator.target, self.eikonal
        per_lead, pcc_eik = ecg_agreement(ecg, qrs, target, eik)
        lat = run_lat(best, self.grid, self.heart)
        mae, pearson = lat_agreement(lat, eik["lat"], self.heart.endocardium)
        cal = self.tissue_conductivity()
        lags = best.get("layer_lags") or self.layer_lags(best)
        m = {
            "pcc_clinical": float(per_lead.mean()),
            "pcc_clinical_per_lead": dict(zip(target.leads, per_lead.round(4).tolist())),
            "qrs_duration_ms": qrs,
            "qrs_duration_clinical_ms": self.clinical_qrs_ms,
            "qrs_duration_difference_ms": qrs - self.clinical_qrs_ms,
            "qrs_duration_eikonal_ms": eik["qrs_duration_ms"],
            "pcc_eikonal": float(pcc_eik.mean()),
            "lat_mae_ms": mae,
            "lat_pearson": pearson,
            "endo_scaling_factor": best["factor"],
            "rv_layer_ratio": best["rv_ratio"],
            "endo_lag_lv_ms": lags["lv"],
            "endo_lag_rv_ms": lags["rv"],
            "qrs_matched": abs(qrs - self.clinical_qrs_ms) <= self.options.qrs_tolerance_ms,
            "monodomain_runs": len(found),
            "search": [
                {k: r[k] for k in ("factor", "rv_ratio", "qrs_duration_ms", "activated_fraction", "wall_time_s")} for r in found
            ],
            "wall_time_s": wall,
            "conductivities": {
                "fibre": cal["fibre"],
                "sheet": cal["sheet"],
                "normal": cal["normal"],
                "endo_factor": best["factor"],
                "rv_endo_factor": best["factor"] * best["rv_ratio"],
                "purkinje": cal.get("purkinje") if network else None,
            },
            "tissue_activated_fraction": best["activated_fraction"],
        }
        if best["domain"] is not None:
            m.update(
                {
                    "purkinje_elements": int(best["domain"].n_elements),
                    "pmj_coupling": self.pmj_coupling,
                    "pmjs": int(best["domain"].is_pmj.sum()),
                }
            )
            if self.pmj_coupling == "two-way":
                m["pmj_calibration"] = {k: v for k, v in self.junction(best["factor"], best["rv_ratio"]).items() if k != "cached"}
        if best["pmj"] is not None:
            pmj = best["pmj"]
            delay = pmj["delay"][pmj["direction"] == "anterograde"]
            m.update(
                {
                    "pmj_anterograde": int((pmj["direction"] == "anterograde").sum()),
                    "pmj_blocked": int(pmj["blocked"].sum()),
                    "pmj_delay_median_ms": float(np.median(delay)) if delay.size else None,
                }
            )
        return ConfigurationResult(configuration, m, ecg, lat, best["purkinje_lat"], best["domain"], network, found)

    def _log(self, configuration):
        """One stderr line per run of ``configuration`` with ``progress``, else None."""
        if not self.progress:
            return None

        def log(row):
            rv = f" (RV x{row['rv_ratio']:.3g})" if row.get("rv_ratio", 1.0) != 1.0 else ""
            print(
                f"purkinfer twin {configuration}: run {row['run']}: endocardial factor {row['factor']:.3g}{rv} -> "
                f"QRS {row['qrs_duration_ms']:.1f} ms (clinical {self.clinical_qrs_ms:.1f} ms), "
                f"{row['wall_time_s']:.0f} s",
                file=sys.stderr,
            )

        return log


__all__ = ["Twin"]
