"""Kalman filtering of radar tracks in a local Cartesian (ENU) frame, batched over tracks.

State of a track, in the common ENU frame of the chain (``LocalFrame``):

    x = [e, n, u, ve, vn, vu]                       (m, m/s)

Dynamics: constant velocity driven by white acceleration noise (the continuous
white-noise-acceleration model), per axis with spectral density q (m^2/s^3):

    F(dt) = [[I, dt I], [0, I]]
    Q(dt) = q * [[dt^3/3 I, dt^2/2 I], [dt^2/2 I, dt I]]          (q_h on e, n; q_v on u)

Manoeuvres: model ``"adaptive"`` scales q of each track by a factor driven by its own
normalised innovations (a fading average of NIS / dim z; Bar-Shalom, Li & Kirubarajan
section 11.7, "adjustable process noise"):

    nis_avg <- (1 - beta) nis_avg + beta * (nu' S^-1 nu) / dim z
    q_scale  = clip(nis_avg, 1, q_scale_max) ** 2

Model ``"cv"`` keeps q_scale = 1.

Measurements are taken in the radar's own polar coordinates and handled by an extended
Kalman filter (no converted-measurement approximation): for the radar whose antenna
ENU frame is related to the common frame by p_site = R p + t,

    h(x) = [slant range(p_site), azimuth(p_site), height above ellipsoid(p)]
    H    = [d(r, az)/dp_site @ R ; normal(p)^T]  padded with zeros for the velocity.

Plots without altitude (primary radars) get a pseudo-measurement of height from an honest
prior (``height_prior``): the height of an aircraft is N(``assumed_altitude_m``,
``assumed_altitude_sigma_m``^2) truncated to what the beam can reach, [min(0, site height),
site height + slant range], with the truncated normal's mean and variance as the pseudo
height and its variance (near the radar the interval, not a guess, narrows it). This is
what the causal tracker uses. Fed every scan as if independent, that prior piles up to
sigma / sqrt(scans), so the filtered height of a primary track is over-confident; the
smoother (``smoothing.py``) therefore does not estimate that height at all: it pins it to a
smooth, physically bounded prior curve and carries the prior's variance as a consider
covariance along the arc of constant range and azimuth (``height_arc_direction``).

Near the antenna the slant range is comparable with the height, and one linearisation of
r = |p| across a height uncertainty of kilometres overshoots (the single-step EKF moved
the state to heights of -6 km, then +200 km, within a few scans). ``update_iterated`` is
the iterated EKF (Gauss-Newton on the posterior, Bell & Cathey 1993):

    x_{i+1} = x^- + K_i (z - h(x_i) - H_i (x^- - x_i)) ,  K_i = P^- H_i' (H_i P^- H_i' + R)^-1

with the covariance of the last linearisation; it is exact where h is linear across the
uncertainty (secondary radars: one step) and converges where it is not.

The azimuth innovation is wrapped to [-pi, pi).

Everything here is vectorised over a leading axis of tracks (or of track/plot pairs):
one numpy operation per batch, not per track. The equations are exactly filterpy's
``ExtendedKalmanFilter.predict/update`` (Joseph form aside) and filterpy's
``KalmanFilter.rts_smoother``; ``test/test_tracking.py`` checks the batched code against
filterpy on single tracks.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import ndtr

from radar_bias.model.geodesy import (WGS84_A, WGS84_B, WGS84_E2, WGS84_EP2, LocalFrame, enu_to_polar,
                                     wrap_angle)
from radar_bias.model.types import RadarSite

STATE_DIM = 6
MEAS_DIM = 3


@dataclass
class FilterParams:
    """Noise settings of the track filter (a view of ``TrackingConfig``)."""

    q_horizontal: float = 1.0          # m^2/s^3, white acceleration spectral density, e and n
    q_vertical: float = 0.5            # m^2/s^3, on u
    model: str = "adaptive"            # "cv" | "adaptive"
    q_scale_max: float = 30.0          # adaptive: largest factor on q (as sqrt: q x 900)
    nis_fading: float = 0.3            # adaptive: beta of the fading NIS average
    altitude_sigma_m: float = 30.0     # reported altitude noise (Mode C quantisation + error)
    assumed_altitude_m: float = 8000.0       # pseudo height for plots without altitude
    assumed_altitude_sigma_m: float = 5000.0
    init_speed_sigma_mps: float = 150.0      # sigma of each horizontal velocity at track start
    init_vspeed_sigma_mps: float = 20.0


def truncated_height_prior(lower_m, upper_m, params: FilterParams):
    """Mean and variance of N(mu, s^2) (``assumed_altitude_m``, ``assumed_altitude_sigma_m``)
    truncated to [a, b] = [lower_m, upper_m]:

        alpha = (a - mu) / s ,  beta = (b - mu) / s ,  Z = Phi(beta) - Phi(alpha)
        mean  = mu + s (phi(alpha) - phi(beta)) / Z
        var   = s^2 [1 + (alpha phi(alpha) - beta phi(beta)) / Z - ((phi(alpha) - phi(beta)) / Z)^2]

    (the uniform moments (a + b) / 2, (b - a)^2 / 12 where Z underflows).
    """
    a = np.asarray(lower_m, dtype=float)
    b = np.maximum(np.asarray(upper_m, dtype=float), a + 1.0)
    mu, sig = params.assumed_altitude_m, params.assumed_altitude_sigma_m
    al, be = (a - mu) / sig, (b - mu) / sig
    z = ndtr(be) - ndtr(al)
    phi_a = np.exp(-0.5 * al * al) / np.sqrt(2.0 * np.pi)
    phi_b = np.exp(-0.5 * be * be) / np.sqrt(2.0 * np.pi)
    ok = z > 1e-9
    zs = np.where(ok, z, 1.0)
    d = (phi_a - phi_b) / zs
    mean = np.where(ok, mu + sig * d, 0.5 * (a + b))
    var = np.where(ok, sig * sig * (1.0 + (al * phi_a - be * phi_b) / zs - d * d), (b - a) ** 2 / 12.0)
    # a log-concave density on [a, b] has variance <= the uniform's: clip the rounding
    var = np.clip(var, 1e-6 * (b - a) ** 2, (b - a) ** 2 / 12.0)
    return np.clip(mean, a, b), var


def height_prior(range_m, site_height_m, params: FilterParams):
    """Prior (mean, variance) of the height of one plot without altitude at slant range r:
    ``truncated_height_prior`` on [min(0, site height), site height + r]."""
    r = np.asarray(range_m, dtype=float)
    site_h = np.asarray(site_height_m, dtype=float)
    return truncated_height_prior(np.minimum(0.0, site_h) + np.zeros_like(r), site_h + np.maximum(r, 1.0),
                                  params)


def cv_transition(dt):
    """F(dt) for an array dt of shape (n,) -> (n, 6, 6)."""
    dt = np.asarray(dt, dtype=float)
    f = np.broadcast_to(np.eye(STATE_DIM), dt.shape + (STATE_DIM, STATE_DIM)).copy()
    for i in range(3):
        f[..., i, i + 3] = dt
    return f


def cv_process_noise(dt, q_horizontal, q_vertical, q_scale=1.0):
    """Q(dt) of the white-noise-acceleration model, shape (n, 6, 6)."""
    dt = np.asarray(dt, dtype=float)
    q_scale = np.broadcast_to(np.asarray(q_scale, dtype=float), dt.shape)
    q = np.zeros(dt.shape + (STATE_DIM, STATE_DIM))
    for i, qi in enumerate((q_horizontal, q_horizontal, q_vertical)):
        qi = qi * q_scale
        q[..., i, i] = qi * dt ** 3 / 3.0
        q[..., i, i + 3] = q[..., i + 3, i] = qi * dt ** 2 / 2.0
        q[..., i + 3, i + 3] = qi * dt
    return q


def axis_noise(params: FilterParams, q_scale=1.0):
    """Spectral density per axis (e, n, u) times the track's q_scale, shape (n, 3)."""
    q_scale = np.atleast_1d(np.asarray(q_scale, dtype=float))
    return q_scale[:, None] * np.array([params.q_horizontal, params.q_horizontal, params.q_vertical])


