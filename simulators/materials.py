"""Procedural, measured-looking BTFs with structure larger than any tile.

A material is a height field (texel units) with spatially varying diffuse
albedo, specular reflectance and GGX roughness. Images are rendered as a
distant orthographic camera and a distant light see it: cast shadows from
the height field (a horizon march towards the light), masking and parallax
(a ray march from the camera), a Lambertian plus GGX microfacet lobe, a
little light scattered back from the surroundings (darker in cavities) and
multiplicative sensor noise. So an apparent BRDF (ABRDF) is not a plain
BRDF: it has shadows, occlusions and parallax, as real measured BTFs do.

Fine detail has a fixed size in texels; the large-scale structure (the bend
of wood rings, the leather crease, the drift of the carpet weave and its
ornament) spans the whole generated size, so a small crop cannot be tiled
into the whole.

Held-out families (`HELD_OUT`, for validation only; no constant of the
enlargement is chosen on them, docs/method.md): materials of other kinds
built from real photographs that ship inside the scikit-image wheel
(files of `skimage.data`, read from the installed package, never
downloaded): `stone` (gravel.png: pebbles, height from the photo's
shading, a wetter glossy region), `fabric` (grass.png: a glossy fibre pile,
silk-like, the blades its threads) and `metal` (brick.png: a brick-wall
relief embossed into glossy metal). The
photo (512 x 512, grey) is cropped at a seeded offset (mirrored where the
size is larger), low-passed into a height field, and modulates albedo,
gloss and roughness; a seeded drift of tone and gloss spans the whole size.
"""

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial import cKDTree

from acquisition.measurement import MeasurementWriter
from btfcore import __version__
from btfcore.errors import InputError
from btfcore.progress import progress_bar

__all__ = [
    "FAMILIES",
    "DESIGN",
    "HELD_OUT",
    "PHOTOS",
    "SurfaceMaps",
    "surface_maps",
    "MaterialRenderer",
    "render_measurement",
]

#: Irradiance of the light on a surface facing it; a white Lambertian facing the light has radiance 1.
LIGHT_IRRADIANCE = np.pi
#: Fraction of the light scattered back onto the sample by its surroundings (interreflection stand-in).
AMBIENT = 0.06
#: Relative standard deviation of the multiplicative sensor noise.
DEFAULT_NOISE = 0.01
#: Height excess (texels) over which a cast shadow fades from lit to dark: a soft penumbra.
SHADOW_SOFTNESS = 0.4
#: Longest horizontal distance (texels) searched for occluders.
MAX_SHADOW_REACH = 64
#: Simulated texel pitch, millimetres (a 10 cm sample at 512 texels).
TEXEL_PITCH_MM = 0.2


@dataclass(frozen=True)
class SurfaceMaps:
    """Per-texel material: height (H, W) texels, albedo (H, W, 3), specular F0 (H, W), GGX alpha (H, W)."""

    height: np.ndarray
    albedo: np.ndarray
    specular: np.ndarray
    roughness: np.ndarray


