"""The experiment of Sec. 6 on a virtual rig, and the same analysis for recorded data."""
from .protocol import ExperimentResult, close_loop, frozen_controller, measure_transmissibility, run_experiment
from .rig import AXES, VirtualRig, perturbed_model

__all__ = ["AXES", "ExperimentResult", "VirtualRig", "close_loop", "frozen_controller",
           "measure_transmissibility", "perturbed_model", "run_experiment"]
