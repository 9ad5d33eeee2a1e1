"""qcar_jax: differentiable solver and parameter fitter for a nonlinear quarter car.

This module is the public face: every name below is re-exported from a private
module of one layer, and data flows one way (docs/architecture.md):

- infrastructure: errors and checks, array conversion, file I/O, progress;
- ``model``: `QuarterCar` and presets, the equations of motion, the linear
  model, the normal form, roads (one spline, one owner of the ISO 8608 spectrum);
- ``transient`` (`simulate`) and ``steady`` (periodic steady states, sweeps,
  continuation, the multiple-scales backbone);
- ``identify`` (logs, fits, uncertainty, fleets, stepped sine) and ``ride``
  (road spectra, ISO 2631 weighting, metrics, tuning);
- ``report`` (JSON documents, plots) and ``cli`` (the ``qcar`` command).

Physics runs in float64: enable it at program start with
``jax.config.update("jax_enable_x64", True)`` (the ``qcar`` CLI and the tests do;
the library never changes global JAX settings). Conventions: docs/model.md.
"""

from ._errors import QcarInputError as QcarInputError
from ._io import read_table as read_table
from ._version import __version__ as __version__
from .identify._fit import fit as fit
from .identify._fleet import fit_fleet as fit_fleet
from .identify._logs import Log as Log
from .identify._logs import estimate_noise as estimate_noise
from .identify._logs import make_log as make_log
from .identify._logs import read_log as read_log
from .identify._logs import synthetic_log as synthetic_log
from .identify._logs import write_log as write_log
from .identify._problem import FIT_NAMES as FIT_NAMES
from .identify._result import FitResult as FitResult
from .identify._result import fitted_channels as fitted_channels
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
from .model._roads import AbstractRoad as AbstractRoad
from .model._roads import Bump as Bump
from .model._roads import Chirp as Chirp
from .model._roads import Harmonic as Harmonic
from .model._roads import Road as Road
from .model._roads import RoadSpectrum as RoadSpectrum
from .model._roads import Sampled as Sampled
from .model._roads import iso8608_gd0 as iso8608_gd0
from .model._roads import parse_road as parse_road
from .report import fit_document as fit_document
from .report import fleet_document as fleet_document
from .report import normal_form_dict as normal_form_dict
from .report import plot_fit as plot_fit
from .report import plot_simulation as plot_simulation
from .report import plot_sweep as plot_sweep
from .report import plot_tuning as plot_tuning
from .report import simulation_table as simulation_table
from .report import simulation_warnings as simulation_warnings
from .report import sweep_columns as sweep_columns
from .report import sweep_header as sweep_header
from .report import sweep_results as sweep_results
from .report import sweep_summary as sweep_summary
from .report import sweep_table as sweep_table
from .report import sweep_warnings as sweep_warnings
from .report import tune_document as tune_document
from .ride._metrics import METRIC_NAMES as METRIC_NAMES
from .ride._metrics import Metrics as Metrics
from .ride._metrics import road_metrics as road_metrics
from .ride._metrics import simulated_metrics as simulated_metrics
from .ride._metrics import white_noise_metrics as white_noise_metrics
from .ride._spectral import ResponseStatistics as ResponseStatistics
from .ride._spectral import response_statistics as response_statistics
from .ride._tuning import TuningResult as TuningResult
from .ride._tuning import pareto_front as pareto_front
from .ride._tuning import sensitivities as sensitivities
from .ride._tuning import tune as tune
from .ride._weighting import wk_response as wk_response
from .steady._asymptotic import AsymptoticSteadyState as AsymptoticSteadyState
from .steady._asymptotic import ClosedForm as ClosedForm
from .steady._asymptotic import asymptotic_steady_state as asymptotic_steady_state
from .steady._asymptotic import asymptotic_sweep as asymptotic_sweep
from .steady._continuation import Branch as Branch
from .steady._continuation import continuation as continuation
from .steady._continuation import sweep_up_down as sweep_up_down
from .steady._harmonics import ChannelHarmonics as ChannelHarmonics
from .steady._harmonics import Harmonics as Harmonics
from .steady._method import AbstractSteadyStateMethod as AbstractSteadyStateMethod
from .steady._multiple_scales import FoldPoints as FoldPoints
from .steady._multiple_scales import ResonanceParameters as ResonanceParameters
from .steady._multiple_scales import backbone as backbone
from .steady._multiple_scales import backbone_frequency as backbone_frequency
from .steady._multiple_scales import fold_points as fold_points
from .steady._multiple_scales import frequency_response as frequency_response
from .steady._multiple_scales import resonance_parameters as resonance_parameters
from .steady._multiple_scales import response_curve as response_curve
from .steady._orbit import AbstractPeriodicMethod as AbstractPeriodicMethod
from .steady._periodic import HarmonicBalance as HarmonicBalance
from .steady._periodic import PeriodicSteadyState as PeriodicSteadyState
from .steady._periodic import Shooting as Shooting
from .steady._periodic import periodic_steady_state as periodic_steady_state
from .steady._result import SteadyState as SteadyState
from .steady._result import SteadyStateResults as SteadyStateResults
from .steady._steady_state import steady_state as steady_state
from .steady._sweep import exact_sweep as exact_sweep
from .transient._simulate import SIMULATE_COLUMNS as SIMULATE_COLUMNS
from .transient._simulate import Simulation as Simulation
from .transient._simulate import equilibrium_state as equilibrium_state
from .transient._simulate import simulate as simulate
