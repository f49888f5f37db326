"""The human side of the simulated operator (:mod:`operator_station.sim.operator`): its
literature-based parameters, the comfortable workspace, movement time, submovements and tremor.

What makes big movements cost a person time (the reason a gain above 1 can save time, paper §6.2):

* the hand stays in a **comfortable workspace** in front of the Kinect (:func:`workspace`): the
  normal working area of the forearm, swept about the elbow with the upper arm relaxed, has a radius
  of 0.36–0.41 m (Farley 1955; Squires 1956; Sanders & McCormick 1993), so the hand moves
  comfortably ±0.20 m across and up/down about the middle of that arc and ±0.15 m in depth (the
  elbow's flexion changes the forearm's reach less than its sweep); the tool's yaw comes from the
  forearm's rotation, comfortable within ±70° of neutral (active pronation and supination 75–85°:
  Boone & Azen 1979). The box lies inside the Kinect v1's field of view, 57° × 43° (Microsoft
  Kinect for Windows specification; Khoshelham & Elberink 2012), at every depth of the box with
  the glove's half-size to spare;
* a **peak hand speed** of 1.0 m/s (peak tangential speeds of unrestrained point-to-point arm
  movements are about 0.5–1.5 m/s from slow to fast: Atkeson & Hollerbach 1985): a submovement
  lasts at least 1.875 · A / v_peak (the minimum-jerk profile's peak speed is 1.875 · A / T);
* **clutching** when a needed movement leaves the workspace: the operator lowers the hand out of the
  camera's view (the station loses the glove, the site HOLDs), brings it back in at a point from
  which the movement fits (centred in the workspace) and corrects from there (the site re-references
  the hand when tracking restarts). Both legs are aiming movements timed like the others (Fitts,
  peak speed) to within ``clutch_width_m``; the hand is rendered out of view for their whole
  duration (the frames while it crosses the image border are not rendered). A movement longer
  than the workspace is done in several strokes (``SimulatedOperator`` decides when).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from operator_station.cameras.truth import GloveState
from operator_station.sim.glove import NEUTRAL_ORIENTATION


@dataclass(frozen=True)
class OperatorParameters:
    """Fixed, literature-based parameters of the simulated operator (same for every method)."""

    #: Visuomotor feedback delay: ~0.2 s from seeing to acting on it (Miall et al. 1993; Jeannerod 1988).
    visual_delay_s: float = 0.20
    #: Fitts' law MT = a + b·log2(A/W + 1) for hand aiming (MacKenzie 1992: a ≈ 0.1 s, b ≈ 0.1–0.2 s/bit).
    fitts_a_s: float = 0.10
    fitts_b_s_per_bit: float = 0.15
    #: Endpoint SD proportional to movement amplitude, signal-dependent noise (Harris & Wolpert 1998;
    #: van Beers et al. 2004 report a few per cent of the distance): 5 %.
    motor_noise_fraction: float = 0.05
    #: Physiological tremor of the outstretched hand, 8–12 Hz, ~0.1 mm RMS (Elble & Koller 1990).
    tremor_rms_m: float = 1.0e-4
    tremor_band_hz: tuple[float, float] = (8.0, 12.0)
    #: Relative judgement of lengths and angles on a display: Weber fraction ~3 % (Teghtsoonian 1971),
    #: with an absolute floor set by vernier-like acuity at the video's resolution.
    perception_fraction: float = 0.03
    perception_floor_m: float = 3.0e-4
    perception_floor_rad: float = math.radians(0.3)
    #: Thumb–index aperture of an open hand and of a pinch, and the time to close or open it
    #: (grasp closure ~0.3 s: Jeannerod 1984).
    aperture_open_m: float = 0.09
    aperture_closed_m: float = 0.015
    pinch_time_s: float = 0.3
    #: Task instructions (the same for both methods): precision asked for when aligning the block
    #: with the outline, coarse tolerance while travelling, and patience.
    place_tolerance_m: float = 1.0e-3
    place_tolerance_rad: float = math.radians(0.5)
    grasp_tolerance_m: float = 2.0e-3
    grasp_tolerance_rad: float = math.radians(1.0)
    travel_tolerance_m: float = 6.0e-3
    travel_tolerance_rad: float = math.radians(3.0)
    max_corrections_per_phase: int = 12
    #: The operator corrects only once the robot looks still (it is watched moving on the video,
    #: the claws closing or opening too), its speed judged over ``motion_integration_s``: vision
    #: integrates velocity over about 0.1–0.3 s (McKee & Welch 1985; Snowden & Braddick 1991), so sub-millimetre jitter of the
    #: robot does not look like motion while a drift does.
    settle_speed_m_s: float = 0.005
    settle_rate_rad_s: float = math.radians(2.0)
    motion_integration_s: float = 0.2
    #: Heights of the task, m: clearance above objects while travelling, above the table when placing.
    clearance_m: float = 0.06
    place_clearance_m: float = 0.002
    #: Comfortable hand workspace about HOME, console half-extents (x across, y up/down, z depth), m:
    #: the forearm's normal working area, radius 0.36–0.41 m (Farley 1955; Squires 1956).
    workspace_half_m: tuple[float, float, float] = (0.20, 0.20, 0.15)
    #: Comfortable forearm rotation (tool yaw) about neutral: ±70° (active range 75–85°, Boone & Azen 1979).
    workspace_half_yaw_rad: float = math.radians(70.0)
    #: Kinect v1 field of view, horizontal × vertical (Microsoft specification; Khoshelham & Elberink 2012).
    camera_fov_deg: tuple[float, float] = (57.0, 43.0)
    #: Peak tangential hand speed of point-to-point arm movements (Atkeson & Hollerbach 1985).
    peak_hand_speed_m_s: float = 1.0
    #: Clutching: the hand is lowered this far below the field of view's lower edge, and returns to
    #: within this distance of its new start (the aiming width of both legs).
    clutch_below_view_m: float = 0.15
    clutch_width_m: float = 0.05


@dataclass
class Submovement:
    """One aiming movement of the hand (console frame, m; yaw, rad) from ``t0_s`` for ``duration_s``."""

    t0_s: float
    duration_s: float
    start_m: np.ndarray
    delta_m: np.ndarray  # intended + motor noise, console frame
    start_yaw_rad: float
    delta_yaw_rad: float

    def progress(self, t_s: float) -> float:
        """Minimum-jerk profile s(τ) = 10τ³ − 15τ⁴ + 6τ⁵ (Flash & Hogan 1985)."""
        tau = min(max((t_s - self.t0_s) / self.duration_s, 0.0), 1.0)
        return tau**3 * (10.0 - 15.0 * tau + 6.0 * tau * tau)


#: Where the operator's hand starts, console frame: 1.1 m in front of the Kinect, centred, fingers
#: up, the glove's marked face towards the camera, hand open.
HOME = GloveState(palm_position_m=np.array([0.0, 0.0, 1.1]), orientation=NEUTRAL_ORIENTATION, aperture_m=0.09)

#: Half-size of the glove with its forearm in the image plane (m): the margin kept inside the view.
GLOVE_HALF_SIZE_M = 0.12


def workspace(home: GloveState, params: OperatorParameters) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper corners (x, y, z, yaw; console frame, m and rad) of the comfortable workspace.

    Raises ``ValueError`` if the box does not fit inside the camera's field of view (glove included).
    """
    half = np.array([*params.workspace_half_m, params.workspace_half_yaw_rad])
    centre = np.array([*np.asarray(home.palm_position_m, dtype=float), 0.0])
    lo, hi = centre - half, centre + half
    tan_half = np.tan(np.radians(params.camera_fov_deg) / 2)
    if np.any(np.maximum(np.abs(lo[:2]), np.abs(hi[:2])) + GLOVE_HALF_SIZE_M > lo[2] * tan_half):
        raise ValueError("the operator's workspace leaves the camera's field of view")
    return lo, hi


