"""Differentiable, batched Gauss-Newton pose layer (the paper's pose estimation module).

Problem (the paper's eqs. 10 and 11)::

    dT* = argmin_dT  1/2 sum_i  sum_c  w_ic * (p_hat_ic - pi_c(K, T_init dT P_i))^2

with ``P_i`` a LiDAR point, ``p_hat_i = p~_i + F(p~_i)`` the flow-corrected pixel and
``w_ic`` a per-point (or per-point, per-component) weight. The result is
``T_pred = T_init @ dT*`` (docs/design.md §2: the perturbation is recovered on the LiDAR side).

Parametrisation and Jacobian: :mod:`~dxq_lightning.model.pose_jacobian` (the right twist
``delta = [rho, omega]``, ``T <- T @ exp(delta)``, the camera-frame Jacobian times ``Ad_T``). The
residual ``r = p_hat - pi`` has Jacobian ``-J``, and the damped normal equations ::

    (H + damping * diag(H) + damping_abs * I) delta = J^T W r,     H = J^T W J  (6 x 6)

With a pose prior (``prior_strength > 0``, off by default) the problem becomes a MAP
estimate with a zero-mean Gaussian prior on the correction ``xi = log(dT)``::

    1/2 sum_ic w_ic r_ic^2  +  1/2 xi^T Lambda xi,
    Lambda = prior_strength * (sum_i w_i) * diag(1/sigma_t^2 (x3), 1/sigma_r^2 (x3))

(``w_i`` the mean of a point's component weights, after the Huber kernel when there is one, at every
iteration; so the prior keeps its relative strength whatever the number of points, the scale of the
weights or the size of the residuals). Linearising
``log(dT exp(delta)) ~ xi + delta`` (the SE(3) Jacobian taken as the identity, exact to first
order in ``|xi|``), each step solves ``(H + Lambda) delta = J^T W r - Lambda xi``.

The normal equations are accumulated with one batched matrix product over both image axes (``a`` is kept as a
``(B, 6, 2N)`` tensor, the ``1/Z`` factors go into the per-point weights) and solved in
float64 with ``torch.linalg.solve``. Residuals are in pixels. The iteration count is fixed
and the loop is unrolled, so autograd differentiates through every step (no convergence
test inside the graph).
"""

from __future__ import annotations

from contextlib import nullcontext

import torch
from torch import nn

from dxq_lightning.geometry import inverse_transform, se3_exp, se3_log
from dxq_lightning.geometry._checks import check_shape
from dxq_lightning.geometry.projection import MIN_DEPTH
from dxq_lightning.model.gate import weights_from_uncertainty  # re-exported: the gate was defined here
from dxq_lightning.model.pose_diagnostics import solve_diagnostics
from dxq_lightning.model.pose_jacobian import normal_equations
from dxq_lightning.model.pose_problem import PoseProblem, adjoint, remaining_correction

__all__ = ["DEFAULT_PRIOR_SIGMAS", "GaussNewtonPose", "weights_from_uncertainty"]

DEFAULT_PRIOR_SIGMAS = (0.10 / 3**0.5, 0.0872665 / 3**0.5)
"""``(sigma_t m, sigma_r rad)`` of uniform +-10 cm / +-5 deg perturbations (``a / sqrt(3)``)."""


