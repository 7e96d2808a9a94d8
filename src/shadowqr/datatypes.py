"""Data passed between the pipeline stages.

Every stage is a function ``inputs + config -> output`` over these frozen types. Arrays carry
their shape, dtype and unit in the field docstrings; lengths are millimetres throughout.

Grid conventions (used by every stage):

* The code is read from outside, looking along ``-normal``. ``u`` points right, ``v`` points
  down, so ``u x v = -normal``.
* Arrays indexed ``[row, col]`` follow the code as read: ``row`` grows along ``v``, ``col``
  along ``u``. Module ``(r, c)`` of the full symbol (quiet zone included) covers
  ``x in [c*m - S/2, (c+1)*m - S/2]``, ``y in [r*m - S/2, (r+1)*m - S/2]`` in frame coordinates,
  with ``m`` the module size and ``S = m * total_modules``.
* A point with frame coordinates ``(x, y, h)`` is ``origin + x*u + y*v + h*normal``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# -- QR stage -------------------------------------------------------------------------------


@dataclass(frozen=True)
class ModuleGrid:
    """A QR symbol as modules, with what later stages must know about each one.

    All ``(n, n)`` arrays cover the symbol only (no quiet zone); ``n = 17 + 4 * version``.
    """

    dark: np.ndarray
    """(n, n) bool: True for a dark (black) module, as segno placed it (mask applied)."""
    function: np.ndarray
    """(n, n) bool: finder, separator, timing, alignment, format, version info, dark module."""
    codeword_index: np.ndarray
    """(n, n) int32: index into the interleaved codeword sequence of the data module, -1 for
    function modules and the remainder bits."""
    bit_index: np.ndarray
    """(n, n) int8: bit of that codeword (7 = most significant), -1 where ``codeword_index`` is."""
    block_index: np.ndarray
    """(n, n) int32: Reed-Solomon block the module's codeword belongs to, -1 where none."""
    block_ec_codewords: np.ndarray
    """(b,) int32: error-correction codewords per block."""
    block_data_codewords: np.ndarray
    """(b,) int32: data codewords per block."""
    version: int
    ecc: str
    """'L', 'M', 'Q' or 'H'."""
    mask: int
    payload: str
    quiet_zone: int = 4

    @property
    def size(self) -> int:
        """Modules per side of the symbol, without quiet zone."""
        return int(self.dark.shape[0])

    @property
    def total_modules(self) -> int:
        """Modules per side including the quiet zone on both sides."""
        return self.size + 2 * self.quiet_zone

    @property
    def block_capacity(self) -> np.ndarray:
        """(b,) int32: codeword errors each block can correct, floor(ec / 2)."""
        return self.block_ec_codewords // 2

    def padded_dark(self) -> np.ndarray:
        """(N, N) bool dark matrix with the (light) quiet zone around it, N = total_modules."""
        q = self.quiet_zone
        return np.pad(self.dark, q, constant_values=False)

    def padded_function(self) -> np.ndarray:
        """(N, N) bool function mask; the quiet zone counts as function (never flipped)."""
        q = self.quiet_zone
        return np.pad(self.function, q, constant_values=True)


# -- placement ------------------------------------------------------------------------------


@dataclass(frozen=True)
class Frame:
    """Where the code sits on the surface and how it is oriented (mesh coordinates, mm)."""

    origin: np.ndarray
    """(3,) float64: centre of the code on the original surface."""
    normal: np.ndarray
    """(3,) float64 unit: outward projection direction N; the scanner looks along -N."""
    u: np.ndarray
    """(3,) float64 unit: code columns, left -> right as read."""
    v: np.ndarray
    """(3,) float64 unit: code rows, top -> bottom as read; u x v = -normal."""

    def to_frame(self, points: np.ndarray) -> np.ndarray:
        """(k, 3) mesh coordinates -> (k, 3) frame coordinates (x, y, h)."""
        d = np.asarray(points, dtype=np.float64) - self.origin
        return np.stack([d @ self.u, d @ self.v, d @ self.normal], axis=-1)

    def direction_in_frame(self, direction: np.ndarray) -> np.ndarray:
        """(3,) mesh-coordinate direction -> (3,) its (u, v, normal) components."""
        d = np.asarray(direction, dtype=np.float64)
        return np.array([d @ self.u, d @ self.v, d @ self.normal])

    def to_mesh(self, xyh: np.ndarray) -> np.ndarray:
        """(k, 3) frame coordinates (x, y, h) -> (k, 3) mesh coordinates."""
        xyh = np.asarray(xyh, dtype=np.float64)
        return (self.origin + xyh[..., 0:1] * self.u + xyh[..., 1:2] * self.v
                + xyh[..., 2:3] * self.normal)


