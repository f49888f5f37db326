"""The Kinect v1 sensor model: what a real Kinect does to the depth and colour of a scene.

The synthetic renderer (:mod:`operator_station.sim.renderer`) draws the scene exactly and hands
it to this model. Every effect below is taken from measurements of the Kinect v1 in the
literature and stays fixed (it is never tuned to make a filter look better):

Depth (IR camera and projector: a structured-light triangulation over a 75 mm baseline)

* **Disparity noise over a correlation window.** The Kinect finds its disparity by
  correlating a window of about 9 × 9 IR pixels against the reference speckle pattern
  (Khoshelham & Elberink 2012, §2; Andersen et al. 2012, §3), so neighbouring depth pixels
  share most of their error. The noise is made in the disparity domain, 90 % of its
  variance a box-filtered (9 × 9) white field and 10 % per pixel, with the axial standard
  deviation σ_z(z) = 1.2 mm + 1.9 mm·(z/1 m − 0.4)² (Nguyen, Izadi & Lovell 2012, eq. 1)
  converted to disparity by σ_d = σ_z·f·b/z². Over a marker blob of a few pixels it does
  not average away.
* **1/8-pixel disparity quantisation.** The raw 11-bit value is disparity in 1/8 pixel
  (Khoshelham & Elberink 2012, eq. 9: a depth step of ≈ 3 mm at 1 m, 7 mm at 1.5 m); depth
  is ``1 / (raw·A + B)`` of the rounded value (``camera.DISPARITY_A/B``).
* **Fixed-pattern disparity distortion.** A smooth, static residual pattern in image
  coordinates that a per-unit calibration reduces but does not remove (Smisek, Jancosek &
  Pajdla 2011, §4, Fig. 7; Herrera, Kannala & Heikkilä 2012): 0.3 raw units (≈ 0.04 px) RMS,
  correlated over ≈ 40 px.
* **Holes:** 1.6 % of pixels at random, surfaces seen at more than 75° from their normal
  (Andersen et al. 2012, §4.3: no reading at grazing angles), and the **IR shadow**: the
  background beside an object that the camera sees but the projector, 75 mm to the side,
  does not light (Khoshelham & Elberink 2012, §2; Mallick, Das & Majumdar 2014, §3.1) — a band
  of ``f·b·(1/z_object − 1/z_background)`` pixels on the side away from the projector (left
  in the image).
* **Flying pixels and edge holes** at depth edges (the glove's outline, the fingers, a
  finger in front of a marker): the correlation window straddles two surfaces, so a pixel
  on the silhouette takes a depth between them (40 %) or none (30 %) (Mallick et al. 2014,
  §3.2; Nguyen et al. 2012: lateral noise ≈ 1 px at the edges).

Timing

* **Colour and depth taken up to half a frame apart.** The two cameras run from their own
  clocks and stamp their own frames (OpenKinect protocol documentation; libfreenect issue
  #681); pairing the newest frame of each leaves them up to half a frame period apart. One
  offset per stream, uniform in ±16.7 ms.
* **Motion blur.** The colour camera's exposure is automatic and cannot be set (Microsoft
  Kinect for Windows SDK; NextStage); indoors it runs at about half the frame period, 16 ms:
  the glove is smeared along its image velocity over that time.

Colour

* Lambertian shading plus the **specular (surface) reflection** of the dichromatic model
  (Shafer 1985): a white highlight that desaturates the glove's and markers' colours when
  the glove is tilted towards the mirror direction of the light: the Fresnel reflectance of a
  dielectric (n ≈ 1.5) at normal incidence, F0 = 0.04, in a normalised Phong lobe of exponent 8
  (a broad, cloth-like lobe), i.e. at most F0·(8 + 2)/2 = 0.2 of a white diffuse surface;
* **lighting changes**: slow drift ±18 %, lights switched every 6–12 s (levels 0.82–1.12),
  colour-temperature drift ±6 %;
* Gaussian sensor noise σ = 4 levels per channel; anti-aliased edges and a 3 × 3 blur (the
  Bayer demosaicing).

Marker misdetections and thumb/index swaps are not injected: they are what the real
detector (:mod:`operator_station.markers`) makes of these images (highlights washing out a
marker, blur merging the tips, flying pixels under a blob, depth a frame-half late at an
edge), and ``hmi-bench tracking`` reports their rates.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from operator_station.camera import DISPARITY_A, DISPARITY_B
from operator_station.config import CameraIntrinsics

# --- depth --------------------------------------------------------------------------------
PROJECTOR_BASELINE_M = 0.075  # Khoshelham & Elberink 2012
SIGMA_Z0_M = 0.0012           # Nguyen, Izadi & Lovell 2012, axial noise
SIGMA_Z2_M = 0.0019
CORRELATION_WINDOW_PX = 9     # Khoshelham & Elberink 2012; Andersen et al. 2012
CORRELATED_VARIANCE = 0.9
PATTERN_SIGMA_RAW = 0.3       # Smisek et al. 2011; Herrera et al. 2012
PATTERN_SCALE_PX = 40
RANDOM_HOLE_LEVEL = 4         # out of 256 → 1.6 % of the pixels
EDGE_HOLE_P = 0.3             # Mallick et al. 2014
FLYING_P = 0.4
GRAZING_COS = math.cos(math.radians(75.0))  # Andersen et al. 2012

# --- timing -------------------------------------------------------------------------------
FRAME_PERIOD_S = 1.0 / 30.0
MAX_DEPTH_OFFSET_S = FRAME_PERIOD_S / 2
EXPOSURE_S = 0.016

# --- colour -------------------------------------------------------------------------------
COLOUR_NOISE_SIGMA = 4.0
FRESNEL_F0 = 0.04
SPECULAR_EXPONENT = 8.0
LIGHT_DIR = np.array([0.3, -0.6, -1.0]) / np.linalg.norm([0.3, -0.6, -1.0])  # towards the light


def axial_sigma_m(z_m):
    """Axial depth noise σ_z (m) at depth z (Nguyen et al. 2012)."""
    return SIGMA_Z0_M + SIGMA_Z2_M * (np.asarray(z_m) - 0.4) ** 2


def shadow_px(z_object_m: float, z_background_m: float, fx: float) -> int:
    """Width (pixels) of the IR shadow beside an edge at ``z_object_m`` over ``z_background_m``."""
    if not (math.isfinite(z_object_m) and math.isfinite(z_background_m)):
        return 0
    gap = 1.0 / max(z_object_m, 0.3) - 1.0 / max(z_background_m, 0.3)
    return int(round(fx * PROJECTOR_BASELINE_M * max(0.0, gap)))


def _smooth_field(rng: np.random.Generator, shape: tuple[int, int], scale_px: int) -> np.ndarray:
    """A unit-variance random field correlated over ``scale_px``."""
    h, w = shape
    small = rng.standard_normal((h // scale_px + 2, w // scale_px + 2)).astype(np.float32)
    field = cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)
    return field / float(np.std(field))


class DepthSensor:
    """The depth camera's noise, quantisation and random holes (module docstring).

    :meth:`measure` takes the exact depth of the scene (m, NaN for the holes the geometry
    makes), equal to ``background_m`` outside ``roi``, and returns what the Kinect reports:
    float32 metres on the 11-bit disparity grid, NaN for no reading.
    """

    def __init__(self, intrinsics: CameraIntrinsics, rng: np.random.Generator, background_m: np.ndarray) -> None:
        h, w = intrinsics.height, intrinsics.width
        self._white = np.empty((h, w), np.float32)
        self._window = np.empty((h, w), np.float32)
        self._holes = np.empty((h, w), np.uint8)
        self._pattern_raw = PATTERN_SIGMA_RAW * _smooth_field(rng, (h, w), PATTERN_SCALE_PX)
        # a box mean of unit white noise over n² pixels has variance 1/n²
        self._window_gain = math.sqrt(CORRELATED_VARIANCE) * CORRELATION_WINDOW_PX
        self._white_gain = math.sqrt(1.0 - CORRELATED_VARIANCE)
        self._background_raw, self._background_sigma_raw = self._raw_and_sigma(background_m)
        self._background_raw += self._pattern_raw

    def _raw_and_sigma(self, z_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Exact raw disparity (1/8 px) of depths, and the noise σ in raw units (dz = |A|·z²·d raw)."""
        z = z_m.astype(np.float32)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / z
            raw = (inv - DISPARITY_B) / DISPARITY_A
            sigma = axial_sigma_m(z) * inv * inv / abs(DISPARITY_A)
        return raw.astype(np.float32), sigma.astype(np.float32)

    def measure(self, depth_m: np.ndarray, roi: tuple[int, int, int, int] | None) -> np.ndarray:
        raw, sigma = self._background_raw.copy(), self._background_sigma_raw.copy()
        if roi is not None:
            x0, y0, x1, y1 = roi
            r, s = self._raw_and_sigma(depth_m[y0:y1, x0:x1])
            raw[y0:y1, x0:x1] = r + self._pattern_raw[y0:y1, x0:x1]
            sigma[y0:y1, x0:x1] = s
        cv2.randn(self._white, 0.0, 1.0)
        cv2.boxFilter(self._white, cv2.CV_32F, (CORRELATION_WINDOW_PX, CORRELATION_WINDOW_PX), dst=self._window,
                      normalize=True, borderType=cv2.BORDER_REFLECT)
        noise = cv2.addWeighted(self._window, self._window_gain, self._white, self._white_gain, 0.0)
        raw += cv2.multiply(sigma, noise)
        np.rint(raw, out=raw)
        raw *= DISPARITY_A
        raw += DISPARITY_B
        zq = np.divide(np.float32(1.0), raw, out=raw)
        cv2.randu(self._holes, 0, 256)
        zq[self._holes < RANDOM_HOLE_LEVEL] = np.nan
        return zq


