"""qcar_jax.report: results as the docs/formats.md documents (JSON objects, CSV tables, text
lines) and figures. The top layer of the library: it reads model, steady, transient,
identify and ride results; the ``qcar`` CLI only parses arguments, calls the library and
this layer, and writes files."""

from .._lazy import lazy_exports

_EXPORTS = {
    "._branch": ("branch_table", "branch_warnings", "plot_branch"),
    "._fit": ("fit_document", "fleet_document"),
    "._normal_form": ("normal_form_dict",),
    "._plots": ("plot_fit", "plot_simulation", "plot_sweep", "plot_tuning"),
    "._simulate": ("simulation_table", "simulation_warnings"),
    "._sweep": (
        "sweep_columns",
        "sweep_header",
        "sweep_results",
        "sweep_summary",
        "sweep_table",
        "sweep_warnings",
    ),
    "._tune": (
        "bounds_dict",
        "constraints_dict",
        "index_tree",
        "metrics_dict",
        "pareto_points",
        "road_dict",
        "tune_document",
        "tune_warnings",
    ),
}
__getattr__, __dir__, __all__ = lazy_exports(__name__, _EXPORTS)
