"""qcar_jax: differentiable solver and parameter fitter for a nonlinear quarter car.

Physics runs in float64: enable it at program start with
``jax.config.update("jax_enable_x64", True)`` (the ``qcar`` CLI and the tests do;
the library never changes global JAX settings). Conventions: MODEL.md.
"""

from ._errors import QcarInputError as QcarInputError
from ._io import read_table as read_table
from .identify._fit import FIT_NAMES as FIT_NAMES
from .identify._fit import FitResult as FitResult
from .identify._fit import fit as fit
from .identify._fit import fitted_channels as fitted_channels
from .identify._fleet import fit_fleet as fit_fleet
from .identify._logs import Log as Log
from .identify._logs import estimate_noise as estimate_noise
from .identify._logs import make_log as make_log
from .identify._logs import read_log as read_log
from .identify._logs import synthetic_log as synthetic_log
from .identify._logs import write_log as write_log
from .identify._stepped_sine import fit_stepped_sine as fit_stepped_sine
from .identify._stepped_sine import read_stepped_sine as read_stepped_sine
from .model._car import PARAM_NAMES as PARAM_NAMES
from .model._car import PRESETS as PRESETS
from .model._car import QuarterCar as QuarterCar
from .model._car import validate as validate
from .model._equations import accelerations as accelerations
from .model._equations import mechanical_energy as mechanical_energy
from .model._equations import tire_force as tire_force
from .model._equations import vector_field as vector_field
from .model._linear import linear_response as linear_response
from .model._normal_form import EIGENVECTOR_SCALING as EIGENVECTOR_SCALING
from .model._normal_form import NormalForm as NormalForm
from .model._normal_form import normal_form as normal_form
from .model._roads import ISO8608 as ISO8608
from .model._roads import Bump as Bump
from .model._roads import Chirp as Chirp
from .model._roads import Harmonic as Harmonic
from .model._roads import Road as Road
from .model._roads import Sampled as Sampled
from .model._roads import iso8608_gd0 as iso8608_gd0
from .model._roads import parse_road as parse_road
from .ride._metrics import METRIC_NAMES as METRIC_NAMES
from .ride._metrics import Metrics as Metrics
from .ride._metrics import road_metrics as road_metrics
from .ride._metrics import simulated_metrics as simulated_metrics
from .ride._metrics import white_noise_metrics as white_noise_metrics
from .ride._spectral import ResponseStatistics as ResponseStatistics
from .ride._spectral import RoadSpectrum as RoadSpectrum
from .ride._spectral import response_statistics as response_statistics
from .ride._tuning import TuningResult as TuningResult
from .ride._tuning import pareto_front as pareto_front
from .ride._tuning import sensitivities as sensitivities
from .ride._tuning import tune as tune
from .ride._weighting import wk_response as wk_response
from .steady._asymptotic import AsymptoticSteadyState as AsymptoticSteadyState
from .steady._asymptotic import ChannelHarmonics as ChannelHarmonics
from .steady._asymptotic import asymptotic_steady_state as asymptotic_steady_state
from .steady._asymptotic import asymptotic_sweep as asymptotic_sweep
from .steady._continuation import Branch as Branch
from .steady._continuation import continuation as continuation
from .steady._continuation import sweep_up_down as sweep_up_down
from .steady._harmonics import Harmonics as Harmonics
from .steady._multiple_scales import FoldPoints as FoldPoints
from .steady._multiple_scales import ResonanceParameters as ResonanceParameters
from .steady._multiple_scales import backbone as backbone
from .steady._multiple_scales import backbone_frequency as backbone_frequency
from .steady._multiple_scales import fold_points as fold_points
from .steady._multiple_scales import frequency_response as frequency_response
from .steady._multiple_scales import resonance_parameters as resonance_parameters
from .steady._multiple_scales import response_curve as response_curve
from .steady._periodic import HarmonicBalance as HarmonicBalance
from .steady._periodic import PeriodicSteadyState as PeriodicSteadyState
from .steady._periodic import Shooting as Shooting
from .steady._periodic import periodic_steady_state as periodic_steady_state
from .steady._sweep import exact_sweep as exact_sweep
from .transient._simulate import SIMULATE_COLUMNS as SIMULATE_COLUMNS
from .transient._simulate import Simulation as Simulation
from .transient._simulate import equilibrium_state as equilibrium_state
from .transient._simulate import simulate as simulate

__version__ = "0.1.0"
