"""Physically based renders of the final triangle mesh with Mitsuba 3 (the independent check).

Every render is an ``(H, W)`` float64 array of linear radiance: rows along the code's ``v``,
columns along ``u`` (the code as read from outside, unmirrored). Ambient and directional light
are separate passes. The scene, the light units and the variant choice are described in
docs/method/verification.md.
"""
from __future__ import annotations

import copy
import math
import os
import subprocess
import sys
from dataclasses import dataclass, replace

import numpy as np

__all__ = [
    "RenderSettings",
    "Renderer",
    "render",
    "select_variant",
    "set_variant",
    "rotate_light",
    "frame_from_report",
    "camera_axes",
    "surface_of",
    "bsdf_dict",
    "DEFAULT_SURFACE",
]

_REC709 = np.array([0.2126, 0.7152, 0.0722])
_SUPPORTED = ("llvm_ad_rgb", "scalar_rgb", "llvm_ad_mono", "scalar_mono")
_PREFERRED = ("llvm_ad_rgb", "scalar_rgb")

# The variant chosen for this process. Mitsuba's variant is process-global, so the choice is too.
_variant_choice: str | None = None

_PROBE = r"""
import sys
import numpy as np
import mitsuba as mi
mi.set_variant(sys.argv[1])
scene = mi.load_dict({
    "type": "scene",
    "integrator": {"type": "path", "max_depth": 4},
    "shape": {"type": "rectangle",
              "to_world": mi.ScalarTransform4f().translate([0, 0, 5])},
    "sensor": {"type": "orthographic",
               "film": {"type": "hdrfilm", "width": 8, "height": 8}},
    "sun": {"type": "directional", "direction": [0.3, 0.2, 1.0]},
    "env": {"type": "constant"},
})
image = np.array(mi.render(scene, spp=4, seed=1))
assert np.all(np.isfinite(image))
print("shadowqr-probe-ok")
"""


@dataclass(frozen=True)
class RenderSettings:
    """How a verification render is set up (units: mm, pixels, samples)."""

    px_per_module: float = 8.0
    """Image resolution across one module."""
    margin_modules: float = 1.0
    """Extra border beyond the quiet zone, in modules, on each side."""
    spp: int = 64
    """Samples per pixel (per emitter: ambient and directional are rendered separately)."""
    max_depth: int = 5
    """Path length; 2 = direct light only, each extra unit one diffuse inter-reflection."""
    albedo: float | None = None
    """An albedo override: a matte surface of this rho. None = the report's ``material``
    (diffuse, or roughplastic for a glossy one); 0.36 matte for a report without one."""
    ambient_radiance: float = 32.6
    """Radiance of the constant environment = the paper's I_a (eq. 3; see
    docs/method/verification.md)."""
    directional_irradiance: float = 1227.6
    """Irradiance of the directional light = the paper's I_d."""
    projection: str = "orthographic"
    """'orthographic' or 'perspective'."""
    tilt_deg: float = 0.0
    """Perspective only: camera rotation off the normal, toward ``tilt_heading_deg``."""
    tilt_heading_deg: float = 90.0
    """Perspective only: the in-plane direction a positive tilt moves the camera toward,
    degrees from the frame's +u toward +v (90 = +v, the code's bottom edge: a rotation about
    u)."""
    distance_mm: float | None = None
    """Perspective only: camera distance from the origin; None = 4 x the viewed side."""

    def __post_init__(self):
        if self.px_per_module <= 0:
            raise ValueError(f"px_per_module must be positive, got {self.px_per_module}")
        if self.spp < 1:
            raise ValueError(f"spp must be >= 1, got {self.spp}")
        if self.max_depth < 2:
            raise ValueError(f"max_depth must be >= 2, got {self.max_depth}")
        if self.projection not in ("orthographic", "perspective"):
            raise ValueError(f"projection must be 'orthographic' or 'perspective', "
                             f"got {self.projection!r}")
        if not abs(self.tilt_deg) < 89.0:
            raise ValueError(f"tilt_deg must be within (-89, 89), got {self.tilt_deg}")
        if self.distance_mm is not None and not self.distance_mm > 0.0:
            raise ValueError(f"distance_mm must be positive, got {self.distance_mm}")


# -- Mitsuba variant ------------------------------------------------------------------------


def mitsuba_missing() -> str | None:
    """Why Mitsuba 3 cannot be used here (the optional ``verify`` extra), or None."""
    try:
        import mitsuba  # noqa: F401
    except ImportError:
        return ("the physically based check needs Mitsuba 3, which is not installed: "
                "run 'make verify' in a checkout (the locked set), or pip install "
                "'shadowqr[verify]'")
    return None


