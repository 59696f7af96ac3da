"""The experiment of Sec. 6 on a virtual rig, and the same analysis for recorded data."""
from .protocol import ExperimentResult, close_loop, frozen_controller, measure_transmissibility, run_experiment
from .rig import (AXES, PAPER_EXCITED_AXES, VirtualRig, default_excited_axes, default_measured_axes,
                  perturbed_model)

__all__ = ["AXES", "PAPER_EXCITED_AXES", "ExperimentResult", "VirtualRig", "close_loop", "default_excited_axes",
           "default_measured_axes", "frozen_controller", "measure_transmissibility", "perturbed_model",
           "run_experiment"]