def predict(x, p, dt, params: FilterParams, q_scale=1.0):
    """Batched CV prediction over dt (n,). Returns (x_pred, P_pred).

    x_pred = F x ;  P_pred = F P F' + Q, written out for the block structure
    F = [[I, dt I], [0, I]] (P = [[A, B], [B', C]] in 3x3 blocks):

        A' = A + dt (B + B') + dt^2 C + q dt^3/3 ;  B' = B + dt C + q dt^2/2 ;  C' = C + q dt
    """
    dt = np.asarray(dt, dtype=float)
    q_scale = np.asarray(q_scale, dtype=float)
    if q_scale.ndim == 1 and q_scale.shape == dt.shape:      # the per-track case: axis_noise unwrapped
        q = q_scale[:, None] * np.array([params.q_horizontal, params.q_horizontal, params.q_vertical])
    else:
        q = axis_noise(params, np.broadcast_to(q_scale, dt.shape))
    xp = x.copy()
    xp[:, :3] += dt[:, None] * x[:, 3:]
    d = dt[:, None, None]
    a, b, c = p[:, :3, :3], p[:, :3, 3:], p[:, 3:, 3:]
    bt = np.swapaxes(b, 1, 2)
    pp = np.empty(p.shape)              # C order: the diagonal views below need it
    pp[:, :3, :3] = a + d * (b + bt) + (d * d) * c
    pp[:, :3, 3:] = b + d * c
    pp[:, 3:, :3] = np.swapaxes(pp[:, :3, 3:], 1, 2)
    pp[:, 3:, 3:] = c
    # the diagonals of the four 3x3 blocks as strided views of the flattened 6x6 (elements
    # (i, i), (i, i + 3), (i + 3, i), (i + 3, i + 3) for i < 3: flat 7 i + 0, 3, 18, 21)
    flat = pp.reshape(len(pp), STATE_DIM * STATE_DIM)
    dt1 = dt[:, None]
    flat[:, 0:15:7] += q * dt1 ** 3 / 3.0
    q2 = q * dt1 ** 2 / 2.0
    flat[:, 3:18:7] += q2
    flat[:, 18:33:7] += q2
    flat[:, 21:36:7] += q * dt1
    return xp, pp


