"""The self-tuning feedforward of Sec. 5: discrete design, optimal weights, simulation, analysis."""
from .design import SelfTuningDesign, design_self_tuning, discrete_plant

__all__ = ["SelfTuningDesign", "design_self_tuning", "discrete_plant"]
