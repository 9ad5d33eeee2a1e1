"""qcar_jax: differentiable solver and parameter fitter for a nonlinear quarter car.

Physics runs in float64: enable it at program start with
``jax.config.update("jax_enable_x64", True)`` (the ``qcar`` CLI and the tests do;
the library never changes global JAX settings). Conventions: MODEL.md.
"""

from ._asymptotic import AsymptoticSteadyState as AsymptoticSteadyState
from ._asymptotic import ChannelHarmonics as ChannelHarmonics
from ._asymptotic import asymptotic_steady_state as asymptotic_steady_state
from ._asymptotic import asymptotic_sweep as asymptotic_sweep
from ._continuation import Branch as Branch
from ._continuation import continuation as continuation
from ._continuation import sweep_up_down as sweep_up_down
from ._dynamics import accelerations as accelerations
from ._dynamics import mechanical_energy as mechanical_energy
from ._dynamics import tire_force as tire_force
from ._dynamics import vector_field as vector_field
from ._errors import QcarInputError as QcarInputError
from ._fit import FIT_NAMES as FIT_NAMES
from ._fit import FitResult as FitResult
from ._fit import fit as fit
from ._fit import fitted_channels as fitted_channels
from ._fleet import fit_fleet as fit_fleet
from ._io import read_table as read_table
from ._linear import linear_response as linear_response
from ._logs import Log as Log
from ._logs import estimate_noise as estimate_noise
from ._logs import make_log as make_log
from ._logs import read_log as read_log
from ._logs import synthetic_log as synthetic_log
from ._logs import write_log as write_log
from ._metrics import METRIC_NAMES as METRIC_NAMES
from ._metrics import Metrics as Metrics
from ._metrics import road_metrics as road_metrics
from ._metrics import simulated_metrics as simulated_metrics
from ._metrics import white_noise_metrics as white_noise_metrics
from ._multiple_scales import FoldPoints as FoldPoints
from ._multiple_scales import ResonanceParameters as ResonanceParameters
from ._multiple_scales import backbone as backbone
from ._multiple_scales import backbone_frequency as backbone_frequency
from ._multiple_scales import fold_points as fold_points
from ._multiple_scales import frequency_response as frequency_response
from ._multiple_scales import resonance_parameters as resonance_parameters
from ._multiple_scales import response_curve as response_curve
from ._normal_form import EIGENVECTOR_SCALING as EIGENVECTOR_SCALING
from ._normal_form import NormalForm as NormalForm
from ._normal_form import normal_form as normal_form
from ._params import PARAM_NAMES as PARAM_NAMES
from ._params import PRESETS as PRESETS
from ._params import QuarterCar as QuarterCar
from ._params import validate as validate
from ._periodic import HarmonicBalance as HarmonicBalance
from ._periodic import PeriodicSteadyState as PeriodicSteadyState
from ._periodic import Shooting as Shooting
from ._periodic import periodic_steady_state as periodic_steady_state
from ._response import Harmonics as Harmonics
from ._roads import ISO8608 as ISO8608
from ._roads import Bump as Bump
from ._roads import Chirp as Chirp
from ._roads import Harmonic as Harmonic
from ._roads import Road as Road
from ._roads import Sampled as Sampled
from ._roads import iso8608_gd0 as iso8608_gd0
from ._roads import parse_road as parse_road
from ._simulate import SIMULATE_COLUMNS as SIMULATE_COLUMNS
from ._simulate import Simulation as Simulation
from ._simulate import equilibrium_state as equilibrium_state
from ._simulate import simulate as simulate
from ._spectral import ResponseStatistics as ResponseStatistics
from ._spectral import RoadSpectrum as RoadSpectrum
from ._spectral import response_statistics as response_statistics
from ._stepped_sine import fit_stepped_sine as fit_stepped_sine
from ._stepped_sine import read_stepped_sine as read_stepped_sine
from ._sweep import exact_sweep as exact_sweep
from ._tuning import TuningResult as TuningResult
from ._tuning import pareto_front as pareto_front
from ._tuning import sensitivities as sensitivities
from ._tuning import tune as tune
from ._weighting import wk_response as wk_response

__version__ = "0.1.0"
