"""The sun and sky of a camera sequence: resolved from the config, calibrated, as Mitsuba emitters.

:func:`resolve_lighting` turns a :class:`~isac_sim.scenario.LightingConfig` into a
:class:`Lighting` (drawing sun, turbidity and exposure when ``variation`` is set);
:func:`sky_light` measures its :class:`SkyLight` (the radiance of a white horizontal plane under
the sun alone and under the sky alone), which the integrators (:mod:`isac_sim.camera.integrators`)
and the exposure (:data:`TARGET_WHITE`) are calibrated by. The emitter dictionaries are what
Mitsuba's ``load_dict`` reads.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

TARGET_WHITE = 1.25
"""Linear value a white horizontal surface lit by the sun and sky maps to (before
``lighting.exposure``): road paint (albedo 0.75) lands just below saturation."""
LUMA = np.array([0.2126, 0.7152, 0.0722])
"""Rec. 709 luma weights of linear RGB."""


@dataclass(frozen=True)
class Lighting:
    """Resolved lighting of one sequence: unit ``sun_dir`` (3,) towards the sun (world ENU)."""

    sky: str
    sun_dir: tuple[float, float, float]
    turbidity: float
    exposure: float

    def as_dict(self) -> dict:
        return {"sky": self.sky, "sun_dir": [round(float(v), 12) for v in self.sun_dir],
                "turbidity": round(float(self.turbidity), 12),
                "exposure": round(float(self.exposure), 12)}


def resolve_lighting(cfg, rng: np.random.Generator | None = None) -> Lighting:
    """Return the sequence's lighting from a :class:`~isac_sim.scenario.LightingConfig`.

    With ``cfg.variation`` the sun elevation (15-75 deg), azimuth (any), turbidity (2-6) and
    exposure (x0.7-1.3) are drawn from ``rng`` (required then).
    """
    el, az, turb, expo = cfg.sun_elevation_deg, cfg.sun_azimuth_deg, cfg.turbidity, cfg.exposure
    if cfg.variation:
        if rng is None:
            raise ValueError("lighting.variation needs a generator")
        el = rng.uniform(15.0, 75.0)
        az = rng.uniform(0.0, 360.0)
        turb = rng.uniform(2.0, 6.0)
        expo = expo * rng.uniform(0.7, 1.3)
    e, a = np.radians(el), np.radians(az)
    d = (np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e))
    return Lighting(cfg.sky, tuple(float(v) for v in d), float(turb), float(expo))


def sunsky_emitter(light: Lighting, *, sun_scale: float = 1.0, sky_scale: float = 1.0) -> dict:
    """Return Mitsuba's ``sunsky`` emitter of ``light`` (scales 0 switch the sun or sky off)."""
    # Mitsuba's sunsky is z-up, like the world (measured: a sun on the x-y plane sets).
    return {"type": "sunsky", "sun_direction": list(light.sun_dir), "turbidity": light.turbidity,
            "sun_scale": sun_scale, "sky_scale": sky_scale}


@dataclass(frozen=True)
class SkyLight:
    """The sunsky model reduced to what the ``direct`` renderer uses: the radiance [RGB] of a
    white horizontal plane lit by the sun alone (``sun_h``) and by the sky alone (``sky_h``)."""

    sun_h: np.ndarray
    sky_h: np.ndarray


def _white_plane_radiance(mi, emitter: dict) -> np.ndarray:
    """Return the RGB radiance of a white diffuse horizontal plane lit by ``emitter``."""
    d = {"type": "scene", "light": emitter,
         "plane": {"type": "rectangle", "to_world": mi.ScalarTransform4f().scale(1e4),
                   "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [1.0] * 3}}},
         "cam": {"type": "perspective", "fov": 20,
                 "to_world": mi.ScalarTransform4f().look_at([0, 0, 10], [0, 0, 0], [0, 1, 0]),
                 "film": {"type": "hdrfilm", "width": 16, "height": 16,
                          "rfilter": {"type": "box"}},
                 "sampler": {"type": "independent", "sample_count": 256}}}
    img = np.array(mi.render(mi.load_dict(d), integrator=mi.load_dict({"type": "direct"}),
                             spp=256, seed=0), float)
    # rounded to 6 digits: float sums in Mitsuba's parallel film need not repeat to the bit
    return np.array([float(f"{v:.6g}") for v in img[..., :3].reshape(-1, 3).mean(axis=0)])


def sky_light(mi, light: Lighting) -> SkyLight:
    """Measure :class:`SkyLight` of ``light`` (two tiny Mitsuba renders; ``mi`` the module)."""
    if light.sky == "uniform":
        # a fixed clear-sky split of a horizontal irradiance of 1: ~75 % sun, ~25 % blue sky
        return SkyLight(np.array([0.80, 0.78, 0.72]) / np.pi,
                        np.array([0.17, 0.22, 0.32]) / np.pi)
    return SkyLight(_white_plane_radiance(mi, sunsky_emitter(light, sky_scale=0.0)),
                    _white_plane_radiance(mi, sunsky_emitter(light, sun_scale=0.0)))


def sky_emitter(lighting: Lighting, light: SkyLight) -> dict:
    """Return the sky as the camera sees it: the ``sunsky`` model, or for ``sky: uniform`` a
    constant environment of radiance ``sky_h`` (a uniform sky of radiance L lights a white
    horizontal plane to radiance L)."""
    if lighting.sky == "sunsky":
        return sunsky_emitter(lighting)
    return {"type": "constant", "radiance": {"type": "rgb", "value": light.sky_h.tolist()}}


def sun_emitter(light: SkyLight, sun_dir: np.ndarray) -> dict:
    """Return the sun as a directional emitter towards ``-sun_dir`` (3,), scaled so that a
    white horizontal plane shows ``light.sun_h`` (irradiance E on a plane facing it gives
    E sin(elevation) / pi on the horizontal one)."""
    e = np.pi * light.sun_h / max(float(sun_dir[2]), 1e-6)
    return {"type": "directional", "direction": (-sun_dir).tolist(),
            "irradiance": {"type": "rgb", "value": e.tolist()}}


def exposure_gain(light: SkyLight, lighting: Lighting) -> float:
    """Return the factor that maps a white horizontal surface under sun and sky to
    :data:`TARGET_WHITE` times ``lighting.exposure``."""
    white = float((light.sun_h + light.sky_h) @ LUMA)
    return TARGET_WHITE / max(white, 1e-12) * lighting.exposure
