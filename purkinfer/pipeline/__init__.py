"""The application layer: the jobs that join hearts, conduction systems, the forward model and
the inference engine (the library packages below know nothing of jobs, run folders or the CLI).

One module per job: :mod:`.simulate`, :mod:`.purkinje`, :mod:`.inference` (``infer``),
:mod:`.demo`; :mod:`.heart_problem` and :mod:`.recipes` are what they share. A heart inference
from Python::

    from purkinfer.pipeline import infer
    result = infer("dti004", recipe="smc-abc", conduction="pk200")
    result.best()            # Activation: speeds by name, mesh root nodes, root times
"""

from .heart_problem import HeartProblem, conduction_system
from .inference import InferenceResult, infer, run_inference
from .recipes import Recipe, load_conduction, load_recipe
from .simulate import simulated_qrs

__all__ = [
    "HeartProblem",
    "InferenceResult",
    "Recipe",
    "conduction_system",
    "infer",
    "load_conduction",
    "load_recipe",
    "run_inference",
    "simulated_qrs",
]
