"""qcar_jax.report: results as the docs/formats.md documents (JSON objects, CSV tables, text
lines) and figures. The top layer of the library: it reads model, steady, transient,
identify and ride results; the ``qcar`` CLI only parses arguments, calls the library and
this layer, and writes files."""

from ._fit import fit_document as fit_document
from ._fit import fleet_document as fleet_document
from ._normal_form import normal_form_dict as normal_form_dict
from ._plots import plot_fit as plot_fit
from ._plots import plot_simulation as plot_simulation
from ._plots import plot_sweep as plot_sweep
from ._plots import plot_tuning as plot_tuning
from ._simulate import simulation_table as simulation_table
from ._simulate import simulation_warnings as simulation_warnings
from ._sweep import sweep_columns as sweep_columns
from ._sweep import sweep_header as sweep_header
from ._sweep import sweep_results as sweep_results
from ._sweep import sweep_summary as sweep_summary
from ._sweep import sweep_table as sweep_table
from ._sweep import sweep_warnings as sweep_warnings
from ._tune import bounds_dict as bounds_dict
from ._tune import constraints_dict as constraints_dict
from ._tune import index_tree as index_tree
from ._tune import metrics_dict as metrics_dict
from ._tune import pareto_points as pareto_points
from ._tune import road_dict as road_dict
from ._tune import tune_document as tune_document
from ._tune import tune_warnings as tune_warnings