def require_mitsuba() -> None:
    """MissingDependencyError (one line naming the install command) without Mitsuba."""
    from ..errors import MissingDependencyError

    why = mitsuba_missing()
    if why is not None:
        raise MissingDependencyError(why)


def _probe(variant: str, timeout_s: float = 180.0) -> bool:
    try:
        done = subprocess.run([sys.executable, "-c", _PROBE, variant], capture_output=True,
                              text=True, timeout=timeout_s)
    except (OSError, subprocess.SubprocessError):
        return False
    return done.returncode == 0 and "shadowqr-probe-ok" in done.stdout


def set_variant(name: str) -> str:
    """Use this Mitsuba variant for every render in this process (call before other use)."""
    global _variant_choice
    if name not in _SUPPORTED:
        raise ValueError(f"unsupported Mitsuba variant {name!r}; use one of {_SUPPORTED}")
    require_mitsuba()
    import mitsuba as mi

    mi.set_variant(name)
    _variant_choice = name
    return name


def select_variant() -> str:
    """The variant renders use: chosen once per process, then cached.

    Order: an earlier :func:`set_variant`; ``$SHADOWQR_MITSUBA_VARIANT``; a supported variant
    someone already set in this process; ``llvm_ad_rgb`` if a subprocess render with it works;
    ``scalar_rgb``.
    """
    if _variant_choice is not None:
        return _variant_choice
    require_mitsuba()
    wanted = os.environ.get("SHADOWQR_MITSUBA_VARIANT")
    if wanted:
        return set_variant(wanted)
    if "mitsuba" in sys.modules:
        current = sys.modules["mitsuba"].variant()
        if current in _SUPPORTED:
            return set_variant(current)
    for name in _PREFERRED[:-1]:
        if _probe(name):
            return set_variant(name)
    return set_variant(_PREFERRED[-1])


def _mitsuba():
    select_variant()
    import mitsuba as mi

    return mi


# -- geometry helpers -----------------------------------------------------------------------


def _unit(vector, name: str) -> np.ndarray:
    a = np.asarray(vector, dtype=np.float64).reshape(3)
    n = float(np.linalg.norm(a))
    if not np.isfinite(n) or n < 1e-12:
        raise ValueError(f"{name} must be a non-zero finite 3-vector, got {vector}")
    return a / n


@dataclass(frozen=True)
class _View:
    origin: np.ndarray
    normal: np.ndarray
    u: np.ndarray
    v: np.ndarray
    light: np.ndarray
    elevation_deg: float
    azimuth_deg: float
    module_size_mm: float
    total_modules: int


def frame_from_report(report: dict) -> _View:
    """Frame, light and code size from a report dict (the report.json contract)."""
    try:
        frame, light, qr = report["frame"], report["light"], report["qr"]
        origin = np.asarray(frame["origin"], dtype=np.float64).reshape(3)
        normal = _unit(frame["normal"], "frame.normal")
        u = _unit(frame["u"], "frame.u")
        v = _unit(frame["v"], "frame.v")
        direction = _unit(light["direction"], "light.direction")
        quiet = int(qr.get("quiet_zone_modules", 4))
        total = int(qr["modules"]) + 2 * quiet
        module = float(qr["module_size_mm"])
    except KeyError as missing:
        raise ValueError(f"report lacks key {missing} (needs frame, light, qr)") from None
    # Re-orthogonalise: u exactly in the tangent plane, v = u x N so that u x v = -N.
    u = _unit(u - (u @ normal) * normal, "frame.u")
    v_ortho = np.cross(u, normal)
    if v_ortho @ v < 0:
        raise ValueError("frame axes must satisfy u x v = -normal (u right, v down as read)")
    elevation = math.degrees(math.asin(float(np.clip(direction @ normal, -1, 1))))
    return _View(origin=origin, normal=normal, u=u, v=v_ortho, light=direction,
                 elevation_deg=float(light.get("elevation_deg", elevation)),
                 azimuth_deg=float(light.get("azimuth_deg", float("nan"))),
                 module_size_mm=module, total_modules=total)