def predict_position_cov(p, dt, q_axis=None):
    """Position block of the CV prediction, A + dt (B + B') + dt^2 C + diag(q) dt^3/3,
    with q_axis (n, 3) the per-axis spectral densities (for gating, without the full 6x6;
    ``None``: without the process noise term)."""
    d = dt[:, None, None]
    b = p[:, :3, 3:]
    a = np.ascontiguousarray(p[:, :3, :3] + d * (b + np.swapaxes(b, 1, 2)) + (d * d) * p[:, 3:, 3:])
    if q_axis is not None:
        a.reshape(len(a), 9)[:, ::4] += q_axis * (dt ** 3 / 3.0)[:, None]      # the diagonal, as a view
    return a


# inv3: the cofactor C_ij = m[i+1, j+1] m[i+2, j+2] - m[i+1, j+2] m[i+2, j+1] (indices mod 3)
# written straight into the adjugate's row-major place (adj_ji = C_ij): four gathers of the
# flattened matrices give the four factors of all nine entries at once
_COF = np.array([[((j + 1) % 3, (i + 1) % 3, (j + 2) % 3, (i + 2) % 3, (j + 1) % 3, (i + 2) % 3,
                   (j + 2) % 3, (i + 1) % 3) for j in range(3)] for i in range(3)]).reshape(9, 8)
_COF_A = 3 * _COF[:, 0] + _COF[:, 1]
_COF_B = 3 * _COF[:, 2] + _COF[:, 3]
_COF_C = 3 * _COF[:, 4] + _COF[:, 5]
_COF_D = 3 * _COF[:, 6] + _COF[:, 7]


def inv3(m):
    """Inverse and determinant of a stack of 3x3 matrices (n, 3, 3), by cofactors
    (a few elementwise operations: much cheaper than LAPACK on small batches).

        M^-1 = adj(M) / det M ,  det M = m00 c00 + m01 c01 + m02 c02  (c = cofactors)

    The nine cofactors come from four gathers of the flattened matrices and one product
    difference (a stack of 3x3 matrices is small: the count of numpy calls is the cost).
    """
    f = m.reshape(len(m), 9)
    adj = f[:, _COF_A] * f[:, _COF_B] - f[:, _COF_C] * f[:, _COF_D]      # adj[:, 3 j + i] = C_ij
    det = f[:, 0] * adj[:, 0] + f[:, 1] * adj[:, 3] + f[:, 2] * adj[:, 6]
    return (adj / det[:, None]).reshape(m.shape), det