class GaussNewtonPose(nn.Module):
    """Weighted Gauss-Newton refinement of ``T_init`` from 2D-3D correspondences.

    No learnable parameters. Batched over frames and padded points, autocast disabled
    (half precision ruins a 6x6 solve, docs/design.md §4). Residuals, the 6x6 solve and the pose
    update always run in float64; so do the Jacobian and the ``J^T W J`` accumulation when the
    solve is differentiated (float32 at inference, see ``jacobian_dtype``). The Jacobian:
    :mod:`~dxq_lightning.model.pose_jacobian`.

    Args:
        iterations: number of Gauss-Newton steps. With autograd (training) they are all
            unrolled; without it (inference, ``torch.no_grad``) this is the most, and the loop
            stops once every frame's step is below ``tolerance``. From the paper's
            +-10 cm / +-5 deg, 3-4 steps already reach the least-squares optimum (to ~1e-6 deg,
            see the benchmark); the default 10 leaves margin for noisy flows.
        tolerance: inference only: stop once, for every frame, the correction still to come
            (metres and radians, largest component) is at most this: the last step itself, or,
            once steps contract by ``q < 1``, the linear-convergence bound ``step * q / (1 - q)``
            on the rest. Gauss-Newton converges about quadratically here, so the bound is
            pessimistic: from +-10 cm / +-5 deg the default 1e-4 (0.1 mm, 0.006 deg) stops after
            3 steps with a bound of 6.5e-5 m, and the estimate is within 2e-6 m / 2e-6 deg of
            the converged one (``benchmarks/bench_gauss_newton.py``); 0 always runs
            ``iterations`` steps.
        damping: Levenberg damping relative to the diagonal of ``J^T W J``.
        damping_abs: absolute damping (``* I``, in px^2 per unit weight), keeps empty or
            degenerate systems solvable.
        min_points: a frame needs at least this many usable points (mask True, some weight
            > 0, finite inputs and in front of the camera under ``T_init``); otherwise it
            returns ``T_init`` with ``ok=False`` (and zero gradients).
        min_depth: points with camera depth ``<= min_depth`` metres are ignored (re-checked
            at every iteration).
        huber_delta: if set, Huber kernel on the per-point residual norm in pixels
            (IRLS weights ``min(1, delta/|r_i|)``); ``None`` (default) is plain least squares.
        grad_iterations: if set, only the last ``grad_iterations`` steps are differentiated
            (the earlier ones run under ``no_grad``: theseus' "truncated" mode, less memory);
            ``None`` (default) unrolls all of them.
        jacobian_dtype: dtype of the per-point Jacobian and of the ``J^T W J``, ``J^T W r``
            products. ``None`` (default): ``torch.float32`` when no gradient is needed
            (inference) and ``torch.float64`` when the solve is differentiated, so that the
            training gradient is exact enough for ``gradcheck``. ``torch.float32`` is ~1.3-1.5x
            faster on a CPU (see ``benchmarks/bench_gauss_newton.py``) and should help far more
            on GPUs with slow float64. Since the residuals stay float64, a float32 Jacobian only
            changes the step, not the fixed point ``J^T W r = 0``: the converged poses agree to
            ~1e-9 deg (``tests/test_model_gauss_newton.py``).
        prior_strength: weight of the Gaussian prior on the correction ``log(T_init^-1 T)``
            (module docstring), in px^2 per unit point weight for a one-sigma correction;
            0 (default, the paper) disables it. The prior pulls poorly observed directions
            (typically the translation, when the flow is noisy) back to ``T_init`` instead of
            letting flow errors leak into them.
        prior_sigmas: ``(sigma_t, sigma_r)`` in metres and radians, the prior's standard
            deviations per axis. The default is the standard deviation of the paper's
            uniform +-10 cm / +-5 deg perturbations (``a / sqrt(3)``).
        cpu_chunk_points: on the CPU, the per-point work of each iteration runs in chunks of
            frames with about this many points in all (at least one frame) so that the
            per-point arrays stay in cache (~1.5x faster at 32 x 5000 points); frames are
            independent, so the result is the same. ``None`` never splits the batch; on other
            devices it is never split either.
    """

    def __init__(
        self,
        iterations: int = 10,
        damping: float = 1e-4,
        damping_abs: float = 1e-6,
        min_points: int = 6,
        min_depth: float = MIN_DEPTH,
        huber_delta: float | None = None,
        grad_iterations: int | None = None,
        jacobian_dtype: torch.dtype | None = None,
        cpu_chunk_points: int | None = 40_000,
        prior_strength: float = 0.0,
        prior_sigmas: tuple[float, float] = DEFAULT_PRIOR_SIGMAS,
        tolerance: float = 1e-4,
    ) -> None:
        super().__init__()
        if iterations < 1:
            raise ValueError(f"iterations must be >= 1, got {iterations}")
        if not tolerance >= 0:  # also rejects NaN
            raise ValueError(f"tolerance must be >= 0, got {tolerance}")
        self.tolerance = float(tolerance)
        if damping < 0 or damping_abs <= 0:
            raise ValueError(
                f"need damping >= 0 and damping_abs > 0, got damping={damping}, damping_abs={damping_abs}"
            )
        if min_points < 3:
            raise ValueError(f"min_points must be >= 3 (6 unknowns, 2 equations per point), got {min_points}")
        if huber_delta is not None and not huber_delta > 0:  # also rejects NaN
            raise ValueError(f"huber_delta must be > 0 or None, got {huber_delta}")
        if grad_iterations is not None and not 0 <= grad_iterations <= iterations:
            raise ValueError(f"grad_iterations must be in [0, iterations], got {grad_iterations}")
        if jacobian_dtype not in (None, torch.float32, torch.float64):
            raise ValueError(
                f"jacobian_dtype must be None, torch.float32 or torch.float64, got {jacobian_dtype}"
            )
        self.iterations = iterations
        self.damping = damping
        self.damping_abs = damping_abs
        self.min_points = min_points
        self.min_depth = min_depth
        self.huber_delta = huber_delta
        self.grad_iterations = grad_iterations
        self.jacobian_dtype = jacobian_dtype
        if cpu_chunk_points is not None and cpu_chunk_points < 1:
            raise ValueError(f"cpu_chunk_points must be >= 1 or None, got {cpu_chunk_points}")
        self.cpu_chunk_points = cpu_chunk_points
        if not prior_strength >= 0:  # also rejects NaN
            raise ValueError(f"prior_strength must be >= 0, got {prior_strength}")
        if len(prior_sigmas) != 2 or not all(s > 0 for s in prior_sigmas):
            raise ValueError(
                f"prior_sigmas must be two positive numbers (metres, radians), got {prior_sigmas}"
            )
        self.prior_strength = float(prior_strength)
        self.prior_sigmas = (float(prior_sigmas[0]), float(prior_sigmas[1]))

    def extra_repr(self) -> str:
        return (
            f"iterations={self.iterations}, damping={self.damping}, damping_abs={self.damping_abs}, "
            f"min_points={self.min_points}, huber_delta={self.huber_delta}, "
            f"grad_iterations={self.grad_iterations}, jacobian_dtype={self.jacobian_dtype}, "
            f"cpu_chunk_points={self.cpu_chunk_points}, prior_strength={self.prior_strength}, "
            f"prior_sigmas={self.prior_sigmas}, tolerance={self.tolerance}"
        )

    def forward(
        self,
        points: torch.Tensor,
        targets: torch.Tensor,
        weights: torch.Tensor,
        point_mask: torch.Tensor,
        K: torch.Tensor,
        T_init: torch.Tensor,
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Solve for ``T_pred = T_init @ dT*``.

        Args:
            points: LiDAR-frame points ``(B, N, 3)``.
            targets: corrected pixels ``p_hat = p~ + F`` ``(B, N, 2)``.
            weights: ``(B, N)`` per point or ``(B, N, 2)`` per component, ``>= 0``
                (e.g. from :func:`weights_from_uncertainty`); non-positive means unused.
            point_mask: ``(B, N)`` bool, False for padding (padded values may be garbage,
                NaN included: they never enter the computation).
            K: intrinsics ``(B, 3, 3)``, ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]``.
            T_init: initial extrinsics ``(B, 4, 4)`` (LiDAR to camera).

        Returns:
            - ``T_pred`` ``(B, 4, 4)`` in ``T_init``'s dtype; differentiable w.r.t. ``targets``,
              ``weights``, ``points``, ``K`` and ``T_init``.
            - diagnostics, detached ``(B,)`` tensors:

              - ``rms_px``: weighted RMS reprojection error at ``T_pred`` in pixels,
                ``sqrt(sum_ic w_ic r_ic^2 / (sum_ic w_ic / 2))`` (the weighted mean of
                ``|r_i|^2``; input weights, no Huber factor); 0 if no usable point.
              - ``effective_points``: ``(sum_i w_i)^2 / sum_i w_i^2`` with ``w_i`` the mean of
                the point's component weights (Kish's effective sample size: the count of
                usable points when all weights are equal); 0 if none.
              - ``condition``: ``lambda_max / lambda_min`` of the undamped ``J^T W J`` at the
                last linearisation point after Jacobi scaling ``D^-1/2 H D^-1/2``
                (``D = diag(H)``), which removes the metre/radian unit mismatch; 1 is
                perfect, large means some direction is poorly observed; ``inf`` for frames
                with ``ok=False`` or a singular system.
              - ``ok`` bool: False where the frame had fewer than ``min_points`` usable
                points and ``T_init`` was returned.
        """
        check_shape("points", points, "B", "N", 3)
        B, N = points.shape[:2]
        check_shape("targets", targets, B, N, 2)
        if weights.dim() == 2:
            check_shape("weights", weights, B, N)
        else:
            check_shape("weights", weights, B, N, 2)
        check_shape("point_mask", point_mask, B, N)
        check_shape("K", K, B, 3, 3)
        check_shape("T_init", T_init, B, 4, 4)
        out_dtype = T_init.dtype if T_init.is_floating_point() else torch.float32
        with torch.autocast(device_type=points.device.type, enabled=False):
            T_pred, diagnostics = self._solve(points, targets, weights, point_mask, K, T_init)
        return T_pred.to(out_dtype), diagnostics

    def _solve(self, points, targets, weights, point_mask, K, T_init):
        f64 = torch.float64
        B, N = points.shape[:2]
        K, T_init = K.to(f64), T_init.to(f64)
        if weights.dim() == 2:
            weights = weights.unsqueeze(-1).expand(-1, -1, 2)
        # Channel-first and contiguous: every per-point quantity below is a (B, N) row, and
        # the two image axes are stacked along N ([u_1..u_N, v_1..v_N]) so that one bmm
        # accumulates both.
        points = points.transpose(1, 2).to(f64, memory_format=torch.contiguous_format)
        targets = targets.transpose(1, 2).to(f64).reshape(B, 2 * N)
        weights = weights.transpose(1, 2).to(f64).reshape(B, 2 * N)

        # Sanitise first: padded entries may hold NaN/inf, and torch.where also keeps them
        # out of the backward pass (their gradient is exactly zero). A sum is non-finite iff
        # one of its terms is (or it overflows, which is garbage too); comparisons with NaN
        # are False, so the tests below are safe on the raw values.
        with torch.no_grad():
            total = points.sum(dim=1) + targets[:, :N] + targets[:, N:] + weights[:, :N] + weights[:, N:]
            has_weight = (weights[:, :N] > 0) | (weights[:, N:] > 0)
            z_init = torch.baddbmm(T_init[:, 2:3, 3:], T_init[:, 2:3, :3], points).squeeze(1)
            usable = point_mask.bool() & torch.isfinite(total) & has_weight & (z_init > self.min_depth)
            ok = usable.sum(dim=1) >= self.min_points
            keep = usable & ok.unsqueeze(-1)
            keep2 = keep.repeat(1, 2)
            # The usual case (no padding, all finite, no negative weight) needs no masking;
            # the three full-size selections below cost about a Gauss-Newton step.
            clean = bool(keep.all()) and bool((weights >= 0).all())
        if not clean:
            points = torch.where(keep.unsqueeze(1), points, torch.zeros_like(points))
            targets = torch.where(keep2, targets, torch.zeros_like(targets))
            weights = torch.where(keep2 & (weights > 0), weights, torch.zeros_like(weights))
        targets_c = targets - K[:, :2, 2].repeat_interleave(N, dim=1)  # relative to (cx, cy)
        # Without autograd nothing is unrolled, so the loop may stop once it has converged,
        # and the Jacobian may be float32 (it changes the step, not the fixed point).
        differentiable = torch.is_grad_enabled() and any(
            x.requires_grad for x in (points, targets, weights, K, T_init)
        )
        jacobian_dtype = self.jacobian_dtype
        if jacobian_dtype is None:
            jacobian_dtype = torch.float64 if differentiable else torch.float32
        problem = PoseProblem(points, targets_c, weights, K, jacobian_dtype)
        # On the CPU the per-point work runs in chunks of frames that stay in cache; the small
        # per-frame steps (solve, exp) always run on the whole batch.
        chunk = B
        if points.device.type == "cpu" and self.cpu_chunk_points is not None:
            chunk = max(1, self.cpu_chunk_points // max(N, 1))
        chunks = [(slice(i, i + chunk), problem.narrow(i, chunk)) for i in range(0, B, chunk)]

        eye = torch.eye(6, dtype=f64, device=points.device)
        precision = None
        if self.prior_strength > 0:
            sigma_t, sigma_r = self.prior_sigmas
            precision = torch.tensor([sigma_t**-2] * 3 + [sigma_r**-2] * 3, dtype=f64, device=points.device)
            T_init_inv = inverse_transform(T_init)
        T = T_init
        n_free = 0 if self.grad_iterations is None else self.iterations - self.grad_iterations
        H = None
        previous_step = None
        for it in range(self.iterations):
            context = torch.no_grad() if it < n_free else nullcontext()
            with context:
                if len(chunks) == 1:
                    H_a, g_a, used_weight = self._normal_equations(problem, T)
                else:
                    parts = [self._normal_equations(sub, T[rows]) for rows, sub in chunks]
                    H_a, g_a, used_weight = (torch.cat([p[k] for p in parts]) for k in range(3))
                M = problem.row_map @ adjoint(T)
                H = M.transpose(1, 2) @ H_a @ M
                g = M.transpose(1, 2) @ g_a
                diag = torch.diagonal(H, dim1=1, dim2=2)
                H_damped = H + torch.diag_embed(self.damping * diag) + self.damping_abs * eye
                if precision is not None:
                    # Lambda's diagonal (B, 6), relative to the weight the points pull with (after a
                    # Huber kernel: large residuals, a poor flow, do not hand the pose to the prior)
                    prior = self.prior_strength * used_weight * precision
                    xi = se3_log(T_init_inv @ T)
                    H_damped = H_damped + torch.diag_embed(prior)
                    g = g - (prior * xi).unsqueeze(-1)
                delta = torch.linalg.solve(H_damped, g).squeeze(-1)
                # A non-finite step (only possible from non-finite K or T_init) is skipped.
                finite = torch.isfinite(delta).all(dim=-1, keepdim=True)
                delta = torch.where(finite, delta, torch.zeros_like(delta))
                T = T @ se3_exp(delta)
            if it + 1 == n_free:
                T = T.detach()
            if not differentiable and self.tolerance > 0:
                step = delta.abs().amax(dim=-1)
                if bool((remaining_correction(step, previous_step) <= self.tolerance).all()):
                    break
                previous_step = step

        T_pred = torch.where(ok.view(-1, 1, 1), T, T_init)
        diagnostics = solve_diagnostics(problem, chunks, T_pred.detach(), H.detach(), ok, self.min_depth)
        return T_pred, diagnostics

    def _normal_equations(self, problem: PoseProblem, T: torch.Tensor):
        """:func:`~dxq_lightning.model.pose_jacobian.normal_equations` with this layer's depth limit and kernel."""
        return normal_equations(problem, T, self.min_depth, self.huber_delta)