@dataclass(frozen=True)
class Light:
    """A directional light, given relative to a frame."""

    direction: np.ndarray
    """(3,) float64 unit, mesh coordinates: from the surface toward the light."""
    elevation_deg: float
    """Angle between the light and the frame's tangent plane."""
    azimuth_deg: float
    """In-plane angle, counter-clockwise as seen from outside, 0 = along the reference right
    axis, 90 = along the reference up axis (see ``orient.reference_axes``)."""
    min_elevation_deg: float = float("nan")
    """Smallest elevation at which every white module of the uncarved region is lit."""
    candidates: tuple = ()
    """(azimuth, minimal elevation) pairs the azimuth search judged (empty when given)."""

    @property
    def margin_deg(self) -> float:
        """How far the design elevation lies above the minimal one."""
        return float(self.elevation_deg - self.min_elevation_deg)

    def in_frame(self, frame: Frame) -> np.ndarray:
        """(3,) the direction in ``frame``'s coordinates (u, v, normal)."""
        return frame.direction_in_frame(self.direction)


@dataclass(frozen=True)
class Heightfield:
    """The region (code + quiet zone) resampled as heights along N on two lattices.

    ``sample_*`` is the uniform shading grid (``s x s`` sample centres a module), used by the
    light simulation and readability checks. ``vertex_*`` is the mesh lattice: each module has
    its own ``(s+1) x (s+1)`` vertices inset by ``wall_mm / 2`` from its edges, so neighbouring
    modules at different depths meet in a near-vertical wall ``wall_mm`` wide.
    """

    module_size_mm: float
    samples_per_module: int
    total_modules: int
    sample_x_mm: np.ndarray
    """(W,) float64: frame x of sample columns, W = total_modules * s."""
    sample_y_mm: np.ndarray
    """(H,) float64: frame y of sample rows, H = W."""
    heights_mm: np.ndarray
    """(H, W) float64: original surface height along N at the sample centres."""
    vertex_x_mm: np.ndarray
    """(Wv,) float64: frame x of lattice columns, Wv = total_modules * (s + 1)."""
    vertex_y_mm: np.ndarray
    """(Hv,) float64."""
    vertex_heights_mm: np.ndarray
    """(Hv, Wv) float64: original surface height at the lattice vertices."""
    wall_mm: float
    patch_faces: np.ndarray
    """(f,) int64: indices of the input mesh faces the region replaces."""

    @property
    def sample_spacing_mm(self) -> float:
        return self.module_size_mm / self.samples_per_module

    @property
    def half_size_mm(self) -> float:
        return 0.5 * self.module_size_mm * self.total_modules


# -- light simulation -----------------------------------------------------------------------


@dataclass(frozen=True)
class ShadeConfig:
    """Light model parameters (paper eq. 1-4)."""

    albedo: float = 0.36
    """rho, the printed material's albedo."""
    ambient_lux: float = 32.6
    """I_a."""
    directional_lux: float = 1227.6
    """I_d."""
    gamma: float = 1.0 / 2.2
    """Tone-mapping exponent of eq. 4."""
    ao_directions: int = 16
    """Azimuths sampled for ambient occlusion."""
    ao_radius_modules: float = 3.0
    """How far ambient-occlusion horizons are searched, in modules."""
    wall_bounce: bool = True
    """Add one diffuse bounce off lit module walls to the directional term (the inner
    reflections of §5.4 that brighten a black module in front of a raised occluder)."""
    bounce_reach_modules: float = 1.5
    """How far in front of a lit wall its bounce is gathered, in modules."""