class ColourSensor:
    """The colour camera's lighting, sensor noise and motion blur (module docstring)."""

    def __init__(self, intrinsics: CameraIntrinsics, rng: np.random.Generator) -> None:
        h, w = intrinsics.height, intrinsics.width
        self._noise = np.empty((h, w * 3), np.float32)
        self._light_steps = np.cumsum(rng.uniform(6.0, 12.0, 600))
        self._light_levels = rng.uniform(0.82, 1.12, 601)
        self._light_phase = rng.uniform(0, 2 * np.pi, 2)

    def lighting(self, t_s: float) -> np.ndarray:
        """Per-channel (B, G, R) gain at time ``t_s``: drift, switched lights, colour temperature."""
        level = self._light_levels[int(np.searchsorted(self._light_steps, t_s))]
        drift = 1.0 + 0.18 * math.sin(2 * math.pi * t_s / 9.0 + self._light_phase[0])
        warm = 0.06 * math.sin(2 * math.pi * t_s / 23.0 + self._light_phase[1])
        return level * drift * np.array([1.0 - warm, 1.0, 1.0 + warm])

    def expose(self, color: np.ndarray, t_s: float) -> None:
        """Lighting gain and sensor noise, in place."""
        gain = self.lighting(t_s)
        color[:] = cv2.transform(color, np.diag(gain).astype(np.float32))
        cv2.randn(self._noise, 0.0, COLOUR_NOISE_SIGMA)
        cv2.add(color, self._noise.reshape(color.shape), dst=color, dtype=cv2.CV_8U)


