"""Marker filters (paper §4): particle filter, Kalman baseline, raw measurement.

Every filter estimates the three markers (rows palm, thumb, index) in the console frame
with the same constant-velocity (CV) model per marker, state ``[p, v]`` (m, m/s):

    p_t = p_{t−1} + v_{t−1}·Δt + ½·a·Δt²,   v_t = v_{t−1} + a·Δt,   a ~ N(0, σ_a² I)

Measurement noise per axis: lateral σ_lat (x, y) and axial σ_ax(z) = σ_ax0 + σ_ax2·(z/1 m − 0.4)²
(the Kinect's axial noise grows with z², docs/design.md).

Kinect errors are not all Gaussian (``kinect_model``): flying pixels, a depth frame half a
frame late at an edge, and the detector taking the forearm's skin for a hidden palm marker
give measurements centimetres off. Two things deal with them:

* **gating** (:meth:`gate`, before the hand model bridges hidden markers): a detection whose
  innovation d² = Σ_axes (z − p̂)² / (σ_p̂² + σ_z²) against the prediction exceeds
  ``gate_chi2`` (χ² with 3 degrees of freedom) is not used; the hand model bridges it as a
  hidden marker. The same gate for the particle filter (p̂, σ_p̂² the particles' predicted
  mean and variance) and the Kalman filter (the predicted state and covariance). A marker
  whose detections are all rejected for ``lost_after_s`` is re-initialised at the next one;
* **heavy tails** in the particle filter's likelihood: Student-t with ``likelihood_dof``
  degrees of freedom per axis (0: Gaussian), so a measurement inside the gate but far out
  pulls the particles less than a Gaussian would (a Kalman filter cannot do that).

While a marker is neither detected nor bridged its velocity decays with time constant
``coast_tau_s`` (an Ornstein–Uhlenbeck velocity; Singer 1970), so a prediction through an
occlusion slows down instead of overshooting.

One :meth:`update` per frame with the markers detected (and passed by the gate) in it:

* no detection of a marker → prediction only (its estimate carries on), or, while other
  markers are seen, the hand model's pseudo-measurement (``pose.HandModel``) with
  σ_bridge added to the measurement noise;
* a marker not seen for ``lost_after_s`` makes ``tracking`` false; when seen again it is
  re-initialised at its measurement, as it is when a measurement lands more than
  ``reinit_distance_m`` from the prediction (the filter lost it).

``ParticleFilter`` — eq. 19: each particle's weight comes from the position difference
accumulated over the last k frames between the measurements and the particle's positions
in those frames,

    D_i = (1/n) Σ_{j=0..k−1} Σ_axes ρ((z_{t−j} − p_i,{t−j}) / σ_{t−j}),   w_i ∝ w_i · exp(−D_i / 2)

with ρ(r) = r² (eq. 19's Gaussian) or ρ(r) = (ν + 1)·ln(1 + r²/ν) (Student-t, ν = ``likelihood_dof``)

(averaged over the n valid frames of the window so that each measurement counts once over
the k updates it takes part in; k = 1 is the ordinary bootstrap PF). A particle's
positions in past frames are its own (resampling copies them with the particle), not a
back-extrapolation of its velocity: the latter makes lagging particles look best and
the filter unstable. Systematic
resampling (``filterpy.monte_carlo.systematic_resample``) when N_eff = 1/Σw² falls below
``resample_threshold · N``. Vectorised over particles and markers.

``KalmanBaseline`` — ``filterpy.kalman.KalmanFilter`` per marker, same CV model
(``Q_discrete_white_noise``), same measurement noise. ``RawMeasurement`` — the measurement
itself (``--filter none``), held while a marker is missing.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np

from operator_station.config import FilterConfig

if TYPE_CHECKING:
    from operator_station.markers import MarkerMeasurement


@dataclass
class FilterEstimate:
    """Filtered markers (rows palm, thumb, index): positions (m; NaN before the first
    detection), velocities (m/s), which were detected / bridged this frame, which are lost
    (not seen for ``lost_after_s``: their estimate is a mere prediction), and whether all
    three are tracked."""

    positions_m: np.ndarray
    velocities_m_s: np.ndarray
    detected: np.ndarray
    bridged: np.ndarray
    lost: np.ndarray
    tracking: bool


def measurement_sigma(config: FilterConfig, z_m: np.ndarray) -> np.ndarray:
    """(…, 3) standard deviations (m) of measured positions (…, 3): lateral, lateral, axial."""
    depth = np.nan_to_num(z_m[..., 2], nan=1.0)
    axial = config.sigma_axial_m + config.sigma_axial_quadratic_m * (depth - 0.4) ** 2
    lateral = np.full_like(axial, config.sigma_lateral_m)
    return np.stack([lateral, lateral, axial], axis=-1)


class _MarkerFilter:
    """What all filters share: timing, measurement noise, lost / re-initialisation logic.

    Subclasses implement ``_initialise(m, z, sigma)``, ``_predict(dt, decay)`` (``decay``: (3,)
    factors on the velocities), ``_predicted(dt) -> (mean, variance)`` of the positions ``dt``
    ahead without changing anything, ``_correct(t, z, sigma, used)`` and
    ``_state() -> (positions, velocities)``, and may override ``_new_frame(t)``, called first in
    every update.
    """

    def __init__(self, config: FilterConfig) -> None:
        self.config = config
        self.t_s: float | None = None
        self.last_seen_s = np.full(3, -np.inf)
        self.initialised = np.zeros(3, bool)
        self.coasting = np.zeros(3, bool)  # neither detected nor bridged in the last update

    def gate(self, t_s: float, measured_m: np.ndarray, detected: np.ndarray) -> np.ndarray:
        """Which ``detected`` markers pass the innovation gate at time ``t_s`` (module
        docstring); markers not yet initialised, or lost, always pass. Changes nothing."""
        passed = np.asarray(detected, bool).copy()
        if self.config.gate_chi2 <= 0 or self.t_s is None or t_s < self.t_s:
            return passed
        live = passed & self.initialised & (t_s - self.last_seen_s <= self.config.lost_after_s)
        if not live.any():
            return passed
        mean, var = self._predicted(t_s - self.t_s)
        z = np.asarray(measured_m, dtype=float)
        sigma = measurement_sigma(self.config, z)
        d2 = np.sum((z - mean) ** 2 / (var + sigma**2), axis=1)
        passed[live] = d2[live] <= self.config.gate_chi2
        return passed

    def update(self, t_s: float, measured_m: np.ndarray, detected: np.ndarray,
               bridged: np.ndarray | None = None) -> FilterEstimate:
        """Advance to time ``t_s`` (s) with this frame's measurements (3×3, rows palm, thumb,
        index): ``detected`` marks the real ones, ``bridged`` the hand model's
        pseudo-measurements of hidden markers (``pose.HandModel``)."""
        finite = np.all(np.isfinite(measured_m), axis=1)
        detected = np.asarray(detected, bool) & finite
        bridged = np.zeros(3, bool) if bridged is None else np.asarray(bridged, bool) & finite & ~detected
        if self.t_s is not None and t_s < self.t_s:
            self.reset()  # time went backwards: a new stream
        dt = 0.0 if self.t_s is None else t_s - self.t_s
        self.t_s = t_s
        self._new_frame(t_s)
        z = np.array(measured_m, dtype=float)
        bridged &= self.initialised
        sigma = measurement_sigma(self.config, z)
        sigma[bridged] = np.hypot(sigma[bridged], self.config.sigma_bridge_m)
        if dt > 0:
            self._predict(dt, self._decay(dt))
        predicted, _ = self._state()
        jumped = np.linalg.norm(z - predicted, axis=1) > self.config.reinit_distance_m
        stale = t_s - self.last_seen_s > self.config.lost_after_s
        fresh = detected & (~self.initialised | stale | jumped)
        for m in np.flatnonzero(fresh):
            self._initialise(m, z[m], sigma[m])
        self.initialised |= fresh
        self._correct(t_s, z, sigma, (detected | bridged) & ~fresh)
        self.coasting = self.initialised & ~(detected | bridged)
        self.last_seen_s[detected] = t_s
        positions, velocities = self._state()
        positions[~self.initialised] = np.nan
        lost = ~self.initialised | (t_s - self.last_seen_s > self.config.lost_after_s)
        return FilterEstimate(positions, velocities, detected, bridged, lost, not lost.any())

    def reset(self) -> None:
        self.__init__(self.config)

    def _new_frame(self, t_s: float) -> None:
        pass

    def _decay(self, dt: float) -> np.ndarray:
        """(3,) factor on each marker's velocity over ``dt``: 1, or exp(−dt/τ) while coasting."""
        tau = self.config.coast_tau_s
        return np.where(self.coasting, np.exp(-dt / tau) if tau > 0 else 1.0, 1.0)