def fitts_duration_s(amplitude_m: float, width_m: float, params: OperatorParameters, rot_bits: float = 0.0) -> float:
    """Movement time: Fitts' law (Shannon form) for the harder of translation and rotation,
    and at least the time the peak hand speed allows (1.875 A / v_peak, minimum jerk)."""
    bits = max(math.log2(amplitude_m / width_m + 1.0), rot_bits)
    return max(params.fitts_a_s + params.fitts_b_s_per_bit * bits, 1.875 * amplitude_m / params.peak_hand_speed_m_s)


class Tremor:
    """Physiological tremor: band-limited noise (8–12 Hz) of a given RMS per axis.

    A sum of sinusoids at random frequencies inside the band with random phases: a stationary,
    band-limited signal whose RMS is set exactly.
    """

    N = 8

    def __init__(self, params: OperatorParameters, rng: np.random.Generator):
        lo, hi = params.tremor_band_hz
        self.freq_hz = rng.uniform(lo, hi, size=(3, self.N))
        self.phase = rng.uniform(0, 2 * np.pi, size=(3, self.N))
        # RMS of a sum of N unit sinusoids is sqrt(N/2).
        self.amp_m = params.tremor_rms_m / math.sqrt(self.N / 2)

    def __call__(self, t_s: float) -> np.ndarray:
        return self.amp_m * np.sin(2 * np.pi * self.freq_hz * t_s + self.phase).sum(axis=1)