def height_and_normal(ecef):
    """Height above the WGS-84 ellipsoid and the unit ellipsoid normal (dh/d ECEF) at
    ECEF points (n, 3), without trigonometric calls: one Bowring (1976) step from the
    parametric latitude beta, tan beta = a z / (b p), p = hypot(x, y):

        tan lat = (z + e'^2 b sin^3 beta) / (p - e^2 a cos^3 beta)
        h = p cos lat + z sin lat - a^2 / N ,  N = a / sqrt(1 - e^2 sin^2 lat)
        normal = (cos lat x / p, cos lat y / p, sin lat)

    For points within tens of kilometres of the surface Bowring's single step is accurate
    to far below a millimetre (the test compares with ``geodesy.ecef_to_geodetic``).
    """
    x, y, z = ecef[:, 0], ecef[:, 1], ecef[:, 2]
    p = np.sqrt(x * x + y * y)
    zb, pb = z * WGS84_A, p * WGS84_B
    rb = np.sqrt(zb * zb + pb * pb)
    sb, cb = zb / rb, pb / rb
    num = z + WGS84_EP2 * WGS84_B * sb ** 3
    den = p - WGS84_E2 * WGS84_A * cb ** 3
    rl = np.sqrt(num * num + den * den)
    slat, clat = num / rl, den / rl
    h = p * clat + z * slat - WGS84_A * np.sqrt(1.0 - WGS84_E2 * slat * slat)
    normal = np.empty_like(ecef, dtype=float)
    normal[:, 0] = clat * x / p
    normal[:, 1] = clat * y / p
    normal[:, 2] = slat
    return h, normal


def polar_height_measurement(pos, rot, trans, frame: LocalFrame, jacobian_only: bool = False):
    """h(x) and its position Jacobian for positions ``pos`` (n, 3) in the common frame
    seen from radars with p_site = rot @ p + trans (rot (n, 3, 3) or (3, 3)).

    Returns (z_pred (n, 3) = [slant range, azimuth, height], Hp (n, 3, 3) = dz/dp):
        dr/dp_site = p_site / r ;  daz/dp_site = (n, -e, 0) / (e^2 + n^2) ;  dh/dp = R normal
    (z_pred None with ``jacobian_only``).
    """
    ps = (rot @ pos[:, :, None])[:, :, 0] + trans
    e, n, u = ps[:, 0], ps[:, 1], ps[:, 2]
    g2 = e * e + n * n
    r = np.sqrt(g2 + u * u)
    jl = np.zeros((len(pos), 3, 3))
    jl[:, 0, :] = ps / r[:, None]
    jl[:, 1, 0] = n / g2
    jl[:, 1, 1] = -e / g2
    hp = jl @ rot
    frot = frame.rotation
    h, normal = height_and_normal(pos @ frot + frame.origin_ecef)
    hp[:, 2, :] = normal @ frot.T
    if jacobian_only:
        return None, hp
    zp = np.empty_like(ps)
    zp[:, 0] = r
    zp[:, 1] = np.mod(np.arctan2(e, n), 2.0 * np.pi)
    zp[:, 2] = h
    return zp, hp


def height_arc_direction(pos, rot, trans, frame: LocalFrame):
    """J = dp/dh at fixed slant range and azimuth (n, 3), in the common frame: how a
    position on a radar's (range, azimuth) arc moves per metre of height. In the antenna
    frame (e, n, u), g = hypot(e, n), the arc's tangent towards higher elevation is
    t = (-u e / g, -u n / g, g); in the common frame t_c = R' t, and J = t_c / (dh/dp . t_c).
    Its horizontal part is ~ tan(elevation): small far away, unbounded as the elevation
    nears 90 deg (there the height decides the horizontal position).
    """
    ps = (rot @ pos[:, :, None])[:, :, 0] + trans
    e, n, u = ps[:, 0], ps[:, 1], ps[:, 2]
    g = np.maximum(np.hypot(e, n), 1e-3)
    t_site = np.stack([-u * e / g, -u * n / g, g], axis=-1)
    t_c = (np.swapaxes(rot, -1, -2) @ t_site[:, :, None])[:, :, 0] if rot.ndim == 3 else t_site @ rot
    _, normal = height_and_normal(pos @ frame.rotation + frame.origin_ecef)
    dh = normal @ frame.rotation.T                       # dh/dp in the common frame
    return t_c / np.sum(dh * t_c, axis=1)[:, None]