class ParticleFilter(_MarkerFilter):
    """Per-marker CV particle filter with the k-frame accumulated likelihood (eq. 19).

    The CV model and the noise are separable by axis, so each marker's filter runs as three
    independent particle sets of (position, velocity) along x, y, z: the same posterior
    as one 6-D set, but far fewer particles get it right. Arrays are (marker, axis,
    particle, …); ``n_particles`` is per marker and axis.
    """

    def __init__(self, config: FilterConfig) -> None:
        super().__init__(config)
        n, k = config.n_particles, config.window_k
        self.rng = np.random.default_rng(config.seed)
        # imported where a filter is built: filterpy's package imports scipy.stats (~1 s), which
        # the station's --help and its refusal of bad arguments need not wait for
        from filterpy.monte_carlo import systematic_resample

        self._resample = systematic_resample
        np.random.seed(config.seed)  # filterpy's systematic_resample draws from numpy's global RNG
        self.accel = np.asarray(config.accel_noise_m_s2, dtype=float)[:, None, None]
        self.particles = np.zeros((3, 3, n, 2))    # (marker, axis, particle, [p, v])
        self.weights = np.full((3, 3, n), 1.0 / n)
        self.trajectory = np.zeros((3, 3, n, k))   # each particle's positions in the last k frames
        self.hist_z = np.zeros((3, 3, k))          # measurements of the last k frames
        self.hist_sigma = np.ones((3, 3, k))
        self.hist_ok = np.zeros((3, k), bool)
        self.resampled = 0

    def _new_frame(self, t_s: float) -> None:
        """Slide the k-frame window: slot 0 is this frame, empty until a measurement arrives."""
        self.hist_z = np.roll(self.hist_z, 1, axis=2)
        self.hist_sigma = np.roll(self.hist_sigma, 1, axis=2)
        self.hist_ok = np.roll(self.hist_ok, 1, axis=1)
        self.hist_ok[:, 0] = False
        self.trajectory = np.roll(self.trajectory, 1, axis=3)

    def _initialise(self, m: int, z: np.ndarray, sigma: np.ndarray) -> None:
        n = self.config.n_particles
        speed = self.config.initial_speed_m_s / np.sqrt(3)
        self.particles[m, :, :, 0] = z[:, None] + self.rng.standard_normal((3, n)) * sigma[:, None]
        self.particles[m, :, :, 1] = self.rng.standard_normal((3, n)) * speed
        self.weights[m] = 1.0 / n
        self.trajectory[m, :, :, 0] = self.particles[m, :, :, 0]
        self.hist_ok[m] = False
        self.hist_z[m, :, 0], self.hist_sigma[m, :, 0], self.hist_ok[m, 0] = z, sigma, True

    def _predict(self, dt: float, decay: np.ndarray) -> None:
        a = self.rng.standard_normal(self.weights.shape) * self.accel
        self.particles[..., 1] *= decay[:, None, None]
        self.particles[..., 0] += self.particles[..., 1] * dt + 0.5 * dt * dt * a
        self.particles[..., 1] += a * dt
        self.trajectory[..., 0] = self.particles[..., 0]

    def _predicted(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        p = self.particles[..., 0] + self._decay(dt)[:, None, None] * self.particles[..., 1] * dt
        mean = np.einsum("man,man->ma", self.weights, p)
        var = np.einsum("man,man->ma", self.weights, (p - mean[..., None]) ** 2)
        return mean, var + (0.5 * dt * dt * self.accel[..., 0]) ** 2

    def _correct(self, t_s: float, z: np.ndarray, sigma: np.ndarray, used: np.ndarray) -> None:
        if not used.any():
            return
        ms = np.flatnonzero(used)
        self.hist_z[ms, :, 0], self.hist_sigma[ms, :, 0], self.hist_ok[ms, 0] = z[ms], sigma[ms], True
        # D: squared differences between the last k measurements and each particle's positions
        r = (self.hist_z[ms][:, :, None, :] - self.trajectory[ms]) / self.hist_sigma[ms][:, :, None, :]
        nu = self.config.likelihood_dof
        rho = r * r if nu <= 0 else (nu + 1.0) * np.log1p(r * r / nu)       # Gaussian or Student-t
        ok = self.hist_ok[ms].astype(float)                                   # (M, k)
        d = np.einsum("manj,mj->man", rho, ok) / ok.sum(axis=1)[:, None, None]
        logw = np.log(self.weights[ms]) - 0.5 * d                             # eq. 19, in logs
        logw -= logw.max(axis=2, keepdims=True)
        w = np.exp(logw)
        w /= w.sum(axis=2, keepdims=True)
        self.weights[ms] = w
        n_eff = 1.0 / np.sum(w * w, axis=2)                                   # (M, 3)
        for j, axis in zip(*np.nonzero(n_eff < self.config.resample_threshold * self.config.n_particles)):
            m = ms[j]
            idx = self._resample(self.weights[m, axis])
            self.particles[m, axis] = self.particles[m, axis, idx]
            self.trajectory[m, axis] = self.trajectory[m, axis, idx]
            self.weights[m, axis] = 1.0 / self.config.n_particles
            self.resampled += 1

    def _state(self) -> tuple[np.ndarray, np.ndarray]:
        mean = np.einsum("man,mans->mas", self.weights, self.particles)
        return mean[..., 0].copy(), mean[..., 1].copy()


class KalmanBaseline(_MarkerFilter):
    """filterpy Kalman filter per marker with the same CV model (the baseline)."""

    def __init__(self, config: FilterConfig) -> None:
        # imported here, not at the top: filterpy imports scipy.stats (~1 s), and only this filter needs it
        from filterpy.common import Q_discrete_white_noise
        from filterpy.kalman import KalmanFilter

        super().__init__(config)
        self._white_noise = Q_discrete_white_noise
        self.kfs = []
        for _ in range(3):
            kf = KalmanFilter(dim_x=6, dim_z=3)
            kf.H = np.hstack([np.eye(3), np.zeros((3, 3))])
            self.kfs.append(kf)

    def _initialise(self, m: int, z: np.ndarray, sigma: np.ndarray) -> None:
        kf = self.kfs[m]
        kf.x = np.concatenate([z, np.zeros(3)])
        kf.P = np.diag(np.concatenate([sigma**2, np.full(3, self.config.initial_speed_m_s**2 / 3)]))

    def _model(self, m: int, dt: float, decay: float) -> tuple[np.ndarray, np.ndarray]:
        """(F, Q) of marker ``m`` over ``dt`` with velocity factor ``decay``."""
        F = np.eye(6)
        F[:3, 3:] = decay * dt * np.eye(3)
        F[3:, 3:] = decay * np.eye(3)
        Q = self._white_noise(dim=2, dt=dt, var=self.config.accel_noise_m_s2[m] ** 2, block_size=3,
                                   order_by_dim=False)
        return F, Q

    def _predict(self, dt: float, decay: np.ndarray) -> None:
        for m in np.flatnonzero(self.initialised):
            F, Q = self._model(m, dt, decay[m])
            self.kfs[m].predict(F=F, Q=Q)

    def _predicted(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        mean, var = np.zeros((3, 3)), np.zeros((3, 3))
        decay = self._decay(dt)
        for m, kf in enumerate(self.kfs):
            F, Q = self._model(m, dt, decay[m])
            mean[m] = (F @ kf.x.ravel())[:3]
            var[m] = np.diag(F @ kf.P @ F.T + Q)[:3]
        return mean, var

    def _correct(self, t_s: float, z: np.ndarray, sigma: np.ndarray, used: np.ndarray) -> None:
        for m in np.flatnonzero(used):
            self.kfs[m].update(z[m], R=np.diag(sigma[m] ** 2))

    def _state(self) -> tuple[np.ndarray, np.ndarray]:
        x = np.array([kf.x.ravel() for kf in self.kfs])
        return x[:, :3].copy(), x[:, 3:].copy()


class RawMeasurement(_MarkerFilter):
    """No filtering: the measurement (or bridge) itself, held while a marker is missing."""

    def __init__(self, config: FilterConfig) -> None:
        super().__init__(config)
        self.positions = np.zeros((3, 3))

    def _initialise(self, m: int, z: np.ndarray, sigma: np.ndarray) -> None:
        self.positions[m] = z

    def gate(self, t_s: float, measured_m: np.ndarray, detected: np.ndarray) -> np.ndarray:
        """No model, no gate: every detection is used."""
        return np.asarray(detected, bool).copy()

    def _predict(self, dt: float, decay: np.ndarray) -> None:
        pass

    def _predicted(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        return self.positions.copy(), np.zeros((3, 3))

    def _correct(self, t_s: float, z: np.ndarray, sigma: np.ndarray, used: np.ndarray) -> None:
        self.positions[used] = z[used]

    def _state(self) -> tuple[np.ndarray, np.ndarray]:
        return self.positions.copy(), np.zeros((3, 3))


class MarkerBridge(Protocol):
    """What bridges hidden markers with pseudo-measurements (``pose.HandModel.complete``)."""

    def complete(self, t_s: float, z_m: np.ndarray, detected: np.ndarray,
                 palm_normal: np.ndarray | None = None, glove_m: np.ndarray | None = None) -> np.ndarray: ...


@dataclass
class FilteredMarkers:
    """What the glove's filter stage gives the pose stage (``pose.GlovePose``) for one frame
    (capture time ``t_s``): the filter's ``estimate``, the detections the gate ``accepted`` and the
    frame's evidence on the hand's roll and place (``palm_normal``, ``glove_m``: the measurement's)."""

    t_s: float
    estimate: FilterEstimate
    accepted: np.ndarray
    palm_normal: np.ndarray | None
    glove_m: np.ndarray | None


class GloveFilter:
    """The glove's filter stage (§4) in one pass: gate → bridge → filter.

    ``update(t_s, measurement) -> FilteredMarkers``: the innovation gate (:meth:`_MarkerFilter.gate`)
    on the detected markers, then ``bridge`` (the pose stage's hand model, which only the pose stage
    teaches) writes pseudo-measurements of the hidden ones, then the marker filter ``config.kind``
    names updates with both.
    """

    def __init__(self, config: FilterConfig, bridge: MarkerBridge) -> None:
        self.filter = make_filter(config)
        self.bridge = bridge

    def update(self, t_s: float, measurement: MarkerMeasurement) -> FilteredMarkers:
        z = measurement.positions_m.copy()
        accepted = self.filter.gate(t_s, z, measurement.valid)
        bridged = self.bridge.complete(t_s, z, accepted, measurement.palm_normal, measurement.glove_m)
        estimate = self.filter.update(t_s, z, accepted, bridged)
        return FilteredMarkers(t_s, estimate, accepted, measurement.palm_normal, measurement.glove_m)


FILTERS = {"pf": ParticleFilter, "kf": KalmanBaseline, "none": RawMeasurement}


def make_filter(config: FilterConfig) -> _MarkerFilter:
    """The filter ``config.kind`` names (``pf``, ``kf`` or ``none``)."""
    return FILTERS[config.kind](config)
