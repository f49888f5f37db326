"""Adaptive multispace transformation, AMT (paper §5.1).

The hand's *velocity* in the master space (the station's console frame) becomes the velocity
of the robot TCP in the working space, scaled by ``K(d)``, a function of the distance ``d``
between the end effector and the target that the EE camera measures. It is integrated as a
displacement, so that every movement arrives whole: each sample moves the desired TCP pose by
``K`` times the step of the *filtered hand pose*, exactly, whatever the timing of the samples
(the virtual pose's owner integrates it, :mod:`robot_site.mapping.virtual_pose`, and keeps
what the arm has not yet followed, :mod:`robot_site.mapping.lead`):

* the filtered hand pose is the mean of the last ``n − 1`` samples (``n = velocity_window``):
  ``p̄_k = mean(p_{k−n+2} … p_k)``, and its orientation ``R̄_k = exp(mean_i log(R_i R̄_{k−1}ᵀ)) R̄_{k−1}``
  (one Karcher-mean step from the previous mean). A longer mean divides the noise of a jittery
  position estimate by ``n − 1`` (Kinect depth jitter of ~1 mm per frame is ~40 mm/s frame to
  frame, above any sensible tremor dead band), at a delay of ``(n − 2)/2`` frames. Its steps
  ``Δp_k = p̄_k − p̄_{k−1}``, ``Δθ_k = log(R̄_k R̄_{k−1}ᵀ)`` telescope: their sum is the filtered
  pose's whole change, the hand's net motion once it is still. With evenly spaced samples
  ``Δp_k / Δt`` is the windowed velocity ``(p_k − p_{k−n+1}) / (t_k − t_{k−n+1})``;
* the paper's thresholds (§5.1) on the windowed velocity ``v_c = (p_k − p_{k−n+1}) / (t_k − t_{k−n+1})``
  and ``ω_c = log(R_k R_{k−n+1}ᵀ) / (t_k − t_{k−n+1})``: ``|v| < v_min`` → the step is dropped
  (physiological tremor, Kinect jitter), ``|v| > v_max`` → the step is scaled by ``v_max/|v|``
  (tracking jumps), same with ``ω_min, ω_max``;
* rotated into the robot base frame and scaled: ``Δp_EE = K(d) R_bc Δp``, ``Δθ_EE = K_rot(d) R_bc Δθ``,
  handed to the controller as the twist ``Δ/Δt`` over the sample's interval ``Δt`` (it integrates
  exactly ``Δ`` by the next sample).

The paper's K(d) and its constants are lost in the available text. Here ``K`` rises smoothly
and monotonically from a *fine* scale ``K_fine`` at ``d ≤ d_near`` to a *coarse* scale
``K_coarse`` at ``d ≥ d_far`` (quintic smoothstep, C²; K < 1 slows the robot near the target,
K > 1 lets small hand motions cover the cell), and is ``K_neutral`` when ``d`` is unknown
(marker not seen). ``mapping = "direct"`` is a fixed scale 1 for both, still velocity-based
(the same thresholds, integrated the same way); ``mapping = "position"`` is the paper's baseline,
position control (:mod:`robot_site.mapping.position`).

Defaults and why: the scales and distances are the choice of the design study
(``hmi-bench amt-study``, training seeds 100–139, ``docs/amt-study.md``), the best-timed of the
searched K(d) shapes; none of them was as fast as direct mapping under the simulated operator:

* ``d_near = 0.13 m``, ``d_far = 0.20 m``: the EE camera (0.15 m behind the TCP) sees the goal
  marker at 0.12–0.14 m with the TCP at the object and at 0.20–0.25 m at the travel height,
  never further (the earlier ``d_far = 0.45 m`` was never reached);
* ``K_fine = 0.8``, ``K_coarse = K_neutral = 1.25`` (unseen: the camera is at travel height or the
  held block hides the target), ``K_rot`` 0.7 → 1.25, unseen 1.25: gentle. Scales ranging over
  3–8× (fine 0.3–0.5, coarse 2.5) lost the operator in a third of the trials: the gain it has
  learnt from one movement is wrong for the next once d has changed, its corrections overshoot
  and it gives up placing far from the outline;
* ``v_min = 0.01 m/s``: about the RMS velocity of 0.15 mm RMS tremor at 10 Hz (2π·10 Hz·0.15 mm
  = 9.4 mm/s); ``v_max = 2.0 m/s``, against tracking jumps (a marker swap) only: above the peak
  tangential hand speed of unrestrained point-to-point arm movements, 0.5–1.5 m/s (Atkeson &
  Hollerbach 1985), so no reach of a person is clipped (the simulated operator's peak is 1.0
  m/s). ``ω_max = 10 rad/s`` likewise, above a quick turn of the forearm (the simulated
  operator's turns peak near 6 rad/s); ``ω_min = 0.15 rad/s`` about the optical axis (the windowed
  yaw rate of a still glove is ~0.05 rad/s RMS off the image centre);
* ``velocity_window = 6``: a 0.17 s baseline at 30 Hz, shorter than a voluntary correction
  (≥ 0.2 s), so deliberate motion passes and per-frame jitter is averaged;
* dead band per console axis, sized to what the Kinect measures (the station's filtered palm
  position jitters ~0.1 mm in the image plane but ~0.7 mm along the optical axis, its orientation
  ~1° out of the image plane but ~0.1° within it): ``v_min_depth = 0.025 m/s`` along the optical
  axis and ``ω_min_tilt = 0.5 rad/s`` about the image-plane axes, about 2.5× the noise of the
  windowed velocity; so the arm holds still under a still hand. Deliberate motion toward the
  camera passes (a reach is ≥ 0.1 m/s); slow tilts of the tool do not (the pick-and-place task
  keeps the tool vertical);
* ``max_sample_gap_s = 0.15``: a longer gap between samples re-references the hand (no twist from
  a jump across a dropout), matching the site's dropout timeout.

Console → base rotation (default ``shared.geometry.CONSOLE_TO_BASE``): console axes are the
camera's OpenCV axes (x right in the image, y down, z from the camera toward the operator); the
image is matched to the table as seen from above, behind the robot:

    hand up in the image → robot +x (forward),   −y_c → +x_b
    hand left in the image → robot +y (left),     −x_c → +y_b
    hand toward the camera → robot +z (up),       −z_c → +z_b

``R_bc = [[0, −1, 0], [−1, 0, 0], [0, 0, −1]]`` (rows: base axes in console coordinates). Turning
the hand in the image plane turns the tool about the vertical while the glove keeps facing the
camera (with a mapping that needed a turn about the image's vertical axis for the tool's yaw,
the markers would turn edge-on to the camera).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from robot_site.config import AMTConfig
from shared.geometry import matrix_from_quat, matrix_from_rotation_vector, rotation_vector
from shared.messages import HandSample


def _smoothstep(d: float, near: float, far: float) -> float:
    """Quintic smoothstep 6u⁵ − 15u⁴ + 10u³ of u = (d − near)/(far − near) clipped to [0, 1]."""
    u = min(max((d - near) / (far - near), 0.0), 1.0)
    return u * u * u * (u * (6.0 * u - 15.0) + 10.0)


def _scale(distance_m: float | None, fine: float, coarse: float, neutral: float, config: AMTConfig) -> float:
    if config.mapping != "amt":
        return 1.0
    if distance_m is None:
        return neutral
    return fine + (coarse - fine) * _smoothstep(distance_m, config.distance_near_m, config.distance_far_m)


def amt_scale(distance_m: float | None, config: AMTConfig) -> float:
    """Linear scale K(d) (§5.1): fine near the target, coarse far from it, neutral if d is None."""
    return _scale(distance_m, config.scale_fine, config.scale_coarse, config.scale_neutral, config)


def amt_rotation_scale(distance_m: float | None, config: AMTConfig) -> float:
    """Rotational scale K_rot(d): the shape of :func:`amt_scale` with its own constants."""
    return _scale(distance_m, config.rot_scale_fine, config.rot_scale_coarse, config.rot_scale_neutral, config)


def threshold_gain(v: np.ndarray, v_min: np.ndarray, v_max: float) -> float:
    """Paper §5.1, as a factor on the motion: 0 inside the dead band, 1 in between, ``v_max/|v|``
    above ``v_max``.

    The dead band is an ellipsoid with half-axes ``v_min`` (per console axis): the Kinect
    measures in the image plane far better than along its optical axis, so motion along (or
    rotation out of) the image plane has its own, larger threshold.
    """
    speed = float(np.linalg.norm(v))
    if speed == 0.0 or float(np.linalg.norm(v / v_min)) < 1.0:
        return 0.0
    return v_max / speed if speed > v_max else 1.0


@dataclass
class EETwist:
    """The TCP twist one hand sample asks for, held for ``duration_s`` (its sample interval)."""

    linear_m_s: np.ndarray
    angular_rad_s: np.ndarray
    duration_s: float
    scale: float
    rot_scale: float


class AdaptiveMultispaceTransform:
    """``update(sample, distance_m) -> EETwist``, once per hand sample; ``reset()`` re-references."""

    def __init__(self, config: AMTConfig | None = None):
        self.config = config or AMTConfig()
        self.R_bc = np.asarray(self.config.console_to_base, float)
        c = self.config
        # dead-band half-axes along console x, y (image plane) and z (optical axis)
        self._v_min = np.array([c.v_min_m_s, c.v_min_m_s, c.v_min_depth_m_s]) + 1e-12
        self._w_min = np.array([c.w_min_tilt_rad_s, c.w_min_tilt_rad_s, c.w_min_rad_s]) + 1e-12
        #: the last ``velocity_window`` samples: (t_capture_s, position_m, R)
        self._window: deque[tuple[float, np.ndarray, np.ndarray]] = deque(maxlen=self.config.velocity_window)
        #: the filtered hand pose: mean position (m) and mean orientation of the last n − 1 samples
        self._mean_p = np.zeros(3)
        self._mean_R = np.eye(3)

    def reset(self) -> None:
        """Forget the reference samples: the next sample gives a zero twist."""
        self._window.clear()

    def update(self, sample: HandSample, distance_m: float | None) -> EETwist:
        """TCP twist (base frame) that moves the TCP by K times this sample's step of the filtered
        hand pose over the sample's interval (module docstring)."""
        c = self.config
        p = np.asarray(sample.position_m, float)
        R = matrix_from_quat(sample.orientation_wxyz)
        K, K_rot = amt_scale(distance_m, c), amt_rotation_scale(distance_m, c)
        window = self._window
        dt = None if not window else sample.t_capture - window[-1][0]
        if dt is not None and dt <= 0.0:  # duplicate or out of order: keep the reference
            return EETwist(np.zeros(3), np.zeros(3), 0.0, K, K_rot)
        if dt is not None and dt > c.max_sample_gap_s:
            window.clear()
        window.append((sample.t_capture, p, R))
        if len(window) < 2:
            self._mean_p, self._mean_R = p.copy(), R.copy()
            return EETwist(np.zeros(3), np.zeros(3), 0.0, K, K_rot)
        step_p, turn = self._filter_step()
        t_old, p_old, R_old = window[0]
        span = sample.t_capture - t_old
        step_p = step_p * threshold_gain((p - p_old) / span, self._v_min, c.v_max_m_s)
        turn = turn * threshold_gain(rotation_vector(R @ R_old.T) / span, self._w_min, c.w_max_rad_s)
        v = self.R_bc @ step_p / dt
        w = self.R_bc @ turn / dt
        if c.rotation_axes == "vertical":
            w = np.array([0.0, 0.0, w[2]])
        return EETwist(K * v, K_rot * w, dt, K, K_rot)

    def _filter_step(self) -> tuple[np.ndarray, np.ndarray]:
        """Advance the filtered hand pose to the mean of the window's last n − 1 samples; return
        its step: the displacement (m) and the rotation vector ``log(R̄_k R̄_{k−1}ᵀ)`` (rad),
        console frame. The orientation's mean is taken about the previous one (one Karcher-mean
        step), so the steps compose exactly to the filtered pose's whole change."""
        recent = list(self._window)[-(self.config.velocity_window - 1):]
        mean_p = np.mean([s[1] for s in recent], axis=0)
        step_p, self._mean_p = mean_p - self._mean_p, mean_p
        turn = np.mean([rotation_vector(s[2] @ self._mean_R.T) for s in recent], axis=0)
        self._mean_R = matrix_from_rotation_vector(turn) @ self._mean_R
        return step_p, turn
