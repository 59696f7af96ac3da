"""hardmount: self-tuning MIMO disturbance feedforward for active hard-mounted vibration isolators.

An implementation of Beijen, Heertjes, van Dijk and Hakvoort, "Self-tuning MIMO
disturbance feedforward control for active hard-mounted vibration isolators",
Control Engineering Practice 72 (2018) 90-103. Equation numbers in docstrings are
the paper's.
"""
from ._core import __version__
from .analysis import (
    FrequencyResponse,
    log_frequencies,
    model_based_transmissibility,
    noise_sensitivities,
    process_sensitivity,
    sensitivity,
    transmissibility,
)
from .controllers import (
    ApproximateFeedforward,
    SkyhookFeedback,
    WeakIntegrator,
    WienerFeedforward,
    noise_shaping_filter,
    sensor_conditioning_filter,
)
from .error_filter import ErrorFilter, RemarkOneError, error_filter
from .filtering import lsim_discrete, sosfilt
from .lti import StateSpace, Zpk, as_state_space, siso_bank
from .model import MechanicalModel, ModelError, load_model, stewart_flexible, stewart_rigid
from .plant import (
    compliance_direct,
    compliance_ss,
    primary_path_direct,
    primary_path_ss,
    secondary_path_direct,
    secondary_path_ss,
)

__all__ = [
    "__version__",
    "ApproximateFeedforward",
    "ErrorFilter",
    "FrequencyResponse",
    "MechanicalModel",
    "ModelError",
    "RemarkOneError",
    "SkyhookFeedback",
    "StateSpace",
    "WeakIntegrator",
    "WienerFeedforward",
    "Zpk",
    "as_state_space",
    "compliance_direct",
    "compliance_ss",
    "error_filter",
    "load_model",
    "log_frequencies",
    "lsim_discrete",
    "model_based_transmissibility",
    "noise_sensitivities",
    "noise_shaping_filter",
    "primary_path_direct",
    "primary_path_ss",
    "process_sensitivity",
    "secondary_path_direct",
    "secondary_path_ss",
    "sensitivity",
    "sensor_conditioning_filter",
    "siso_bank",
    "sosfilt",
    "stewart_flexible",
    "stewart_rigid",
    "transmissibility",
]
