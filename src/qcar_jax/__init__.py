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

from ._lazy import lazy_exports

_EXPORTS = {
    "._distributed": ("initialize_distributed",),
    "._errors": ("QcarInputError",),
    "._io": ("read_table",),
    "._version": ("__version__",),
    ".identify._fit": ("fit",),
    ".identify._fleet": ("fit_fleet", "fit_fleet_distributed"),
    ".identify._logs": (
        "Log",
        "estimate_noise",
        "make_log",
        "read_log",
        "synthetic_log",
        "write_log",
    ),
    ".identify._problem": ("FIT_NAMES",),
    ".identify._result": ("FitResult", "fitted_channels"),
    ".identify._stepped_sine": ("fit_stepped_sine", "read_stepped_sine"),
    ".model._presets": ("PARAM_NAMES", "PRESETS"),
    ".model._car": ("QuarterCar", "validate"),
    ".model._equations": (
        "CONTACTS",
        "accelerations",
        "in_contact",
        "mechanical_energy",
        "tire_force",
        "vector_field",
    ),
    ".model._linear": ("linear_response",),
    ".model._normal_form": ("EIGENVECTOR_SCALING", "NormalForm", "normal_form"),
    ".model._roads": (
        "AbstractRoad",
        "Bump",
        "Chirp",
        "Harmonic",
        "ISO8608",
        "Road",
        "RoadSpectrum",
        "Sampled",
        "SineTable",
        "iso8608_gd0",
        "parse_road",
    ),
    ".report": (
        "fit_document",
        "fleet_document",
        "normal_form_dict",
        "plot_fit",
        "plot_simulation",
        "plot_sweep",
        "plot_tuning",
        "simulation_table",
        "simulation_warnings",
        "sweep_columns",
        "sweep_header",
        "sweep_results",
        "sweep_summary",
        "sweep_table",
        "sweep_warnings",
        "tune_document",
    ),
    ".ride._liftoff": ("FlightStatistics", "airborne_fraction", "flight_statistics"),
    ".ride._metrics": (
        "METRIC_NAMES",
        "Metrics",
        "liftoff_probability",
        "road_metrics",
        "simulated_metrics",
        "white_noise_metrics",
    ),
    ".ride._spectral": ("ResponseStatistics", "response_statistics"),
    ".ride._tuning": ("TuningResult", "pareto_front", "sensitivities", "tune"),
    ".ride._weighting": ("wk_response",),
    ".steady._asymptotic": (
        "AsymptoticSteadyState",
        "ClosedForm",
        "asymptotic_steady_state",
        "asymptotic_sweep",
        "liftoff_amplitude",
    ),
    ".steady._continuation": ("Branch", "continuation", "sweep_up_down"),
    ".steady._harmonics": ("ChannelHarmonics", "Harmonics"),
    ".steady._method": ("AbstractSteadyStateMethod",),
    ".steady._multiple_scales": (
        "FoldPoints",
        "ResonanceParameters",
        "backbone",
        "backbone_frequency",
        "fold_points",
        "frequency_response",
        "resonance_parameters",
        "response_curve",
    ),
    ".steady._orbit": ("AbstractPeriodicMethod",),
    ".steady._periodic": (
        "HarmonicBalance",
        "PeriodicSteadyState",
        "Shooting",
        "periodic_steady_state",
    ),
    ".steady._result": ("SteadyState", "SteadyStateResults"),
    ".steady._steady_state": ("steady_state",),
    ".steady._sweep": ("exact_sweep",),
    ".steady._distributed": ("distributed_asymptotic_sweep", "distributed_exact_sweep"),
    ".transient._simulate": (
        "CONTACT_COLUMN",
        "SIMULATE_COLUMNS",
        "Simulation",
        "equilibrium_state",
        "simulate",
    ),
}
__getattr__, __dir__, __all__ = lazy_exports(__name__, _EXPORTS)