def pad_jacobian(hp):
    """Position Jacobian (n, 3, 3) -> H (n, 3, 6) with zeros for the velocity."""
    h = np.zeros((hp.shape[0], MEAS_DIM, STATE_DIM))
    h[:, :, :3] = hp
    return h


class RadarMeasurementModel:
    """h(x) and its Jacobian for one radar, with the state in the common ENU ``frame``."""

    def __init__(self, site: RadarSite, frame: LocalFrame, params: FilterParams):
        self.site = site
        self.frame = frame
        self.params = params
        self.geometry = site.geometry()
        # p_site = p @ rot.T + trans
        self.rot, self.trans = frame.transform_to(self.geometry.frame)

    def to_site(self, pos):
        return np.asarray(pos, dtype=float) @ self.rot.T + self.trans

    def predict_measurement(self, pos):
        """pos (n, 3) common ENU -> (z_pred (n, 3) = [r, az, h], H (n, 3, 6))."""
        zp, hp = polar_height_measurement(np.asarray(pos, float), self.rot, self.trans, self.frame)
        return zp, pad_jacobian(hp)

    def measurement(self, range_m, azimuth_rad, altitude_m, altitude_sigma_m=None):
        """Plot columns -> (z (n, 3), R (n, 3, 3)); pseudo height where altitude is NaN
        (``height_prior``). ``altitude_sigma_m`` (n,), optional: the sigma of
        each given altitude (default ``altitude_sigma_m`` of the params)."""
        p = self.params
        range_m = np.asarray(range_m, dtype=float)
        altitude_m = np.asarray(altitude_m, dtype=float)
        has_alt = np.isfinite(altitude_m)
        pseudo, pseudo_var = height_prior(range_m, self.site.height_m, p)
        z = np.stack([range_m, azimuth_rad, np.where(has_alt, altitude_m, pseudo)], axis=-1)
        r = np.zeros(z.shape[:-1] + (MEAS_DIM, MEAS_DIM))
        r[..., 0, 0] = self.site.range_sigma_m ** 2
        r[..., 1, 1] = self.site.azimuth_sigma_rad ** 2
        alt_var = p.altitude_sigma_m ** 2 if altitude_sigma_m is None else np.asarray(altitude_sigma_m) ** 2
        r[..., 2, 2] = np.where(has_alt, alt_var, pseudo_var)
        return z, r

    def plot_positions(self, z):
        """Measurement vectors (n, 3) -> positions in the common frame (n, 3); NaN where the
        height cannot be reached by the beam."""
        ecef = self.geometry.plot_to_ecef(z[:, 0], z[:, 1], z[:, 2])
        return self.frame.ecef_to_enu(ecef)

    def initial_state(self, z, r_cov):
        """One-point initiation: position from the plot, zero velocity with a wide prior.

        Position covariance is the exact linear map of R through the inverse Jacobian:
        P_pos = G R G' with G = (dh/dp)^-1 at the plot position.
        """
        pos = self.plot_positions(z)
        n = pos.shape[0]
        x = np.zeros((n, STATE_DIM))
        x[:, :3] = pos
        _, h = self.predict_measurement(pos)
        g = np.linalg.inv(h[:, :, :3])
        p = np.zeros((n, STATE_DIM, STATE_DIM))
        p[:, :3, :3] = g @ r_cov @ np.swapaxes(g, -1, -2)
        s = self.params.init_speed_sigma_mps ** 2
        p[:, 3, 3] = p[:, 4, 4] = s
        p[:, 5, 5] = self.params.init_vspeed_sigma_mps ** 2
        return x, p


def innovation(z, z_pred):
    """nu = z - h(x) with the azimuth component wrapped to [-pi, pi)."""
    nu = z - z_pred
    nu[..., 1] = wrap_angle(nu[..., 1])
    return nu


def innovation_stats(p, h, r_cov, nu):
    """S = H P H' + R, and the squared Mahalanobis distance nu' S^-1 nu and ln det S.

    H acts on the position only (h[..., 3:] = 0), so S = Hp P_pos Hp' + R with 3x3 blocks.
    """
    hp = h[:, :, :3]
    s = hp @ p[:, :3, :3] @ np.swapaxes(hp, 1, 2) + r_cov
    s_inv, det = inv3(s)
    d2 = (nu[:, None, :] @ s_inv @ nu[:, :, None])[:, 0, 0]
    return s, s_inv, d2, np.log(det)