@dataclass(frozen=True)
class Images:
    """Simulated grey images over the sample grid, values in [0, 1] (after eq. 4)."""

    U: np.ndarray
    """(H, W) float64: original surface under ambient light."""
    Qa: np.ndarray
    """(H, W) float64: carved surface under ambient light (I_d = 0)."""
    Qad: np.ndarray
    """(H, W) float64: carved surface under ambient + directional light."""
    ambient_occlusion: np.ndarray
    """(H, W) float64: O_a of the carved surface, eq. 1."""
    directional: np.ndarray
    """(H, W) float64: O_d of the carved surface, eq. 2."""


# -- carving --------------------------------------------------------------------------------


@dataclass(frozen=True)
class CarvePlan:
    """What to carve: the (possibly flipped) module colours and one carving rate a subregion."""

    dark: np.ndarray
    """(N, N) bool over the full symbol with quiet zone: the colours to carve."""
    rates: np.ndarray
    """(N, N) float64: carving rate t in [0, 1] of the subregion whose white occluder is this
    module (eq. 8); 0 = pure inward carving (the paper's initial carving). Unused for dark
    modules."""
    light_axis: int
    """Which way the light comes from in the code's frame: 0 = from the top (-v), 1 = from the
    right (+u), 2 = from the bottom (+v), 3 = from the left (-u)."""
    shadow_margin_mm: float
    """Delta of §4.1: how far below the shadow line black samples are carved."""
    tilts: np.ndarray | None = None
    """(N, N) float64 or None: extra slope (mm per mm, along the light axis, rising away from
    the light, pivoting on the module's centre) given to white modules by the brightness
    compensation of §5.4."""
    azimuth_tolerance_deg: float = 0.0
    """Black samples of ``turned_light_modules`` also stay in shadow for lights turned this
    far about the normal either way (a hand-held lamp's aim): they are carved below the rays of
    the turned lights too."""
    turned_light_modules: np.ndarray | None = None
    """(N, N) bool or None (all): the modules carved for the turned lights. The finder
    patterns must be (no error correction covers them); data modules are left to the error
    correction, which the judge checks at the turned lights."""


@dataclass(frozen=True)
class Carving:
    """The carved heights on both lattices."""

    sample_heights_mm: np.ndarray
    """(H, W) float64."""
    vertex_heights_mm: np.ndarray
    """(Hv, Wv) float64."""

    def displacement(self, field: Heightfield) -> np.ndarray:
        """(H, W) float64: carved minus original height at the sample centres (+ = outward)."""
        return self.sample_heights_mm - field.heights_mm


# -- checks ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class Readability:
    """The readability checks of §5.1 on one simulated image."""

    symbol_contrast: float
    """phi = a - b, means of the 10 % lightest and darkest samples."""
    threshold: float
    """psi = (a + b) / 2."""
    sampled_dark: np.ndarray
    """(n, n) bool: module centres binarised at psi (symbol only)."""
    module_errors: int
    """Modules whose binarised colour differs from the intended one."""
    finder_errors: int
    """Finder-pattern modules on the wrong side of their local threshold (no error correction
    protects those; see :func:`shadowqr.simulate.readability.finder_pattern_errors`)."""
    block_errors: np.ndarray
    """(b,) int32: codewords in error per Reed-Solomon block."""
    rs_decoded: bool
    """Every block corrected by the Reed-Solomon decoder."""
    decoded_text: str | None
    """What zxing-cpp read from the image, None if nothing."""
    decoded: bool
    """decoded_text equals the payload."""


@dataclass
class EmbedResult:
    """What ``shadowqr.embed`` returns."""

    mesh: object
    """trimesh.Trimesh: the carved mesh."""
    report: dict
    """The report, as written to report.json."""
    images: dict = field(default_factory=dict)
    """name -> (H, W) float64 array: 'U', 'Qa', 'Qad', 'depth' (displacement in mm)."""
    model: object = None
    """The prepared Model of the input (``shadowqr.surface.model.Model``): what was carved
    into, for verification and previews without loading the file again."""


def canonical(array: np.ndarray, light_axis: int) -> np.ndarray:
    """Rotate a (row, col) array so that the light comes from row 0 (``CarvePlan.light_axis``)."""
    return np.rot90(array, light_axis)


def uncanonical(array: np.ndarray, light_axis: int) -> np.ndarray:
    """Inverse of ``canonical``."""
    return np.rot90(array, -light_axis)
