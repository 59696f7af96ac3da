"""hardmount: self-tuning MIMO disturbance feedforward for active hard-mounted vibration isolators.

An implementation of Beijen, Heertjes, van Dijk and Hakvoort, "Self-tuning MIMO
disturbance feedforward control for active hard-mounted vibration isolators",
Control Engineering Practice 72 (2018) 90-103. Equation numbers in docstrings are
the paper's.

The main workflow needs this one import::

    import hardmount as hm
    model = hm.load_model(hm.example_model_path())     # or your own .toml / .npz / .mat
    design = hm.design_self_tuning(model, a_hz=2.0, n=5)
    result = hm.simulate(design, 60.0)

Frequencies that a user passes or reads are in Hz (names end in ``_hz``).
"""
from importlib import resources as _resources
from pathlib import Path as _Path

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
from .lti import StateSpace, Zpk, siso_bank
from .plant_forms import (MAX_LAG, DiscreteTf, FrfFit, LaggedModal, as_state_space, discrete_tf, discrete_tf_matrix,
                          fit_frf, to_lagged_modal, to_modal)
from .realization import Balanced, balred, minreal
from .model import MechanicalModel, ModelError, load_model, stewart_flexible, stewart_rigid
from .plant_file import Plant, PlantError, load_plant, make_plant, save_plant
from .identify import Identification, identify
from .frf import FrfEstimate, estimate_frf
from .recording import Recording, load_recording, save_recording
from .selftuning.analysis import SprResult, spr_check
from .selftuning.checks import DesignCheck, DesignCheckError, check_design
from .selftuning.design import SelfTuningDesign, design_self_tuning, discrete_plant
from .selftuning.general import design_general, general_closed_loop
from .selftuning.entry import design
from .spec import BASES, UPDATES, BasisSpec, ControllerSpec, UpdateSpec
from .spec import BASIS_SPECS as _BASIS_SPECS, UPDATE_SPECS as _UPDATE_SPECS
from .selftuning.simulate import SimulationResult, build_closed_loop, build_controller, simulate
from .selftuning.wopt import OptimalWeights, optimal_weights
from .selftuning.wiener import WienerWeights, basis_freqresp, wiener_weights
from .plant import (
    compliance_direct,
    compliance_ss,
    primary_path_direct,
    primary_path_ss,
    secondary_path_direct,
    secondary_path_ss,
)

#: One class per basis and update of the core (hardmount.spec: TappedDelay, Laguerre, ...).
globals().update({_c.__name__: _c for _c in (*_BASIS_SPECS.values(), *_UPDATE_SPECS.values())})


def example_model_path() -> _Path:
    """The example isolator model that ships with hardmount (data/three_mount_table.toml):
    a 25 kg table on three hard mounts with a payload; a template for your own file."""
    return _Path(str(_resources.files("hardmount").joinpath("data/three_mount_table.toml")))


__all__ = [
    "__version__",
    "FrfEstimate",
    "OptimalWeights",
    "Recording",
    "SelfTuningDesign",
    "SimulationResult",
    "SprResult",
    "build_closed_loop",
    "check_design",
    "design",
    "DesignCheck",
    "DesignCheckError",
    "DiscreteTf",
    "FrfFit",
    "LaggedModal",
    "MAX_LAG",
    "discrete_tf",
    "discrete_tf_matrix",
    "fit_frf",
    "to_lagged_modal",
    "to_modal",
    "Balanced",
    "balred",
    "minreal",
    "Plant",
    "PlantError",
    "load_plant",
    "make_plant",
    "save_plant",
    "Identification",
    "identify",
    "build_controller",
    "design_self_tuning",
    "design_general", "general_closed_loop",
    "discrete_plant",
    "estimate_frf",
    "example_model_path",
    "load_recording",
    "optimal_weights",
    "WienerWeights",
    "basis_freqresp",
    "wiener_weights",
    "save_recording",
    "simulate",
    "spr_check",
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
    "BASES", "UPDATES", "BasisSpec", "UpdateSpec", "ControllerSpec",
    *(_c.__name__ for _c in (*_BASIS_SPECS.values(), *_UPDATE_SPECS.values())),
]
