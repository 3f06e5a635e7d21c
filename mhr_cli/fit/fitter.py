"""Fitting MHR parameters to target meshes: Levenberg-Marquardt with analytic Jacobians, in stages.

The unknowns of a frame are the 204 model parameters θ (pose and skeleton
scale), 45 identity and 72 expression coefficients. The forward pass and its
Jacobians are in :mod:`mhr_cli.fit.forward`, the objective (robust vertex term by
IRLS, soft joint limits, priors) and the solvers in :mod:`mhr_cli.fit.solve`;
this module stages them: Kabsch + rigid, the body coarse to fine down the
tree, then everything; warm starts and shared identities for sequences. A
warm-started frame starts from the previous frame's fit or its constant-velocity
extrapolation, whichever is closer to the target, and runs only the last stage; a frame
whose warm start jumped (far from the target, or a fit far worse than the previous frame's) is
also fitted cold and the better fit kept (:meth:`Fitter.fit_warm`).
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from mhr_cli.correctives import pose_features
from mhr_cli.errors import FitError
from mhr_cli.fit.forward import FitForward
from mhr_cli.fit.options import FitOptions, FitResult
from mhr_cli.fit.solve import Problem, joint_levenberg_marquardt, levenberg_marquardt
from mhr_cli.model import Model
from mhr_cli.rotations import matrix_to_euler_xyz
from mhr_cli.threads import single_blas_thread


# -- staged fitting -------------------------------------------------------------------

def _kabsch(src: np.ndarray, dst: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Rotation R minimising Σ w ‖R (src − c_s) − (dst − c_d)‖²."""
    w = w / w.sum()
    cs, cd = w @ src, w @ dst
    Hm = ((src - cs) * w[:, None]).T @ (dst - cd)
    U, _, Vt = np.linalg.svd(Hm)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    return Vt.T @ D @ U.T


