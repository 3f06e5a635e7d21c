"""Fitting MHR parameters to target meshes: Levenberg-Marquardt with analytic Jacobians, in stages.

    from mhr_cli.fit import fit_vertices
    result = fit_vertices(model, targets)       # targets (F, V, 3) cm in MHR topology at the model's LOD
"""
from mhr_cli.fit.fitter import Fitter, fit_vertices
from mhr_cli.fit.options import FitOptions, FitResult
from mhr_cli.fit.targets import load_targets, load_weights

__all__ = ["Fitter", "fit_vertices", "FitOptions", "FitResult", "load_targets", "load_weights"]
