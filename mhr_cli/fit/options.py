"""Settings of the fitters and what they return."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class FitOptions:
    """Objective and solver settings (lengths in cm)."""

    robust: str = "gm"            # gm (Geman-McClure) | huber | none
    sigma: float = 1.0            # floor of the robust scale, cm
    sigma_factor: float = 3.0     # robust scale = max(sigma, factor · median residual) per stage
    limit_weight: float = 10.0    # per vertex, cm² per (unit of parameter)²
    identity_prior: float = 1e-4  # per vertex, cm² per unit²
    expression_prior: float = 1e-4
    max_iterations: tuple[int, int, int] = (6, 2, 25)   # rigid, each body level, all
    warm_iterations: int = 12
    warm_tolerance: float = 5e-4  # a warm start is close: stop once an iteration gains < 0.05 %
    tolerance: float = 1e-4       # relative decrease of the objective that counts as converged
    restage_error: float = 10.0   # cm: a warm start worse than this (median) is re-fitted in stages
    #                              (and also cold, from the rest pose: the better of the two is kept)
    jump_ratio: float = 2.0       # a warm-started fit whose mean error exceeds ratio × the previous frame's
    jump_margin: float = 0.5      # + margin (cm) is also re-fitted cold, the better fit kept
    max_fit_vertices: int | None = 2000  # denser meshes are fitted on a fixed sample of this many vertices
    hands_in_levels: bool = True  # fingers join the coarse-to-fine levels (else only the last stage)
    lm_decrease: float = 0.1     # smallest factor λ shrinks by after a good step (Nielsen: 1/3; Marquardt: 1/10)
    lm_floor: float = 1e-6       # damping on every variable at a stage's first step, relative to the largest
    #                              curvature (it shrinks with λ): tames near-singular directions (e.g. finger
    #                              scale vs finger pose) that would otherwise make the first Gauss-Newton
    #                              steps of a stage overshoot
    correctives: bool = True      # include the model's pose correctives (when it has them)
    corrective_rounds: int = 2
    corrective_iterations: int = 6   # LM iterations per corrective round
    warm_corrective_rounds: int = 0  # extra rounds after a warm start (it starts with the predicted pose's correctives)


@dataclass
class FitResult:
    """Parameters of F frames and their per-frame mean vertex error (mm)."""

    identity: np.ndarray          # (F, 45)
    pose: np.ndarray              # (F, P)
    expression: np.ndarray        # (F, 72)
    vertex_error_mm: np.ndarray   # (F,) mean per-vertex distance to the target
    vertex_error_max_mm: np.ndarray  # (F,)
    iterations: np.ndarray        # (F,)
    notes: list[str] = field(default_factory=list)
    correctives: bool = False     # whether the fit included the model's pose correctives
