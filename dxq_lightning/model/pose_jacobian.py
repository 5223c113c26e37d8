"""One linearisation of the pose problem of :class:`~dxq_lightning.model.GaussNewtonPose`: the points
projected through the current estimate, and the normal equations of one Gauss-Newton step.

Parametrisation and Jacobian
----------------------------
The increment is a right twist ``delta = [rho, omega]`` (Kornia's ``Se3.exp`` order) and
each iteration updates ``dT <- dT @ exp(delta)``, i.e. ``T <- T @ exp(delta)`` with the
current estimate ``T = T_init @ dT = [R | t]``. For a LiDAR point ``P`` the camera point is::

    X(delta) = R (exp(delta) P) + t,      exp(delta) P = P + rho + omega x P + O(|delta|^2)

so ``dX/d delta = R [I, -[P]x]`` at ``delta = 0``. (At the first iteration ``dT = I`` and this
is ``R_init [I, -[p_l]x]`` with ``p_l = dT P = P``, the form in the issue; later iterations
linearise about the current ``dT``, which puts ``R = R_init R_dT`` in front.) Because
``R [P]x = [R P]x R`` and ``R P = X - t``::

    R [I, -[P]x] = [I, -[X]x] Ad_T,      Ad_T = [[R, [t]x R], [0, R]]

the camera-frame (left) Jacobian times the adjoint of ``T``. The layer builds the left one
per point and applies ``Ad_T`` to the 6x6 system (``H = Ad^T H_cam Ad``, ``g = Ad^T g_cam``).
With ``K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]]``, ``u~ = u - cx = fx X/Z + s Y/Z`` and
``v~ = v - cy = fy Y/Z``, the pixel Jacobian is
``d[u, v]/dX = (1/Z) [[fx, s, -u~], [0, fy, -v~]]`` and, crossing each row ``e`` with ``X``
(``-e^T [X]x = (X x e)^T``), the rows of ``d[u, v]/d(left twist)`` are ``(1/Z) a`` with ::

    a_u = [fx,  s, -u~, -(u~ Y + s Z),  fx Z + u~ X,  s X - fx Y]
    a_v = [ 0, fy, -v~, -(fy Z + v~ Y), v~ X,         fy X      ]

(for ``s = 0`` these are the textbook ``fx/Z [1, 0, -x, -xy, 1 + x^2, -y]`` and
``fy/Z [0, 1, -y, -(1 + y^2), xy, x]``). The residual ``r = p_hat - pi`` has Jacobian ``-J``,
and the damped normal equations ::

    (H + damping * diag(H) + damping_abs * I) delta = J^T W r,     H = J^T W J  (6 x 6)

:func:`project` gives the residuals, :func:`normal_equations` the 6x6 system before the change of
basis (``problem.row_map`` and ``Ad_T`` are applied by the layer).
"""

from __future__ import annotations

import torch

from dxq_lightning.model.pose_problem import PoseProblem

__all__ = ["normal_equations", "project"]


def project(problem: PoseProblem, T: torch.Tensor, min_depth: float):
    """The points through ``T`` ``(B, 4, 4)``: camera points ``X (B, 3, N)``, ``1/Z (B, N)`` (0 behind
    the camera, depth ``<= min_depth``), pixels relative to ``(cx, cy)`` ``(B, 2, N)``, residuals
    ``(B, 2N)`` and the in-front mask ``(B, N)``, in float64."""
    X = torch.baddbmm(T[:, :3, 3:], T[:, :3, :3], problem.points)
    Z = X[:, 2]
    front = (Z > min_depth).detach()
    # 1/Z is 0 behind the camera, which zeroes those points' weights below; the clamp
    # keeps the division (and its gradient) finite.
    inv_z = front.to(Z.dtype) / Z.clamp(min=min_depth)
    uv_c = problem.K[:, :2, :2] @ (X[:, :2] * inv_z.unsqueeze(1))
    residual = problem.targets_c - uv_c.reshape(uv_c.shape[0], -1)
    return X, inv_z, uv_c, residual, front


def normal_equations(problem: PoseProblem, T: torch.Tensor, min_depth: float, huber_delta: float | None):
    """``A Omega A^T (B, 6, 6)`` and ``A W' r (B, 6, 1)`` at ``T`` ``(B, 4, 4)`` in float64, i.e. ``J^T W J``
    and ``J^T W r`` before the change of basis ``M = L^T Ad_T`` (``J = (A^T / Z) M``), and the
    points' summed weight ``(B, 1)`` after the Huber kernel (the mean of a point's two components).

    ``huber_delta``: the Huber kernel on the per-point residual norm (pixels), IRLS weights
    ``min(1, delta / |r_i|)``; None: plain least squares."""
    X, inv_z, uv_c, residual, _ = project(problem, T, min_depth)
    B, N = inv_z.shape
    w = problem.weights
    if huber_delta is not None:
        r2 = residual * residual
        norm = torch.sqrt(r2[:, :N] + r2[:, N:] + 1e-12)
        w = w * torch.clamp(huber_delta / norm, max=1.0).repeat(1, 2)
    inv_z2 = inv_z.repeat(1, 2)
    w_z = w * inv_z2  # J = a / Z: one 1/Z for g, two for H
    omega = w_z * inv_z2

    jd = problem.jacobian_dtype
    K = problem.K.to(jd)
    fx, s, fy = K[:, 0:1, 0], K[:, 0:1, 1], K[:, 1:2, 1]
    X = X.to(jd)
    Xx, Xy, Xz = X[:, 0], X[:, 1], X[:, 2]
    u_c, v_c = uv_c[:, 0].to(jd), uv_c[:, 1].to(jd)
    # Rows a_u, a_v of the module docstring, interleaved so that the view is
    # (B, 6, 2N) = [a_u | a_v] per row. Rows 2 and 3 are stored negated and rows 0 and 1
    # as the constant [1 | 0], [0 | 1]; `problem.row_map` restores both on the 6x6 system.
    if problem.has_skew:
        row3_u, row5_u = u_c * Xy + s * Xz, s * Xx - fx * Xy
    else:
        row3_u, row5_u = u_c * Xy, -fx * Xy
    A = torch.stack(
        [  # (u, v) pairs of rows 0 to 5
            problem.ones,
            problem.zeros,
            problem.zeros,
            problem.ones,
            u_c,
            v_c,
            row3_u,
            fy * Xz + v_c * Xy,
            fx * Xz + u_c * Xx,
            v_c * Xx,
            row5_u,
            fy * Xx,
        ],
        dim=1,
    ).view(B, 6, 2 * N)
    H_a = ((A * omega.to(jd).unsqueeze(1)) @ A.transpose(1, 2)).to(torch.float64)
    g_a = (A @ (w_z * residual).to(jd).unsqueeze(-1)).to(torch.float64)
    used_weight = ((w[:, :N] + w[:, N:]) / 2).sum(dim=1, keepdim=True).to(torch.float64)
    return H_a, g_a, used_weight