def update(x, p, nu, h, r_cov, s_inv=None):
    """Batched EKF update. Returns (x_post, P_post, nis).

    K = P H' S^-1 ;  x+ = x + K nu ;  P+ = P - K (P H')'  (then symmetrised).

    H acts on the position only; ``s_inv`` may be passed when S^-1 is already known. With
    the optimal gain the Joseph form (I - K H) P (I - K H)' + K R K' equals P - K S K' =
    P - K (P H')' exactly; the short form is one (6x3)(3x6) product per row instead of five
    6x6 ones, and the explicit symmetrisation keeps it as well conditioned here (the tests
    compare with filterpy's Joseph-form EKF).
    """
    hp = h[:, :, :3]
    pht = p[:, :, :3] @ np.swapaxes(hp, 1, 2)                  # P H'  (n, 6, 3)
    if s_inv is None:
        s_inv, _ = inv3(hp @ pht[:, :3, :] + r_cov)
    k = pht @ s_inv
    xu = x + (k @ nu[:, :, None])[:, :, 0]
    pu = p - k @ np.swapaxes(pht, 1, 2)
    # exact symmetry: the block-form prediction reads only the upper blocks, so rounding
    # asymmetry would otherwise accumulate over hundreds of scans
    pu = 0.5 * (pu + np.swapaxes(pu, 1, 2))
    d2 = (nu[:, None, :] @ s_inv @ nu[:, :, None])[:, 0, 0]
    return xu, pu, d2


def update_iterated(x, p, z, r_cov, measure, iterations: int = 4, tol_m: float = 0.05, radar=None):
    """Batched iterated EKF update (see the module docstring). ``measure(pos)`` returns
    (z_pred (n, 3), H (n, 3, 6)) at positions (n, 3); with ``radar`` (n,) given it is
    called as ``measure(pos, radar)`` (``MultiRadarModel.predict_measurement``: rows of
    several radars). Returns (x_post, P_post, nis), the NIS of the innovation at the prior
    (the one an EKF would gate on).

    Each iteration is ``update`` linearised at the iterate x_i: the innovation it is given
    is z - h(x_i) - H_i (x^- - x_i), so the first iteration is the plain EKF update. The
    linearisation error of r = |p| over a correction d is about d^2 / (2 r): only rows with
    d^2 > ``tol_m`` r iterate (near the antenna, or after a large correction), and a row
    stops once its step is below ``tol_m``.
    """
    zp, h = measure(x[:, :3]) if radar is None else measure(x[:, :3], radar)
    nu0 = innovation(z, zp)
    xi, pu, nis = update(x, p, nu0, h, r_cov)
    d2 = np.sum((xi[:, :3] - x[:, :3]) ** 2, axis=1)
    active = np.flatnonzero(d2 > tol_m * np.maximum(zp[:, 0], 1.0))
    for _ in range(iterations - 1):
        if len(active) == 0:
            break
        zp, h = measure(xi[active, :3]) if radar is None else measure(xi[active, :3], radar[active])
        nu = innovation(z[active], zp) - (h[:, :, :3] @ (x[active, :3] - xi[active, :3])[:, :, None])[:, :, 0]
        xn, pn, _ = update(x[active], p[active], nu, h, r_cov[active])
        step = np.max(np.abs(xn[:, :3] - xi[active, :3]), axis=1)
        xi[active], pu[active] = xn, pn
        active = active[step > tol_m]
    return xi, pu, nis


def adapt_q_scale(nis_avg, nis, params: FilterParams):
    """Adaptive process noise: returns (new nis_avg, q_scale) (see module docstring)."""
    if params.model == "cv":
        return nis_avg, np.ones_like(nis_avg)
    b = params.nis_fading
    nis_avg = (1.0 - b) * nis_avg + b * nis / MEAS_DIM
    return nis_avg, np.clip(nis_avg, 1.0, params.q_scale_max) ** 2