class Fitter:
    """Fits MHR parameters to target vertices of one LOD (see the module docstring)."""

    def __init__(self, model: Model, options: FitOptions | None = None,
                 vertex_weights: np.ndarray | None = None):
        self.opts = options or FitOptions()
        self.full = rig = FitForward(model)
        if vertex_weights is not None:
            vertex_weights = np.asarray(vertex_weights, np.float64).reshape(-1)
            if vertex_weights.shape != (rig.V,) or np.any(vertex_weights < 0) or not np.all(np.isfinite(vertex_weights)):
                raise FitError(f"vertex weights must be {rig.V} non-negative finite numbers, got shape "
                               f"{vertex_weights.shape}")
            if vertex_weights.sum() <= 0:
                raise FitError("vertex weights are all zero")
        # A dense LOD is fitted on a fixed random sample of its vertices (same density as the mesh, so
        # hands and face keep their share); errors are still measured on every vertex.
        limit = self.opts.max_fit_vertices
        if limit and rig.V > limit:
            pool = np.arange(rig.V) if vertex_weights is None else np.flatnonzero(vertex_weights > 0)
            sel = np.sort(np.random.default_rng(0).choice(pool, min(limit, len(pool)), replace=False))
            rig = self.rig = FitForward(model, sel)
        else:
            sel = np.arange(rig.V)
            self.rig = rig
        self.sel = sel
        self.vw_full = vertex_weights
        self.vw = None if vertex_weights is None else vertex_weights[sel]
        d = model.definition
        names = d.parameter_names
        self.rigid = rig.pose_indices("rigid")
        if len(self.rigid) == 0:  # a definition without parameter sets: the root joint's parameters
            self.rigid = np.array([i for i, n in enumerate(names) if n.startswith("root_")], np.int64)
        scale = np.flatnonzero(d.scale_mask())
        fingers = rig.pose_indices("fingers")
        body = np.setdiff1d(np.arange(rig.P), scale) if self.opts.hands_in_levels else np.setdiff1d(np.arange(rig.P), np.union1d(scale, fingers))
        self.all_free = np.concatenate([np.arange(rig.P), rig.identity_indices, rig.expression_indices])
        self.scale_idx = scale
        self.root_joint = self._root_joint()
        self.torso = self._torso_vertices()
        self.body_levels = self._body_levels(body)
        self._rigs: dict[bytes, FitForward] = {}
        self.use_correctives = bool(self.opts.correctives and model.correctives is not None)
        self._second_sel = None

    def _body_levels(self, body: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        """Coarse-to-fine body stages down the kinematic tree: (free parameters, vertex mask) per level.

        A parameter's level is the depth of the shallowest joint it drives; a vertex's level that of
        its main joint. Level L frees the body parameters up to L and fits only the vertices up to L,
        so a limb segment is oriented by its own vertices before its children move (this avoids
        e.g. a backwards elbow compensated by a twisted upper arm).
        """
        rig = self.rig
        par = rig.parents
        depth = np.zeros(rig.J, np.int64)
        for j in range(rig.J):
            depth[j] = 0 if par[j] < 0 else depth[par[j]] + 1
        Tj = np.abs(rig.transform.reshape(rig.J, 7, rig.P)).sum(1) > 0   # (J, P) joint driven by parameter
        plevel = np.array([depth[Tj[:, p]].min() if Tj[:, p].any() else 0 for p in range(rig.P)])
        jlevel = np.zeros(rig.J, np.int64)
        for j in range(rig.J):
            drivers = np.flatnonzero(Tj[j][body])
            jlevel[j] = plevel[body[drivers]].min() if len(drivers) else (jlevel[par[j]] if par[j] >= 0 else 0)
        main = rig.skin_idx[np.arange(rig.V), np.argmax(rig.skin_w, axis=1)]
        vlevel = jlevel[main]
        levels = []
        rigid_level = plevel[self.rigid].max() if len(self.rigid) else 0
        for L in np.unique(plevel[body]):
            if L <= rigid_level:
                continue
            free = np.union1d(body[plevel[body] <= L], self.rigid)
            mask = vlevel <= L
            if levels and len(levels[-1][0]) == len(free):
                continue
            levels.append((free, mask))
        if not levels or len(levels[-1][0]) < len(np.union1d(body, self.rigid)):
            levels.append((np.union1d(body, self.rigid), np.ones(rig.V, bool)))
        else:
            levels[-1] = (levels[-1][0], np.ones(rig.V, bool))
        # the whole body level also fits the identity (shape couples with pose; solving it here
        # saves the expensive last stage many iterations)
        levels[-1] = (np.concatenate([levels[-1][0], rig.identity_indices]), levels[-1][1])
        return levels

    def _torso_vertices(self) -> np.ndarray:
        """Vertices skinned mainly to the trunk: the root and the chain of its largest subtrees (the spine).

        The rigid initialisation aligns these only, since limbs may be posed far from the rest pose.
        """
        rig = self.rig
        j = self.root_joint
        if j < 0:
            return np.arange(rig.V)
        par = rig.parents
        size = np.ones(rig.J, np.int64)
        for k in range(rig.J - 1, 0, -1):
            if par[k] >= 0:
                size[par[k]] += size[k]
        chain = [j]
        while True:
            kids = np.flatnonzero(par == chain[-1])
            if len(kids) == 0:
                break
            best = kids[np.argmax(size[kids])]
            if size[best] * 2 < size[chain[-1]] - 1 and len(chain) > 1:
                break
            chain.append(int(best))
        main = rig.skin_idx[np.arange(rig.V), np.argmax(rig.skin_w, axis=1)]
        torso = np.flatnonzero(np.isin(main, chain))
        return torso if len(torso) >= 10 else np.arange(rig.V)

    def _root_joint(self) -> int:
        """The joint the rigid rotation parameters drive (for the Kabsch initialisation)."""
        Tj = self.rig.transform.reshape(self.rig.J, 7, self.rig.P)
        rot = self.rigid[np.abs(Tj[:, 3:6][:, :, self.rigid]).sum((0, 1)) > 0]
        if len(rot) != 3:
            return -1
        joints = np.flatnonzero(np.abs(Tj[:, 3:6][:, :, rot]).sum((1, 2)) > 0)
        return int(joints[0]) if len(joints) == 1 else -1

    def _restricted(self, prob: Problem, mask: np.ndarray) -> Problem:
        """``prob`` on the masked vertices only, least squares; small subsets get their own (cached) rig."""
        idx = np.flatnonzero(mask & (prob.vw > 0))
        if len(idx) > 0.8 * self.rig.V or len(idx) < 10:
            sub = Problem(self.rig, prob.target, prob.vw * mask if len(idx) >= 10 else prob.vw, self.opts)
        else:
            key = idx.tobytes()
            if key not in self._rigs:
                self._rigs[key] = self.rig.restrict(idx)
            sub = Problem(self._rigs[key], prob.target[idx], prob.vw[idx], self.opts)
        sub.kind = "none"
        return sub

    def problem(self, target: np.ndarray) -> Problem:
        """The objective for a full-mesh target (restricted to the fitted vertex sample)."""
        return Problem(self.rig, np.asarray(target)[self.sel], self.vw, self.opts)

    def _set_sigma(self, prob: Problem, c: dict, robust: bool = True) -> None:
        """Robust scale for the next stage; early stages (far from the target) use plain least squares."""
        e = prob.errors(c)
        prob.kind = self.opts.robust if robust else "none"
        prob.sigma = max(self.opts.sigma, self.opts.sigma_factor * float(np.median(e)))

    def initial_rotation(self, x: np.ndarray, target: np.ndarray) -> np.ndarray:
        """Set the root rotation so the current surface faces like the target (weighted Kabsch)."""
        j = self.root_joint
        if j < 0:
            return x
        rig = self.rig
        c = rig.forward(x)
        w = np.ones(rig.V) if self.vw is None else self.vw.copy()
        t = self.torso
        R = _kabsch(c["verts"][t], target[t], w[t] + 1e-12)
        Tj = rig.transform.reshape(rig.J, 7, rig.P)
        rot_params = self.rigid[np.abs(Tj[j, 3:6][:, self.rigid]).sum(0) > 0]
        # world rotation of the root = R_parent · Rpre · E(angles); we want R · (current world rotation)
        par = rig.parents[j]
        Rp = np.eye(3) if par < 0 else c["R"][par]
        pre = self.model_pre(j)
        current = c["R"][j]
        E = pre.T @ Rp.T @ (R @ current)
        angles = matrix_to_euler_xyz(E)
        x = x.copy()
        # channel rx, ry, rz of the root = coef · param (+ offset)
        for ch in range(3):
            p = rot_params[np.abs(Tj[j, 3 + ch, rot_params]) > 0]
            if len(p) == 1:
                x[p[0]] = (angles[ch] - rig.offsets[7 * j + 3 + ch]) / Tj[j, 3 + ch, p[0]]
        return x

    def model_pre(self, j: int) -> np.ndarray:
        return self.rig.model.skeleton.pre_rotations[j]

    def fit_frame(self, target: np.ndarray, init: np.ndarray | None = None,
                  fixed: np.ndarray | None = None) -> tuple[np.ndarray, dict, int]:
        """Fit one frame. ``init`` warm-starts (skipping the rigid/body stages when it is close): one
        parameter vector, or several candidates ``(K, N)`` of which the one closest to the target is
        used; ``fixed`` lists variables held at their ``init`` values (e.g. a shared identity)."""
        return self._fit_frame(target, init, fixed)[:3]

    def _fit_frame(self, target: np.ndarray, init: np.ndarray | None, fixed: np.ndarray | None,
                   cold: bool = False) -> tuple[np.ndarray, dict, int, bool]:
        """:meth:`fit_frame`, and whether a warm start was far from the target (re-fitted in stages).
        ``cold``: ignore ``init`` except for the ``fixed`` variables (a restart from the rest pose)."""
        rig, opts = self.rig, self.opts
        prob = self.problem(target)
        keep = (lambda f: f) if fixed is None else (lambda f: np.setdiff1d(f, fixed))
        if init is not None and not cold:
            x, c, median = self._closest(prob, np.atleast_2d(init))
            if median <= opts.restage_error:
                self._set_sigma(prob, c)
                prob.rest_offset = self.corrective_offsets(x)
                if prob.rest_offset is not None:
                    c = prob.forward(x)
                x, c, it = levenberg_marquardt(prob, x, keep(self.all_free), opts.warm_iterations, c,
                                               tolerance=opts.warm_tolerance)
                return (*self._with_correctives(prob, x, c, it, keep, rounds=opts.warm_corrective_rounds), False)
            far = True
        else:
            x = np.zeros(rig.N)
            if init is not None and fixed is not None:
                x[fixed] = np.atleast_2d(init)[0][fixed]
            far = False
        return (*self._staged(prob, x, keep), far)

    def _staged(self, prob: Problem, x: np.ndarray, keep) -> tuple[np.ndarray, dict, int]:  # noqa: ANN001
        """Rigid on the trunk, the body coarse to fine, then everything (see the module docstring)."""
        rig, opts = self.rig, self.opts
        total = 0
        x = self.initial_rotation(x, prob.target)
        n_rigid, n_body, n_all = opts.max_iterations
        # 1. rigid, on the trunk
        trunk = np.zeros(rig.V, bool)
        trunk[self.torso] = True
        x, c, it = levenberg_marquardt(self._restricted(prob, trunk), x, keep(self.rigid), n_rigid)
        total += it
        # 2. body, coarse to fine down the tree (least squares: far from the target robust
        #    weights would discard the very vertices that must move)
        for free, mask in self.body_levels:
            x, c, it = levenberg_marquardt(self._restricted(prob, mask), x, keep(free), n_body)
            total += it
        c = rig.forward(x)
        # 3. everything: hands, skeleton scale, identity, expression; robust
        self._set_sigma(prob, c)
        x, c, it = levenberg_marquardt(prob, x, keep(self.all_free), n_all, c)
        return self._with_correctives(prob, x, c, total + it, keep)

    def _frame_error(self, x: np.ndarray, target: np.ndarray) -> float:
        """The reported error of one frame (cm): mean over every vertex (weighted when weights are given)."""
        e = np.linalg.norm(self.vertices(x) - target, axis=1)
        return float(e.mean() if self.vw_full is None else e @ (self.vw_full / self.vw_full.sum()))

    def fit_warm(self, target: np.ndarray, init: np.ndarray, fixed: np.ndarray | None,
                 previous_error: float | None) -> tuple[np.ndarray, int, bool, float]:
        """A sequence frame, warm-started from ``init``, never worse than fitting it alone.

        A jump (the warm start far from the target, or a fit whose error is far above the previous
        frame's, ``previous_error``: mean over the fitted vertices, cm) also fits the frame cold, from
        the rest pose, and keeps whichever of the two matches the target better. Returns the
        parameters, the iterations, whether the cold fit was kept and its mean error over the
        fitted vertices (the next frame's ``previous_error``).
        """
        x, c, it, far = self._fit_frame(target, init, fixed)
        err = float(self.problem(target).errors(c).mean())
        opts = self.opts
        if not far and (previous_error is None or err <= opts.jump_ratio * previous_error + opts.jump_margin):
            return x, it, False, err
        xc, cc, itc, _ = self._fit_frame(target, init, fixed, cold=True)
        if self._frame_error(xc, target) < self._frame_error(x, target):
            return xc, it + itc, True, float(self.problem(target).errors(cc).mean())
        return x, it + itc, False, err

    def _closest(self, prob: Problem, candidates: np.ndarray) -> tuple[np.ndarray, dict, float]:
        """The candidate start with the smallest median vertex error (the first on ties), its evaluation
        (without correctives) and that median."""
        best = None
        for x in candidates:
            x = np.array(x, np.float64)
            c = self.rig.forward(x)
            median = float(np.median(prob.errors(c)))
            if best is None or median < best[2]:
                best = (x, c, median)
        return best

    def corrective_offsets(self, x: np.ndarray, full: bool = False) -> np.ndarray | None:
        """Pose-corrective rest offsets at ``x`` on the fitted vertices (all of them if ``full``)."""
        if not self.use_correctives:
            return None
        model = self.full.model
        h = model.correctives.hidden(pose_features(model.joint_parameters(x[None, :self.full.P])))
        if full:
            second = model.correctives.second
        else:
            if self._second_sel is None:  # only the sampled vertices' columns
                cols = (3 * self.sel[:, None] + np.arange(3)).ravel()
                self._second_sel = model.correctives.second[:, cols]
            second = self._second_sel
        return np.asarray(second.T @ h[0]).reshape(-1, 3).astype(np.float64)

    def _with_correctives(self, prob: Problem, x: np.ndarray, c: dict, its: int, keep,  # noqa: ANN001
                          rounds: int | None = None) -> tuple:
        """Include the pose correctives: refit with them held at the current pose, a few times.

        Their Jacobian is left out (they are small and change slowly with the pose), so this
        is a fixed-point iteration on top of Gauss-Newton.
        """
        rounds = self.opts.corrective_rounds if rounds is None else rounds
        for _ in range(rounds if self.use_correctives else 0):
            prob.rest_offset = self.corrective_offsets(x)
            x, c, it = levenberg_marquardt(prob, x, keep(self.all_free), self.opts.corrective_iterations)
            its += it
        return x, c, its

    def vertices(self, x: np.ndarray) -> np.ndarray:
        """All vertices of the model at ``x`` (with correctives when they are used), float64 cm."""
        return self.full.forward(x, self.corrective_offsets(x, full=True))["verts"]

    def fit_shared(self, targets: np.ndarray, xs: np.ndarray, shared: np.ndarray, iterations: int = 5) -> np.ndarray:
        """Joint LM over several frames whose ``shared`` variables are common (Schur complement)."""
        probs = [self.problem(t) for t in targets]
        for p, x in zip(probs, xs):
            p.rest_offset = self.corrective_offsets(x)
            self._set_sigma(p, p.forward(x))
        return joint_levenberg_marquardt(probs, xs, np.setdiff1d(self.all_free, shared), shared, iterations)

    def fit_sequence(self, targets: np.ndarray, single_identity: bool = False,
                     progress: Callable[[int], None] | None = None, keyframes: int = 4) -> FitResult:
        """Fit F frames, each warm-started from the previous one."""
        with single_blas_thread():
            return self._fit_sequence(targets, single_identity, progress, keyframes)

    def _fit_sequence(self, targets: np.ndarray, single_identity: bool,
                      progress: Callable[[int], None] | None, keyframes: int) -> FitResult:
        targets = np.asarray(targets, np.float64)
        rig = self.rig
        F = targets.shape[0]
        xs = np.zeros((F, rig.N))
        its = np.zeros(F, np.int64)
        fixed = None
        init = None
        notes = []
        if single_identity:
            # identity and skeleton scale are shared: estimate them jointly on a few keyframes
            shared = np.concatenate([self.scale_idx, rig.identity_indices])
            keys = np.unique(np.linspace(0, F - 1, min(keyframes, F)).round().astype(int))
            kx = np.stack([self.fit_frame(targets[k])[0] for k in keys])
            kx = self.fit_shared(targets[keys], kx, shared)
            init = kx[0].copy()
            fixed = shared
            notes.append(f"identity and skeleton scale shared, estimated on frames {keys.tolist()}")
        previous = None
        restarted = []
        for f in range(F):
            if f >= 2 and init is not None:
                # also try a constant-velocity prediction from the two previous frames
                pred = xs[f - 1] + (xs[f - 1] - xs[f - 2])
                if fixed is not None:
                    pred[fixed] = xs[f - 1][fixed]
                init = np.stack([init, pred])
            if init is None:
                x, c, it = self.fit_frame(targets[f])
                previous = float(self.problem(targets[f]).errors(c).mean())
            else:
                x, it, cold, previous = self.fit_warm(targets[f], init, fixed, previous)
                if cold:
                    restarted.append(f)
            xs[f], its[f] = x, it
            init = x
            if progress is not None:
                progress(f)
        if restarted:
            notes.append(f"frames {restarted} restarted cold (the warm start from the previous frame was worse)")
        if single_identity and F > 1:
            xs = self.fit_shared(targets, xs, fixed, iterations=2)
        err = np.stack([np.linalg.norm(self.vertices(x) - t, axis=1) for x, t in zip(xs, targets)])
        if self.vw_full is not None:  # with weights/masks the error is over what was fitted
            w = self.vw_full / self.vw_full.sum()
            mean, worst = err @ w, np.where(self.vw_full > 0, err, 0).max(1)
        else:
            mean, worst = err.mean(1), err.max(1)
        P, NI = rig.P, rig.NI
        return FitResult(xs[:, P:P + NI].copy(), xs[:, :P].copy(), xs[:, P + NI:].copy(),
                         mean * 10.0, worst * 10.0, its, notes, self.use_correctives)


def fit_vertices(model: Model, targets: np.ndarray, single_identity: bool = False,
                 vertex_weights: np.ndarray | None = None, options: FitOptions | None = None,
                 progress: Callable[[int], None] | None = None) -> FitResult:
    """Fit MHR parameters to ``targets`` (F, V, 3) cm in the model frame at the model's LOD."""
    targets = np.asarray(targets, np.float64)
    if targets.ndim == 2:
        targets = targets[None]
    V = model.mesh.num_vertices
    if targets.ndim != 3 or targets.shape[1:] != (V, 3):
        raise FitError(f"target vertices have shape {targets.shape}, the LOD{model.lod} model needs (F, {V}, 3)")
    if targets.shape[0] == 0:
        raise FitError("no target frames")
    bad = ~np.isfinite(targets)
    if bad.any():
        f, v, _ = (int(i) for i in np.argwhere(bad)[0])
        raise FitError(f"target vertices[{f}, {v}] is not finite")
    return Fitter(model, options, vertex_weights).fit_sequence(targets, single_identity, progress)
