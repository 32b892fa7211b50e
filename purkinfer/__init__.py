"""purkinfer: cardiac digital twins of the ventricular activation sequence.

``import purkinfer as pk`` is the front door. Each name loads its module on first use (PEP 562),
so ``import purkinfer`` and ``import purkinfer.forward`` load no job of the application layer
(``purkinfer.pipeline``). ``pk.infer`` is the inference job; the heart-free engine beneath it
stays the package ``purkinfer.infer``, imported by its full name (``from purkinfer.infer import
SMCABC``).

The data (lengths mm, times ms, speeds mm/ms):

- ``Heart``: the validated, immutable biventricular geometry (``purkinfer.geometry``).
- ``ECG``: named leads, ``data`` (B, L, T) at ``sampling_hz`` (``purkinfer.signals``).
- ``Activation``: conduction speeds by name, root nodes and root times, the one description of an
  activation every stage reads and writes (``purkinfer.forward.activation``).
- ``Subject``, ``load_subject(spec)``: a heart with its clinical ECG, from a shipped name
  (``"dti004"``), ``"synthetic:S"`` (the built-in heart at S mm), a subject TOML or a folder
  (``purkinfer.subjects``).
- ``PurkinferError``: the base class of every error raised for bad input (``purkinfer.errors``).

The jobs (``purkinfer.pipeline``):

- ``simulate_qrs(heart, activation)``: the pseudo-ECG of an activation, cut to its QRS.
- ``infer(subject, recipe, conduction, ...)``: SMC-ABC inference of root nodes and speeds from an
  ECG, returning an ``InferenceResult``; ``load_recipe`` and ``load_conduction`` read the shipped
  recipes and conduction configurations, or TOML files.
- ``build_twin(subject, posterior=... | params=..., options=TwinOptions(...))``: the calibrated
  monodomain twin of an inferred activation.
- ``Cohort``, ``read_cohort(path)``: many inferences (subjects × conductions × seeds) on Dask.
- ``predict(subject, folder, out)``: the posterior-predictive files of an inference folder;
  ``predictive(heart, posterior)`` the same in memory.
- ``compare_models(subject, configurations, ...)``: posterior probabilities of conduction
  configurations (ABC evidence); ``compare_conduction`` the discrepancy comparison.
"""

import importlib
import sys
import types

__version__ = "0.1.0"

#: Front-door name -> (module, attribute): the table the lazy loader reads (``__all__`` lists the
#: same names, written out for static tools; ``tests/test_front_door.py`` holds them equal).
_EXPORTS = {
    "Heart": ("purkinfer.geometry", "Heart"),
    "ECG": ("purkinfer.signals", "ECG"),
    "PurkinferError": ("purkinfer.errors", "PurkinferError"),
    "Activation": ("purkinfer.forward.activation", "Activation"),
    "Subject": ("purkinfer.subjects", "Subject"),
    "load_subject": ("purkinfer.subjects", "load_subject"),
    "simulate_qrs": ("purkinfer.pipeline.simulate", "simulated_qrs"),
    "infer": ("purkinfer.pipeline.inference", "infer"),
    "InferenceResult": ("purkinfer.pipeline.inference", "InferenceResult"),
    "load_recipe": ("purkinfer.pipeline.recipes", "load_recipe"),
    "load_conduction": ("purkinfer.pipeline.recipes", "load_conduction"),
    "build_twin": ("purkinfer.pipeline.twin", "build"),
    "TwinOptions": ("purkinfer.pipeline.twin", "TwinOptions"),
    "Cohort": ("purkinfer.pipeline.cohort", "Cohort"),
    "read_cohort": ("purkinfer.pipeline.cohort", "read_cohort"),
    "predict": ("purkinfer.pipeline.predict", "run_predict"),
    "predictive": ("purkinfer.pipeline.predict", "predictive"),
    "compare_models": ("purkinfer.pipeline.model_choice", "compare_models"),
    "compare_conduction": ("purkinfer.pipeline.disease", "compare_conduction"),
}

__all__ = [
    "ECG",
    "Activation",
    "Cohort",
    "Heart",
    "InferenceResult",
    "PurkinferError",
    "Subject",
    "TwinOptions",
    "__version__",
    "build_twin",
    "compare_conduction",
    "compare_models",
    "infer",
    "load_conduction",
    "load_recipe",
    "load_subject",
    "predict",
    "predictive",
    "read_cohort",
    "simulate_qrs",
]


def __getattr__(name: str):
    """Load a front-door name from its module on first access, then keep it in the namespace."""
    try:
        module, attribute = _EXPORTS[name]
    except KeyError:
        raise AttributeError(f"module 'purkinfer' has no attribute {name!r}") from None
    value = getattr(importlib.import_module(module), attribute)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    """The module's own names plus the front door's, loaded or not."""
    return sorted({*globals(), *_EXPORTS})


class _FrontDoor(types.ModuleType):
    """The package's module type: a front-door name is never rebound to a subpackage.

    Importing a subpackage binds it as an attribute of its parent. ``infer`` names both the job
    (``pk.infer``) and the engine package ``purkinfer.infer``, which the pipeline imports; without
    this, the first such import would replace ``pk.infer`` with the engine package."""

    def __setattr__(self, name, value):
        if name in _EXPORTS and isinstance(value, types.ModuleType):
            return
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _FrontDoor