def reflected_gain(normal: np.ndarray, position_m: np.ndarray) -> tuple[float, float]:
    """(diffuse shading factor, specular highlight 0–1) of a flat patch with unit ``normal``
    at ``position_m`` seen from the camera: Lambert plus a Phong lobe about the half vector
    (dichromatic model, Shafer 1985)."""
    n = np.asarray(normal, dtype=float)
    view = -np.asarray(position_m, dtype=float)
    view /= np.linalg.norm(view)
    half = LIGHT_DIR + view
    half /= np.linalg.norm(half)
    diffuse = 0.55 + 0.45 * max(0.0, float(n @ LIGHT_DIR))
    peak = FRESNEL_F0 * (SPECULAR_EXPONENT + 2.0) / 2.0  # normalised Phong lobe, relative to white Lambert
    specular = peak * max(0.0, float(n @ half)) ** SPECULAR_EXPONENT
    return diffuse, specular


def motion_blur_length_px(velocity_px_s: np.ndarray) -> float:
    """Length (pixels) of the smear of a point moving at ``velocity_px_s`` during one exposure."""
    return float(np.linalg.norm(velocity_px_s)) * EXPOSURE_S


def motion_blur(image: np.ndarray, velocity_px_s: np.ndarray) -> None:
    """Smear ``image`` (in place) along ``velocity_px_s`` over one exposure centred on the
    frame's time (a normalised line kernel)."""
    length = motion_blur_length_px(velocity_px_s)
    if length < 1.0:
        return
    direction = np.asarray(velocity_px_s, dtype=float) / np.linalg.norm(velocity_px_s)
    size = 2 * int(math.ceil(length / 2)) + 3
    kernel = np.zeros((size, size), np.uint8)
    c = (size - 1) / 2
    a, b = c - 0.5 * length * direction, c + 0.5 * length * direction
    cv2.line(kernel, (int(round(a[0] * 16)), int(round(a[1] * 16))), (int(round(b[0] * 16)), int(round(b[1] * 16))),
             255, 1, cv2.LINE_AA, shift=4)
    k = kernel.astype(np.float32)
    image[:] = cv2.filter2D(image, -1, k / k.sum(), borderType=cv2.BORDER_REPLICATE)