def rts_smooth(xf, pf, xp, pp, f):
    """Rauch-Tung-Striebel smoother over one track, arrays along time (k = 0..n-1).

    xf, pf: filtered at k; xp, pp: predicted at k from k-1 (xp[0] unused); f[k]: F from
    k-1 to k. Backward pass (filterpy KalmanFilter.rts_smoother):
        G_k   = Pf_k F_{k+1}' Pp_{k+1}^-1
        xs_k  = xf_k + G_k (xs_{k+1} - xp_{k+1})
        Ps_k  = Pf_k + G_k (Ps_{k+1} - Pp_{k+1}) G_k'
    Vectorised over a leading batch axis when the arrays are (batch, n, ...).
    """
    xs = xf.copy()
    ps = pf.copy()
    n = xf.shape[-2]
    for k in range(n - 2, -1, -1):
        g = pf[..., k, :, :] @ np.swapaxes(f[..., k + 1, :, :], -1, -2) @ np.linalg.inv(pp[..., k + 1, :, :])
        xs[..., k, :] = xf[..., k, :] + np.einsum("...ij,...j->...i", g, xs[..., k + 1, :] - xp[..., k + 1, :])
        ps[..., k, :, :] = pf[..., k, :, :] + g @ (ps[..., k + 1, :, :] - pp[..., k + 1, :, :]) @ np.swapaxes(g, -1, -2)
    return xs, ps


class MultiRadarModel:
    """``RadarMeasurementModel`` of several radars, vectorised over rows that each name
    their radar (so the tracks of all radars are filtered in one numpy operation)."""

    def __init__(self, sites, frame: LocalFrame, params: FilterParams):
        self.models = [RadarMeasurementModel(s, frame, params) for s in sites]
        self.frame = frame
        self.params = params
        n = len(self.models)
        self.rot = np.array([m.rot for m in self.models]).reshape(n, 3, 3)
        self.trans = np.array([m.trans for m in self.models]).reshape(n, 3)
        self.range_var = np.array([s.range_sigma_m ** 2 for s in sites])
        self.azimuth_var = np.array([s.azimuth_sigma_rad ** 2 for s in sites])
        self.site_height = np.array([s.height_m for s in sites])
        self.scan_period = np.array([s.scan_period_s for s in sites])

    def to_site(self, pos, radar):
        return (self.rot[radar] @ pos[:, :, None])[:, :, 0] + self.trans[radar]

    def predict_measurement(self, pos, radar):
        """pos (n, 3) common ENU, radar (n,) -> (z_pred (n, 3) = [r, az, h], H (n, 3, 6))."""
        zp, hp = self.predict_measurement_pos(pos, radar)
        return zp, pad_jacobian(hp)

    def predict_measurement_pos(self, pos, radar, jacobian_only: bool = False):
        """As ``predict_measurement`` with the position Jacobian only, Hp (n, 3, 3)
        (z_pred None with ``jacobian_only``)."""
        return polar_height_measurement(pos, self.rot[radar], self.trans[radar], self.frame, jacobian_only)

    def measurement(self, range_m, azimuth_rad, altitude_m, radar):
        """As ``RadarMeasurementModel.measurement`` with per-row radar."""
        p = self.params
        range_m = np.asarray(range_m, dtype=float)
        has_alt = np.isfinite(altitude_m)
        pseudo, pseudo_var = height_prior(range_m, self.site_height[radar], p)
        z = np.stack([range_m, azimuth_rad, np.where(has_alt, altitude_m, pseudo)], axis=-1)
        r = np.zeros((len(z), MEAS_DIM, MEAS_DIM))
        r[:, 0, 0] = self.range_var[radar]
        r[:, 1, 1] = self.azimuth_var[radar]
        r[:, 2, 2] = np.where(has_alt, p.altitude_sigma_m ** 2, pseudo_var)
        return z, r

    def plot_positions(self, z, radar):
        pos = np.full((len(z), 3), np.nan)
        for k, m in enumerate(self.models):     # loop over radars
            sel = radar == k
            if sel.any():
                pos[sel] = m.plot_positions(z[sel])
        return pos

    def initial_state(self, pos, radar, r_cov):
        """One-point initiation at known plot positions (see RadarMeasurementModel)."""
        n = len(pos)
        x = np.zeros((n, STATE_DIM))
        x[:, :3] = pos
        _, hp = self.predict_measurement_pos(pos, radar, jacobian_only=True)
        g, _ = inv3(hp)
        p = np.zeros((n, STATE_DIM, STATE_DIM))
        p[:, :3, :3] = g @ r_cov @ np.swapaxes(g, -1, -2)
        p[:, 3, 3] = p[:, 4, 4] = self.params.init_speed_sigma_mps ** 2
        p[:, 5, 5] = self.params.init_vspeed_sigma_mps ** 2
        return x, p