def _rotate(vector: np.ndarray, axis: np.ndarray, angle_rad: float) -> np.ndarray:
    """Rodrigues: right-handed rotation of ``vector`` about the unit ``axis``."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return vector * c + np.cross(axis, vector) * s + axis * (axis @ vector) * (1.0 - c)


def rotate_light(direction, normal, elevation_offset_deg: float = 0.0,
                 azimuth_offset_deg: float = 0.0, reference_u=None) -> np.ndarray:
    """Light direction with its elevation and azimuth changed (both relative to ``normal``).

    The azimuth offset rotates the direction about the normal (counter-clockwise as seen from
    outside); the elevation offset tilts it toward the normal (+) or away from it (-), keeping
    its azimuth. A light along the normal has no azimuth: ``reference_u`` (tangent) is used.

    Returns (3,) float64 unit vector from the surface toward the light.
    """
    d = _unit(direction, "light direction")
    n = _unit(normal, "normal")
    tangent = d - (d @ n) * n
    if np.linalg.norm(tangent) < 1e-9:
        if reference_u is None:
            reference_u = np.eye(3)[int(np.argmin(np.abs(n)))]
        tangent = np.asarray(reference_u, dtype=np.float64)
        tangent = tangent - (tangent @ n) * n
    tangent = _unit(tangent, "light tangent")
    elevation = math.asin(float(np.clip(d @ n, -1.0, 1.0)))
    tangent = _rotate(tangent, n, math.radians(azimuth_offset_deg))
    elevation += math.radians(elevation_offset_deg)
    return _unit(math.cos(elevation) * tangent + math.sin(elevation) * n, "light direction")


def camera_axes(view: _View, settings: RenderSettings
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(right, down, back): the perspective camera's image axes and the direction from the
    frame origin to its eye, in mesh axes. The frame's u, v and normal, rotated by
    ``tilt_deg`` about the in-plane axis normal x heading, so that the eye moves toward
    ``tilt_heading_deg``; untilted they are u, v, normal."""
    heading = math.radians(settings.tilt_heading_deg)
    toward = math.cos(heading) * view.u + math.sin(heading) * view.v
    axis = np.cross(view.normal, toward)
    tilt = math.radians(settings.tilt_deg)
    right, down, back = (_rotate(a, axis, tilt) for a in (view.u, view.v, view.normal))
    return right, down, back


# -- the printed surface ----------------------------------------------------------------------

#: The surface of a report without a ``material`` block: the paper's matte grey resin.
DEFAULT_SURFACE = {"name": "resin-grey", "albedo": 0.36, "roughness": None, "ior": 1.5}


def surface_of(report: dict, settings: RenderSettings | None = None) -> dict:
    """``{name, albedo, roughness, ior}`` the mesh is rendered in: the report's ``material``
    (``DEFAULT_SURFACE`` without one), or a matte surface of ``settings.albedo`` if set."""
    if settings is not None and settings.albedo is not None:
        return {"name": f"albedo-{settings.albedo:g}", "albedo": float(settings.albedo),
                "roughness": None, "ior": 1.5}
    block = report.get("material") or DEFAULT_SURFACE
    try:
        albedo = float(block["albedo"])
        roughness = block.get("roughness")
        roughness = None if roughness is None else float(roughness)
        ior = float(block.get("ior", 1.5))
    except (KeyError, TypeError, ValueError):
        raise ValueError(f"report's material block is not usable: {block!r}") from None
    if not (0.0 < albedo < 1.0 and ior > 1.0) or (roughness is not None and roughness <= 0):
        raise ValueError(f"report's material block is out of range: {block!r}")
    return {"name": str(block.get("name", "")), "albedo": albedo, "roughness": roughness,
            "ior": ior}


def bsdf_dict(surface: dict) -> dict:
    """The Mitsuba BSDF of a :func:`surface_of` dict: ``diffuse`` for a matte surface,
    ``roughplastic`` (GGX, the coat's IOR over air) for a glossy one."""
    reflectance = {"type": "rgb", "value": [float(surface["albedo"])] * 3}
    if surface.get("roughness") is None:
        return {"type": "diffuse", "reflectance": reflectance}
    return {"type": "roughplastic", "distribution": "ggx", "alpha": float(surface["roughness"]),
            "int_ior": float(surface["ior"]), "ext_ior": 1.0,
            "diffuse_reflectance": reflectance}


# -- renderer -------------------------------------------------------------------------------


def _arrays(mesh) -> tuple[np.ndarray, np.ndarray]:
    if isinstance(mesh, tuple) and len(mesh) == 2:
        vertices, faces = mesh
    else:
        vertices, faces = mesh.vertices, mesh.faces
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError("mesh must have (n, 3) vertices and (f, 3) triangle faces")
    if len(faces) == 0:
        raise ValueError("mesh has no faces")
    if not np.all(np.isfinite(vertices)):
        raise ValueError("mesh vertices contain NaN or infinity")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise ValueError("mesh faces index vertices that do not exist")
    return vertices, faces.astype(np.uint32)


