"""Camera geometry and known-shape fits for perception (plain numpy/scipy, no simulator).

Conventions follow a real RGB-D driver: K is the 3x3 pinhole matrix of the colour camera, depth is
the optical-frame z in metres aligned to colour (0 = no return), T_base_camera maps optical-frame
points (x right, y down, z forward) into the robot base frame.
"""
from __future__ import annotations

import math

import numpy as np


def check_intrinsics(K) -> np.ndarray:
    K = np.asarray(K, float)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)):
        raise ValueError(f"K must be a finite 3x3 matrix, got shape {K.shape}")
    if K[0, 0] <= 0 or K[1, 1] <= 0 or abs(np.linalg.det(K)) < 1e-9:
        raise ValueError(f"K is singular or has non-positive focal lengths: fx={K[0, 0]!r}, "
                         f"fy={K[1, 1]!r}")
    if not np.allclose(K[2], (0, 0, 1)):
        raise ValueError(f"K's last row must be (0, 0, 1), got {K[2].tolist()}")
    return K


def check_extrinsics(T) -> np.ndarray:
    T = np.asarray(T, float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError(f"T_base_camera must be a finite 4x4 matrix, got shape {T.shape}")
    R = T[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-4) or np.linalg.det(R) < 0 \
            or not np.allclose(T[3], (0, 0, 0, 1)):
        raise ValueError("T_base_camera must be a rigid transform (orthonormal rotation, "
                         "det +1, last row 0 0 0 1)")
    return T


def check_camera_pose(owner: str, position, quat) -> None:
    """A camera pose as configured: 3 finite values and a unit quaternion xyzw. ValueError
    names ``owner`` (the config class) and the field."""
    if len(position) != 3 or not all(map(math.isfinite, position)):
        raise ValueError(f"{owner}.camera_position needs 3 finite values, got {position!r}")
    q = np.asarray(quat, float)
    if q.shape != (4,) or not np.all(np.isfinite(q)) or abs(np.linalg.norm(q) - 1) > 1e-3:
        raise ValueError(f"{owner}.camera_quat needs a unit quaternion xyzw, got {quat!r}")


def pose_matrix(position, quat) -> np.ndarray:
    """(4,4) transform from a position and a quaternion xyzw (normalised here)."""
    x, y, z, w = np.asarray(quat, float) / np.linalg.norm(quat)
    T = np.eye(4)
    T[:3, :3] = [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                 [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                 [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]
    T[:3, 3] = position
    return T


def correct_depth(depth: np.ndarray, inv_offset: float) -> np.ndarray:
    """Apply the calibrated inverse-depth offset: 1/d_true = 1/d_measured + inv_offset.

    Inverse depth is what a z-buffer (and a stereo disparity) is linear in, so a constant
    offset there is the natural one-parameter sensor bias; 0 pixels stay 0 (no return)."""
    if inv_offset == 0.0:
        return depth
    out = np.zeros_like(depth)
    ok = depth > 0
    out[ok] = 1.0 / (1.0 / depth[ok] + inv_offset)
    return out


def backproject(u, v, d, K: np.ndarray, T_base_camera: np.ndarray) -> np.ndarray:
    """Pixels (u columns, v rows) with metric depth d -> (N, 3) points in the base frame."""
    u, v, d = (np.asarray(a, float) for a in (u, v, d))
    pc = np.stack([(u - K[0, 2]) / K[0, 0] * d, (v - K[1, 2]) / K[1, 1] * d, d], axis=-1)
    return pc @ T_base_camera[:3, :3].T + T_base_camera[:3, 3]


def _jacobian(resid, x: np.ndarray, r: np.ndarray, jac) -> np.ndarray:
    if jac is not None:
        return jac(x)
    J = np.empty((len(r), len(x)))
    for j in range(len(x)):
        dx = np.zeros_like(x)
        dx[j] = 1e-6
        J[:, j] = (resid(x + dx) - r) / 1e-6
    return J


def robust_fit(resid, x0, scale: float, iters: int = 15, tol: float = 2e-6, jac=None):
    """Minimise sum rho(resid(x)) by Gauss-Newton with IRLS weights of the soft-L1 loss
    (``jac(x)`` gives the Jacobian, else it is numerical). A hand-rolled loop: scipy's
    least_squares costs ~5 ms per call of overhead, which the 10 Hz perception loop cannot
    afford for three- and four-parameter fits. Returns (x, residuals at x)."""
    x = np.asarray(x0, float).copy()
    r = resid(x)
    rho = lambda q: np.sum(np.sqrt(1.0 + (q / scale) ** 2))  # noqa: E731
    for _ in range(iters):
        w = 1.0 / np.sqrt(1.0 + (r / scale) ** 2)
        J = _jacobian(resid, x, r, jac)
        Jw = J * w[:, None]
        step = np.linalg.lstsq(Jw.T @ J + 1e-9 * np.eye(len(x)), -(Jw.T @ r), rcond=None)[0]
        x_new = x + step
        r_new = resid(x_new)
        if rho(r_new) > rho(r):      # no descent: halve once, else stop
            x_new = x + 0.5 * step
            r_new = resid(x_new)
            if rho(r_new) > rho(r):
                break
        x, r = x_new, r_new
        if np.linalg.norm(step) < tol:
            break
    return x, r


def position_sigma(resid, x, noise: float, scale: float, n_pos: int = 3, jac=None) -> float:
    """Largest standard deviation (m) of the first n_pos parameters at the fit x, for points
    with ``noise`` m of independent error: large when the visible faces leave a direction
    unconstrained (a bar seen without its end face slides along itself)."""
    x = np.asarray(x, float)
    r = resid(x)
    w = 1.0 / np.sqrt(1.0 + (r / scale) ** 2)
    J = _jacobian(resid, x, r, jac)
    H = (J * w[:, None]).T @ J
    try:
        cov = np.linalg.inv(H + 1e-12 * np.eye(len(x)))[:n_pos, :n_pos]
    except np.linalg.LinAlgError:
        return float("inf")
    return float(noise * np.sqrt(max(np.linalg.eigvalsh(cov).max(), 0.0)))


def fit_sphere(points: np.ndarray, radius: float, eye: np.ndarray,
               scale: float = 0.002, noise: float = 0.001) -> tuple[np.ndarray, float, float]:
    """Centre of a sphere of known radius through visible surface points;
    (centre, rms m, position sigma m).

    The start pushes the points' mean one radius away from the camera, which is where the centre
    lies for a fully visible sphere; the robust loss shrugs off stray edge pixels."""
    mean = points.mean(axis=0)
    ray = mean - eye
    x0 = mean + radius * ray / np.linalg.norm(ray)
    resid = lambda c: np.linalg.norm(points - c, axis=1) - radius  # noqa: E731

    def jac(c):
        v = c - points
        return v / np.maximum(np.linalg.norm(v, axis=1), 1e-12)[:, None]

    x, r = robust_fit(resid, x0, scale, jac=jac)
    return x, _rms(r), position_sigma(resid, x, noise, scale, jac=jac)


def _rot2(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s], [s, c]])


def fit_square_xy(xy: np.ndarray, half: float, scale: float = 0.002
                  ) -> tuple[np.ndarray, float, float]:
    """Upright square outline of known half-side through wall points seen from above/side.

    Returns (centre xy, yaw in (-pi/4, pi/4], rms m). The residual is the Chebyshev distance to
    the outline, exact along the walls, which is where the points lie."""
    import cv2
    (cx, cy), _, ang = cv2.minAreaRect(xy.astype(np.float32))

    def resid(x):
        q = (xy - x[:2]) @ _rot2(x[2])
        return np.maximum(np.abs(q[:, 0]), np.abs(q[:, 1])) - half

    best = None
    # minAreaRect on a partial outline (two near walls only) can be off by the wall's offset;
    # starting from its centre and from the mean covers both the full and the L-shaped view.
    for start in ((cx, cy), tuple(xy.mean(axis=0))):
        x, r = robust_fit(resid, (*start, math.radians(ang)), scale)
        cost = float(np.sum(np.sqrt(1.0 + (r / scale) ** 2)))
        if best is None or cost < best[0]:
            best = (cost, x, r)
    _, x, r = best
    yaw = (x[2] + math.pi / 4) % (math.pi / 2) - math.pi / 4
    return x[:2], yaw, _rms(r)


def boxes_sdf(points: np.ndarray, centres: np.ndarray, halves: np.ndarray,
              T: np.ndarray, grad: bool = False):
    """Signed distance (negative inside) of base-frame points to a union of boxes given in a
    body frame with pose T (4x4): the exact shape of the cup, the blocks and the handle.
    With ``grad`` also the gradient of the distance w.r.t. the points in the body frame."""
    loc = (points - T[:3, 3]) @ T[:3, :3]
    rel = loc[:, None, :] - centres[None]
    q = np.abs(rel) - halves[None]
    out = np.maximum(q, 0.0)
    n_out = np.linalg.norm(out, axis=2)
    d = n_out + np.minimum(q.max(axis=2), 0.0)
    k = d.argmin(axis=1)
    i = np.arange(len(points))
    if not grad:
        return d[i, k]
    qk, sk, ok, nk = q[i, k], np.sign(rel[i, k]), out[i, k], n_out[i, k]
    # Outside: along the excess vector; inside: the normal of the nearest face.
    g = np.where((nk > 0)[:, None], ok / np.maximum(nk, 1e-12)[:, None],
                 np.eye(3)[qk.argmax(axis=1)])
    return d[i, k], g * sk, loc


def upright_sdf_jac(points, centres, halves, pose) -> tuple[np.ndarray, np.ndarray]:
    """boxes_sdf at an upright pose (x, y, z, yaw) and its Jacobian w.r.t. the pose (N, 4):
    moving the body by dt moves points by -dt in its frame; turning it by dyaw moves a point's
    body coordinates by (y, -x, 0) dyaw."""
    T = upright_pose(*pose)
    d, g, loc = boxes_sdf(points, centres, halves, T, grad=True)
    J = np.empty((len(d), 4))
    J[:, :3] = -g @ T[:3, :3].T
    J[:, 3] = g[:, 0] * loc[:, 1] - g[:, 1] * loc[:, 0]
    return d, J


def upright_pose(x, y, z, yaw) -> np.ndarray:
    T = np.eye(4)
    T[:2, :2] = _rot2(yaw)
    T[:3, 3] = (x, y, z)
    return T


def fit_boxes(points: np.ndarray, centres: np.ndarray, halves: np.ndarray, x0,
              free=(True, True, True, True), scale: float = 0.002, hops: float = 0.0,
              noise: float = 0.001) -> tuple[np.ndarray, float, float]:
    """Pose (x, y, z, yaw) of an upright union-of-boxes model from its visible surface points,
    refined from x0 in the parameters marked ``free`` (the others keep x0's values). Returns
    (pose, rms m, position sigma m of the free position parameters, see position_sigma).

    ``hops`` > 0 (a thin wall's thickness) also tries the fit shifted by that much along the
    model's x and y axes: an outer wall face fits the same wall's inner face equally well, a
    local minimum one wall thickness away that the other faces' points then decide."""
    x0 = np.asarray(x0, float)
    free = np.asarray(free, bool)

    def full(sub, base):
        x = base.copy()
        x[free] = sub
        return x

    def resid_at(base):
        return lambda sub: boxes_sdf(points, centres, halves, upright_pose(*full(sub, base)))

    def jac_at(base):
        return lambda sub: upright_sdf_jac(points, centres, halves, full(sub, base))[1][:, free]

    def cost(r):
        return float(np.sum(np.sqrt(1.0 + (r / scale) ** 2)))

    def fit(start):
        sub, r = robust_fit(resid_at(start), start[free], scale, jac=jac_at(start))
        return full(sub, start), r

    x, r = fit(x0)
    if hops > 0:
        R = _rot2(x[3])
        for d in (R[:, 0], -R[:, 0], R[:, 1], -R[:, 1]):
            start = x.copy()
            start[:2] += hops * d
            if cost(resid_at(start)(start[free])) < cost(r):
                x2, r2 = fit(start)
                if cost(r2) < cost(r):
                    x, r = x2, r2
    # Sigma over the free parameters, position ones first (yaw, if free, is last).
    sigma = position_sigma(resid_at(x), x[free], noise, scale, n_pos=int(free[:3].sum()),
                           jac=jac_at(x))
    return x, _rms(r), sigma


def cup_boxes(outer: float, wall: float, height: float) -> tuple[np.ndarray, np.ndarray]:
    """A square cup open at the top as (centres, halves), frame at the bottom centre."""
    o, t = outer / 2, wall
    lohi = [((-o, -o, 0), (o, o, t)),
            ((-o, -o, t), (-o + t, o, height)), ((o - t, -o, t), (o, o, height)),
            ((-o + t, -o, t), (o - t, -o + t, height)), ((-o + t, o - t, t), (o - t, o, height))]
    lo, hi = np.array([b[0] for b in lohi]), np.array([b[1] for b in lohi])
    return (lo + hi) / 2, (hi - lo) / 2


def block_boxes(cells, unit: float, height: float) -> tuple[np.ndarray, np.ndarray]:
    """A one-layer block of equal cubes as (centres, halves), frame at its centroid."""
    c = np.asarray(cells, float)
    c = (c - c.mean(axis=0)) * unit
    centres = np.column_stack([c, np.zeros(len(c))])
    return centres, np.tile((unit / 2, unit / 2, height / 2), (len(c), 1))


def footprint_samples(cells, unit: float, step: float = 0.005) -> np.ndarray:
    """Dense xy samples of a one-layer block's footprint (cells of side ``unit``), centred on
    the footprint's centroid, which is the body origin for equal cells."""
    c = np.asarray(cells, float)
    c = (c - c.mean(axis=0)) * unit
    g = np.arange(-unit / 2 + step / 2, unit / 2, step)
    gx, gy = np.meshgrid(g, g)
    cell = np.stack([gx.ravel(), gy.ravel()], axis=1)
    return (c[:, None, :] + cell[None]).reshape(-1, 2)


def symmetry_period(cells) -> float:
    """Smallest rotation (pi/2, pi or 2 pi) that maps the footprint onto itself."""
    c = np.asarray(cells, float)
    c = c - c.mean(axis=0)
    key = lambda a: sorted(map(tuple, np.round(a, 6)))  # noqa: E731
    for k, period in ((1, math.pi / 2), (2, math.pi)):
        R = np.round(_rot2(k * math.pi / 2))
        if key(c @ R.T) == key(c):
            return period
    return 2 * math.pi


def fit_footprint_yaw(xy: np.ndarray, cells, unit: float, period: float,
                      coarse_deg: float = 5.0, grid: float = 0.002) -> tuple[float, float]:
    """Yaw of a one-layer block footprint whose centroid sits at the observed top-face points'
    centroid, by the two-sided chamfer distance (one-sided would let a small shape hide inside
    a larger view): observed -> footprint exactly (distance to the nearest cell square),
    footprint -> observed through a distance transform of the rasterised observations.
    Returns (yaw in [-period/2, period/2), mean observed->footprint m, mean footprint->observed
    m); the last is large when part of the top face is hidden."""
    import cv2
    q = xy - xy.mean(axis=0)
    c = np.asarray(cells, float)
    c = (c - c.mean(axis=0)) * unit
    samples = footprint_samples(cells, unit)
    reach = float(np.abs(samples).max()) + 0.02
    n = int(np.ceil(2 * reach / grid)) + 1
    occ = np.full((n, n), 255, np.uint8)
    ij = np.clip(np.round((q + reach) / grid).astype(int), 0, n - 1)
    occ[ij[:, 1], ij[:, 0]] = 0
    dt = cv2.distanceTransform(occ, cv2.DIST_L2, cv2.DIST_MASK_PRECISE) * grid

    def costs(yaws):
        cs, sn = np.cos(yaws)[:, None], np.sin(yaws)[:, None]
        # observed points in the footprint's frame, for each yaw: (Y, N, 2)
        qx = cs * q[:, 0] + sn * q[:, 1]
        qy = -sn * q[:, 0] + cs * q[:, 1]
        dx = np.maximum(np.abs(qx[..., None] - c[:, 0]) - unit / 2, 0.0)
        dy = np.maximum(np.abs(qy[..., None] - c[:, 1]) - unit / 2, 0.0)
        to_fp = np.sqrt(dx * dx + dy * dy).min(axis=2).mean(axis=1)
        sx = cs * samples[:, 0] - sn * samples[:, 1]
        sy = sn * samples[:, 0] + cs * samples[:, 1]
        ii = np.clip(np.round((sx + reach) / grid).astype(int), 0, n - 1)
        jj = np.clip(np.round((sy + reach) / grid).astype(int), 0, n - 1)
        to_obs = dt[jj, ii].mean(axis=1)
        return to_fp, to_obs

    yaws = np.radians(np.arange(0.0, math.degrees(period), coarse_deg))
    best = yaws[np.argmin(np.add(*costs(yaws)))]
    fine = best + np.radians(np.arange(-coarse_deg, coarse_deg + 0.01, 0.5))
    to_fp, to_obs = costs(fine)
    k = int(np.argmin(to_fp + to_obs))
    return float((fine[k] + period / 2) % period - period / 2), float(to_fp[k]), float(to_obs[k])


def yaw_quat(yaw: float) -> np.ndarray:
    return np.array([0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)])


def _rms(r: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(r)))) if len(r) else float("inf")