def _smoothstep(a, b, x):
    t = np.clip((x - a) / (b - a), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _noise(rng, shape, scale_y, scale_x=None):
    """Smooth value noise (H, W) of unit-ish std with feature sizes in texels."""
    scale_x = scale_x or scale_y
    h, w = shape
    gy, gx = int(h / scale_y) + 4, int(w / scale_x) + 4
    grid = rng.standard_normal((gy, gx)).astype(np.float32)
    up = cv2.resize(grid, (int(round(gx * scale_x)), int(round(gy * scale_y))), interpolation=cv2.INTER_CUBIC)
    oy, ox = int(scale_y), int(scale_x)
    return up[oy : oy + h, ox : ox + w]


def _fbm(rng, shape, scale, octaves=4):
    total = np.zeros(shape, np.float32)
    amp, norm = 1.0, 0.0
    for _ in range(octaves):
        total += amp * _noise(rng, shape, max(scale, 1.0))
        norm += amp
        scale, amp = scale / 2.0, amp / 2.0
    return total / norm


def _grids(shape):
    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    return yy, xx, xx / w, yy / h


def _wood(shape, rng):
    yy, xx, u, v = _grids(shape)
    h, w = shape
    # The pith lies far to the left; rings bend strongly across the board.
    cx, cy = -1.2 * w, 0.5 * h + 0.15 * h * np.sin(rng.uniform(0, 2 * np.pi))
    r = np.hypot(xx - cx, (yy - cy) * 0.6)
    r += 0.25 * w * (v - 0.5) ** 2 + 4.0 * _fbm(rng, shape, 48)
    period = 16.0 * (1.0 + 0.35 * (u - 0.5) + 0.1 * _noise(rng, shape, 96))
    t = np.mod(r / period, 1.0)
    late = _smoothstep(0.62, 0.78, t) - _smoothstep(0.9, 1.0, t)
    fibre = _noise(rng, shape, 28.0, 1.5)
    pits = cv2.GaussianBlur(((rng.random(shape) < 0.004) & (late < 0.2)).astype(np.float32), (0, 0), 0.8)
    height = 2.2 * late + 0.35 * fibre - 6.0 * pits
    early_c = np.array([0.62, 0.42, 0.24], np.float32)
    late_c = np.array([0.30, 0.16, 0.07], np.float32)
    tone = (1.0 + 0.08 * fibre + 0.06 * _fbm(rng, shape, 64))[..., None]
    albedo = (early_c + (late_c - early_c) * late[..., None]) * tone
    roughness = 0.18 + 0.2 * (1.0 - late)
    specular = np.full(shape, 0.045, np.float32)
    return height, albedo, specular, roughness


def _leather(shape, rng):
    yy, xx, u, v = _grids(shape)
    h, w = shape
    # Cells grow across the hide: accept candidate centres with the local density.
    cell = 8.0 * (1.0 + 0.5 * u)
    n_candidates = int(h * w / 8.0**2 * 1.3) + 16
    cand = rng.random((n_candidates, 2)) * [h, w]
    keep = rng.random(n_candidates) < (8.0 / (8.0 * (1.0 + 0.5 * cand[:, 1] / w))) ** 2
    d, _ = cKDTree(cand[keep]).query(np.column_stack([yy.ravel(), xx.ravel()]), k=2, workers=-1)
    border = (d[:, 1] - d[:, 0]).reshape(shape).astype(np.float32)
    pebble = 1.0 - np.exp(-border / (0.22 * cell))
    # One crease bends across the whole hide, with wrinkles across it.
    phase = rng.uniform(0, 2 * np.pi)
    yc = h * (0.3 + 0.35 * u + 0.07 * np.sin(2 * np.pi * 1.2 * u + phase))
    width = 0.03 * max(h, w) + 3.0
    dist = (yy - yc) / width
    crease = np.exp(-(dist**2))
    wrinkle = np.cos(2 * np.pi * xx / 7.0 + 0.8 * dist) * np.exp(-((dist / 3.0) ** 2))
    height = 2.6 * pebble - 5.0 * crease + 0.9 * wrinkle + 0.15 * _fbm(rng, shape, 3)
    base = np.array([0.30, 0.14, 0.07], np.float32)
    tone = (0.7 + 0.3 * pebble) * (1.0 - 0.35 * crease) * (1.0 + 0.1 * _fbm(rng, shape, 80))
    albedo = base * tone[..., None]
    roughness = 0.3 + 0.2 * (1.0 - pebble)
    specular = np.full(shape, 0.05, np.float32)
    return height, albedo, specular, roughness


def _carpet(shape, rng):
    yy, xx, u, v = _grids(shape)
    # A plain weave whose period and direction drift across the sample.
    angle = 0.3 * (u - 0.5) + 0.12 * (v - 0.5) + rng.uniform(-0.05, 0.05)
    period = 10.0 * (1.0 + 0.4 * u)
    ps = (xx * np.cos(angle) + yy * np.sin(angle)) / period
    pt = (-xx * np.sin(angle) + yy * np.cos(angle)) / period
    fs, ft = np.floor(ps), np.floor(pt)
    warp = np.sqrt(np.sin(np.pi * (ps - fs))) * 0.5 * (1.0 + np.cos(np.pi * (pt - 0.5) + np.pi * fs))
    weft = np.sqrt(np.sin(np.pi * (pt - ft))) * 0.5 * (1.0 - np.cos(np.pi * (ps - 0.5) + np.pi * ft))
    top = np.maximum(warp, weft)
    fuzz = _fbm(rng, shape, 2.0, octaves=2)
    height = 4.0 * top + 0.4 * fuzz
    # A large ornament recolours the warp threads.
    ornament = 0.5 + 0.5 * np.cos(2 * np.pi * (1.3 * u + 0.4 * v)) * np.cos(2 * np.pi * 1.1 * v)
    red = np.array([0.55, 0.08, 0.07], np.float32)
    blue = np.array([0.06, 0.10, 0.35], np.float32)
    cream = np.array([0.80, 0.70, 0.42], np.float32)
    warp_c = red + (blue - red) * _smoothstep(0.55, 0.7, ornament)[..., None]
    albedo = np.where((warp >= weft)[..., None], warp_c, cream)
    albedo = albedo * (0.75 + 0.25 * top + 0.05 * fuzz)[..., None]
    roughness = np.full(shape, 0.55, np.float32)
    specular = np.full(shape, 0.03, np.float32)
    return height, albedo, specular, roughness


#: The photograph of each held-out family: `skimage.data` function and the file it reads from the wheel.
PHOTOS = {"stone": "gravel.png", "fabric": "grass.png", "metal": "brick.png"}


def _photo(family, shape, rng):
    """The family's photograph as float32 (H, W) in [0, 1], cropped at a seeded offset (mirrored if larger)."""
    from skimage import data  # imported here: only the held-out families need scikit-image

    path = Path(data.__file__).parent / PHOTOS[family]
    image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise InputError(f"the '{family}' material needs {path} from scikit-image; reinstall scikit-image")
    image = image.astype(np.float32) / 255.0
    h, w = shape
    reps = (int(np.ceil(h / image.shape[0])) + 1, int(np.ceil(w / image.shape[1])) + 1)
    tiled = np.pad(image, ((0, (reps[0] - 1) * image.shape[0]), (0, (reps[1] - 1) * image.shape[1])), mode="symmetric")
    oy = int(rng.integers(0, tiled.shape[0] - h + 1)) if tiled.shape[0] > h else 0
    ox = int(rng.integers(0, tiled.shape[1] - w + 1)) if tiled.shape[1] > w else 0
    return np.ascontiguousarray(tiled[oy : oy + h, ox : ox + w])


def _drift(rng, shape):
    """A smooth field over the whole size (about unit amplitude): the large-scale variation."""
    return _noise(rng, shape, max(shape) / 2.0)


def _stone(shape, rng):
    photo = _photo("stone", shape, rng)
    low = cv2.GaussianBlur(photo, (0, 0), 1.5)
    # bright pebbles stand out of darker gaps; the gaps' depth sets the parallax and the shadows
    height = 2.5 * (low - low.mean()) / max(float(low.std()), 1e-3) + 0.3 * _fbm(rng, shape, 2.0, octaves=2)
    drift = _drift(rng, shape)
    grey = np.array([0.42, 0.40, 0.36], np.float32)
    warm = np.array([0.50, 0.38, 0.26], np.float32)
    mix = _smoothstep(-1.0, 1.0, drift + 0.8 * _noise(rng, shape, 24.0))[..., None]
    albedo = (grey + (warm - grey) * mix) * (0.35 + 0.9 * photo)[..., None]
    wet = _smoothstep(0.3, 1.2, drift)  # a wetter, glossier region
    roughness = np.clip(0.25 - 0.17 * wet - 0.1 * (photo - 0.5), 0.06, 0.8)
    specular = 0.05 + 0.07 * wet
    return height, albedo, specular, roughness


def _fabric(shape, rng):
    photo = _photo("fabric", shape, rng)
    low = cv2.GaussianBlur(photo, (0, 0), 0.8)
    # the blades are the pile's threads: bright threads stand high, dark gaps lie deep
    height = 1.5 * (low - low.mean()) / max(float(low.std()), 1e-3)
    drift = _drift(rng, shape)
    silk = np.array([0.52, 0.10, 0.22], np.float32)
    gold = np.array([0.62, 0.46, 0.16], np.float32)
    mix = _smoothstep(-0.6, 0.6, drift + 0.5 * np.sin(2 * np.pi * _grids(shape)[3] * 1.5))[..., None]
    albedo = (silk + (gold - silk) * mix) * (0.45 + 0.8 * photo)[..., None]
    # glossy threads (silk), duller gaps
    roughness = np.clip(0.07 + 0.15 * (1.0 - photo) + 0.02 * drift, 0.05, 0.8)
    specular = np.full(shape, 0.1, np.float32)
    return height, albedo, specular, roughness


def _metal(shape, rng):
    photo = _photo("metal", shape, rng)
    low = cv2.GaussianBlur(photo, (0, 0), 2.0)
    # the brick relief embossed: bricks raised, mortar lines pressed in
    relief = _smoothstep(0.25, 0.6, low)
    height = 5.0 * relief + 0.6 * (photo - photo.mean())
    drift = _drift(rng, shape)
    tint = np.array([0.16, 0.13, 0.10], np.float32)
    albedo = tint * (0.7 + 0.6 * photo)[..., None] * (1.0 + 0.15 * drift)[..., None]
    # brushed-looking metal: smooth on the raised faces, rougher and duller in the pressed lines
    roughness = np.clip(0.18 + 0.25 * (1.0 - relief) + 0.08 * drift, 0.08, 0.8)
    specular = np.clip(0.55 + 0.2 * relief - 0.1 * drift, 0.2, 0.9).astype(np.float32)
    return height, albedo, specular, roughness


#: The families the enlargement was designed on, and those held out for validation.
DESIGN = {"wood": _wood, "leather": _leather, "carpet": _carpet}
HELD_OUT = {"stone": _stone, "fabric": _fabric, "metal": _metal}
FAMILIES = {**DESIGN, **HELD_OUT}


def surface_maps(family, size, seed):
    """The material maps of a family at `size` (H, W), deterministic from `seed`."""
    if family not in FAMILIES:
        raise InputError(f"unknown material family '{family}'; choose one of {', '.join(FAMILIES)}")
    h, w = (int(s) for s in size)
    if h < 8 or w < 8:
        raise InputError(f"material size {w}x{h} is too small; use at least 8x8 texels")
    rng = np.random.default_rng([int(seed), list(FAMILIES).index(family)])
    height, albedo, specular, roughness = FAMILIES[family]((h, w), rng)
    f32 = lambda a: np.ascontiguousarray(a, dtype=np.float32)
    return SurfaceMaps(f32(height), f32(np.clip(albedo, 0.0, 1.0)), f32(specular), f32(roughness))


def _shift(image, dcol, drow):
    """image sampled at (row + drow, col + dcol), bilinear, mirrored at the border."""
    m = np.float32([[1, 0, dcol], [0, 1, drow]])
    return cv2.warpAffine(
        image,
        m,
        (image.shape[1], image.shape[0]),
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_REFLECT,
    )


class MaterialRenderer:
    """Renders images of one material for distant view and light directions in the sample frame."""

    def __init__(self, maps, noise=DEFAULT_NOISE, seed=0):
        if not (np.isfinite(noise) and noise >= 0):
            raise InputError(f"noise must be a relative standard deviation >= 0, got {noise}")
        self.maps = maps
        self.noise = float(noise)
        self.seed = int(seed)
        h = maps.height
        dh_dx = np.gradient(h, axis=1)
        dh_dy = -np.gradient(h, axis=0)
        n = np.stack([-dh_dx, -dh_dy, np.ones_like(h)], axis=-1)
        self.normals = (n / np.linalg.norm(n, axis=-1, keepdims=True)).astype(np.float32)
        cavity = cv2.GaussianBlur(h, (0, 0), 4.0) - h
        self.occlusion = np.clip(1.0 - 0.3 * cavity, 0.25, 1.0).astype(np.float32)
        self._grid = np.mgrid[0 : h.shape[0], 0 : h.shape[1]].astype(np.float32)

    @property
    def shape(self):
        return self.maps.height.shape

    def shadow(self, light_dir):
        """Visibility of the light (H, W) in [0, 1] from the height field (1 = lit)."""
        lx, ly, lz = (float(c) for c in light_dir)
        horizontal = np.hypot(lx, ly)
        h = self.maps.height
        if horizontal < 1e-6:
            return np.ones(self.shape, np.float32)
        rise = lz / horizontal
        reach = min(MAX_SHADOW_REACH, int(np.ceil((h.max() - h.min()) / max(rise, 1e-3))) + 1)
        excess = np.full(self.shape, -np.inf, np.float32)
        for s in range(1, reach + 1):
            ahead = _shift(h, s * lx / horizontal, -s * ly / horizontal)
            np.maximum(excess, ahead - h - s * rise, out=excess)
        return np.clip(1.0 - excess / SHADOW_SOFTNESS, 0.0, 1.0)

    def view_map(self, view_dir):
        """Where each pixel's camera ray meets the height field: (map_col, map_row) float32 (H, W)."""
        vx, vy, vz = (float(c) for c in view_dir)
        cols, rows = self._grid[1], self._grid[0]
        tan_xy = np.hypot(vx, vy) / vz
        if tan_xy < 1e-6:
            return cols.copy(), rows.copy()
        h = self.maps.height
        ref = float(h.mean())
        top, bottom = float(h.max()) - ref, float(h.min()) - ref
        dz = min(0.25, 0.5 / tan_xy)
        levels = np.append(np.arange(top, bottom, -dz), bottom)
        ox, oy = vx / vz, -vy / vz
        z_hit = np.full(self.shape, bottom, np.float32)
        found = np.zeros(self.shape, bool)
        prev_z, prev_diff = levels[0], None
        for z in levels:
            diff = _shift(h, z * ox, z * oy) - ref - z
            if prev_diff is not None:
                new = ~found & (diff >= 0)
                frac = diff[new] / np.maximum(diff[new] - prev_diff[new], 1e-6)
                z_hit[new] = z + (prev_z - z) * frac
                found |= new
            prev_z, prev_diff = z, diff
        return cols + z_hit * ox, rows + z_hit * oy

    def surface_radiance(self, view_dir, light_dir, shadow):
        """Radiance (H, W, 3) leaving each surface point towards `view_dir` (before masking)."""
        m, n = self.maps, self.normals
        v = np.asarray(view_dir, np.float32)
        l = np.asarray(light_dir, np.float32)
        half = (v + l) / np.linalg.norm(v + l)
        nl = np.clip(n @ l, 0.0, None)
        nv = np.clip(n @ v, 1e-3, None)
        nh = np.clip(n @ half, 0.0, None)
        a2 = m.roughness**2
        d = a2 / (np.pi * (nh * nh * (a2 - 1.0) + 1.0) ** 2)
        g1 = lambda c: 2.0 * c / (c + np.sqrt(a2 + (1.0 - a2) * c * c))
        fresnel = m.specular + (1.0 - m.specular) * (1.0 - float(np.clip(v @ half, 0.0, 1.0))) ** 5
        spec = fresnel * d * g1(nl) * g1(nv) / (4.0 * nv)
        direct = LIGHT_IRRADIANCE * shadow * nl
        ambient = AMBIENT * LIGHT_IRRADIANCE * max(float(l[2]), 0.0) * self.occlusion
        return (m.albedo / np.pi) * (direct + ambient)[..., None] + (direct * spec)[..., None]

    def image(self, view_dir, light_dir, view_map=None, shadow=None, noise_key=None):
        """Radiance image (H, W, 3) float32 as the camera sees the sample plane."""
        shadow = self.shadow(light_dir) if shadow is None else shadow
        map_col, map_row = self.view_map(view_dir) if view_map is None else view_map
        surface = self.surface_radiance(view_dir, light_dir, shadow).astype(np.float32)
        img = cv2.remap(surface, map_col, map_row, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        if self.noise > 0:
            rng = np.random.default_rng([self.seed] + list(noise_key or (0,)))
            img *= 1.0 + self.noise * rng.standard_normal(img.shape, dtype=np.float32)
        return np.clip(img, 0.0, None)


def render_measurement(
    family,
    size,
    views,
    lights,
    out,
    *,
    seed=1,
    noise=DEFAULT_NOISE,
    sampling_name=None,
    overwrite=False,
    progress=True,
    workers=None,
):
    """Render every (view, light) image of a material into a measurement store at `out`.

    `views`, `lights`: unit directions (n, 3). Returns the store path.
    """
    maps = surface_maps(family, size, seed)
    renderer = MaterialRenderer(maps, noise=noise, seed=seed)
    views, lights = np.asarray(views, np.float64), np.asarray(lights, np.float64)
    provenance = {
        "source": "simulators.materials",
        "family": family,
        "seed": int(seed),
        "noise": float(noise),
        "sampling": sampling_name,
        "btfdome_version": __version__,
    }
    with MeasurementWriter(
        out, views, lights, maps.height.shape, texel_pitch_mm=TEXEL_PITCH_MM, provenance=provenance, overwrite=overwrite
    ) as writer:
        shadows = [renderer.shadow(l) for l in progress_bar(lights, desc="shadows", enabled=progress, unit="light")]

        def one_view(vi):
            vmap = renderer.view_map(views[vi])
            imgs = np.stack(
                [renderer.image(views[vi], lights[li], vmap, shadows[li], (vi, li)) for li in range(len(lights))]
            )
            writer.write_view(vi, imgs)

        with ThreadPoolExecutor(workers or min(2, os.cpu_count() or 1)) as pool:
            for _ in progress_bar(
                pool.map(one_view, range(len(views))),
                total=len(views),
                desc=f"render {family}",
                enabled=progress,
                unit="view",
            ):
                pass
    return out