class Renderer:
    """A mesh loaded into Mitsuba once, rendered under several lights.

    Parameters
    ----------
    mesh : trimesh.Trimesh or (vertices (n, 3) float, faces (f, 3) int) in mesh coordinates (mm)
    report : dict with ``frame``, ``light`` and ``qr`` as in report.json
    settings : :class:`RenderSettings`
    """

    def __init__(self, mesh, report: dict, settings: RenderSettings = RenderSettings()):
        self.settings = settings
        self.view = frame_from_report(report)
        self.variant = select_variant()
        mi = _mitsuba()
        vertices, faces = _arrays(mesh)
        # Work relative to the frame origin: Mitsuba is single precision.
        local = (vertices - self.view.origin).astype(np.float32)
        heights = local.astype(np.float64) @ self.view.normal
        self._height_range = (float(heights.min()), float(heights.max()))
        self._extent = float(np.linalg.norm(local.max(axis=0) - local.min(axis=0)))
        props = mi.Properties()
        self.material = surface_of(report, settings)
        props["bsdf"] = mi.load_dict(bsdf_dict(self.material))
        shape = mi.Mesh("shadowqr_mesh", len(local), len(faces), props=props,
                        has_vertex_normals=False)
        params = mi.traverse(shape)
        params["vertex_positions"] = type(params["vertex_positions"])(local.ravel())
        params["faces"] = type(params["faces"])(faces.ravel())
        params.update()
        self._shape = shape
        self.face_count = int(len(faces))

    def with_settings(self, settings: RenderSettings) -> "Renderer":
        """The same mesh under other settings (the loaded mesh is shared, not loaded again)."""
        other = copy.copy(self)
        other.settings = settings
        return other

    # -- geometry of the view --

    @property
    def view_side_mm(self) -> float:
        """Side of the square the orthographic camera sees (code + quiet zone + margins)."""
        v = self.view
        return (v.total_modules + 2.0 * self.settings.margin_modules) * v.module_size_mm

    @property
    def resolution_px(self) -> int:
        v = self.view
        modules = v.total_modules + 2.0 * self.settings.margin_modules
        return max(8, int(round(modules * self.settings.px_per_module)))

    def code_box_px(self) -> tuple[int, int, int, int]:
        """(row0, row1, col0, col1) pixel box of the symbol with quiet zone (orthographic)."""
        res = self.resolution_px
        scale = res / self.view_side_mm
        border = self.settings.margin_modules * self.view.module_size_mm * scale
        a, b = int(round(border)), int(round(res - border))
        return a, b, a, b

    @property
    def distance_mm(self) -> float:
        """Perspective only: the eye's distance from the frame origin."""
        s = self.settings
        return s.distance_mm if s.distance_mm is not None else 4.0 * self.view_side_mm

    def light_direction(self, elevation_offset_deg: float = 0.0,
                        azimuth_offset_deg: float = 0.0) -> np.ndarray:
        """The report's light with offsets (see :func:`rotate_light`)."""
        return rotate_light(self.view.light, self.view.normal, elevation_offset_deg,
                            azimuth_offset_deg, reference_u=self.view.u)

    def _sensor(self, spp: int) -> dict:
        mi = _mitsuba()
        s, v = self.settings, self.view
        res = self.resolution_px
        film = {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"},
                "pixel_format": "rgb" if self.variant.endswith("rgb") else "luminance"}
        sampler = {"type": "independent", "sample_count": int(spp)}
        half = 0.5 * self.view_side_mm
        T = mi.ScalarTransform4f
        up = -v.v  # image top = -v, so that rows run along +v and columns along +u
        if s.projection == "orthographic":
            lift = max(self._height_range[1], 0.0) + 1.0 + 0.01 * self._extent
            to_world = T().look_at(origin=(v.normal * lift).tolist(), target=[0, 0, 0],
                                   up=up.tolist()) @ T().scale([half, half, 1.0])
            far = lift - min(self._height_range[0], 0.0) + 1.0 + self._extent
            return {"type": "orthographic", "to_world": to_world, "near_clip": 1e-3,
                    "far_clip": float(far), "film": film, "sampler": sampler}
        distance = self.distance_mm
        _, down, back = camera_axes(v, s)
        # The orthographic view's field across the image: a crop around the code of a wider
        # camera's frame (a centred crop of a pinhole image is a narrower pinhole).
        fov = math.degrees(2.0 * math.atan(half / distance))
        to_world = T().look_at(origin=(back * distance).tolist(), target=[0, 0, 0],
                               up=(-down).tolist())
        return {"type": "perspective", "to_world": to_world, "fov": fov, "fov_axis": "x",
                "near_clip": max(1e-3, 1e-3 * distance),
                "far_clip": float(distance + 2.0 * self._extent + 1.0),
                "film": film, "sampler": sampler}

    def _render(self, emitters: dict, spp: int | None, seed: int) -> np.ndarray:
        mi = _mitsuba()
        spp = int(self.settings.spp if spp is None else spp)
        depth = int(self.settings.max_depth)
        scene = mi.load_dict({
            "type": "scene",
            # No Russian roulette (rr_depth = max_depth): its extra noise buys nothing here.
            "integrator": {"type": "path", "max_depth": depth, "rr_depth": depth,
                           "hide_emitters": True},
            "sensor": self._sensor(spp),
            "mesh": self._shape,
            **emitters,
        })
        image = np.array(mi.render(scene, seed=int(seed) & 0xFFFFFFFF, spp=spp),
                         dtype=np.float64)
        if image.ndim == 3:
            image = image[..., :3] @ _REC709 if image.shape[2] >= 3 else image[..., 0]
        return np.nan_to_num(image, nan=0.0, posinf=0.0, neginf=0.0)

    def render_ambient(self, *, seed: int = 0, spp: int | None = None) -> np.ndarray:
        """(H, W) float64 linear radiance under the constant environment alone (I_d = 0)."""
        value = float(self.settings.ambient_radiance)
        return self._render({"ambient": {"type": "constant", "radiance": {
            "type": "rgb", "value": [value] * 3}}}, spp, seed)

    def render_directional(self, direction=None, *, elevation_offset_deg: float = 0.0,
                           azimuth_offset_deg: float = 0.0, seed: int = 0,
                           spp: int | None = None) -> np.ndarray:
        """(H, W) float64 linear radiance under the directional light alone.

        ``direction`` (unit, surface -> light, mesh coordinates) overrides the report's light;
        otherwise the report's light is used with the given offsets.
        """
        if direction is None:
            direction = self.light_direction(elevation_offset_deg, azimuth_offset_deg)
        d = _unit(direction, "light direction")
        value = float(self.settings.directional_irradiance)
        # Mitsuba's directional emitter is given the direction the light travels: -d.
        return self._render({"sun": {"type": "directional", "direction": (-d).tolist(),
                                     "irradiance": {"type": "rgb", "value": [value] * 3}}},
                            spp, seed)

    def render(self, *, ambient: bool = True, directional: bool = True, direction=None,
               elevation_offset_deg: float = 0.0, azimuth_offset_deg: float = 0.0,
               seed: int = 0, spp: int | None = None) -> np.ndarray:
        """(H, W) float64 linear radiance under the chosen lights.

        Ambient and directional light are rendered as two separate passes and added (light is
        linear); each pass then samples its only emitter every time, which is much less noisy
        than one pass that picks one of the two emitters at random.
        """
        if not (ambient or directional):
            raise ValueError("render needs at least one of ambient / directional light")
        total = 0.0
        if ambient:
            total = total + self.render_ambient(seed=seed, spp=spp)
        if directional:
            total = total + self.render_directional(
                direction, elevation_offset_deg=elevation_offset_deg,
                azimuth_offset_deg=azimuth_offset_deg, seed=seed + 0x9E37, spp=spp)
        return total


def render(mesh, report: dict, *, settings: RenderSettings | None = None,
           ambient: bool = True, directional: bool = True, direction=None,
           elevation_offset_deg: float = 0.0, azimuth_offset_deg: float = 0.0,
           seed: int = 0, spp: int | None = None, **overrides) -> np.ndarray:
    """One-shot :meth:`Renderer.render`; ``overrides`` replace :class:`RenderSettings` fields
    (e.g. ``px_per_module=6, projection='perspective', tilt_deg=30``)."""
    settings = replace(settings or RenderSettings(), **overrides)
    return Renderer(mesh, report, settings).render(
        ambient=ambient, directional=directional, direction=direction,
        elevation_offset_deg=elevation_offset_deg, azimuth_offset_deg=azimuth_offset_deg,
        seed=seed, spp=spp)
