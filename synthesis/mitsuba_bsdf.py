"""Our compressed BTF as a Mitsuba 3 BSDF (CPU `scalar_rgb` variant), and the scenes `btfdome render` offers.

The plugin `btfdome_btf` takes `filename` (a compressed BTF store) and the
texture's scale on the mesh: `tiles_per_uv` (BTF tiles per UV unit, default
1), or `uv_unit_mm` (the length of one UV unit in mm, with the BTF's texel
pitch). A hit at (u, v) reads texel (row, col) = ((1 - v) W_t, u W_t)
modulo the BTF's size (v up is our +y, towards row 0); the view and light
directions, in Mitsuba's shading frame (x along dp/du, z the shading
normal), are interpolated over the BTF's samplings as in
`synthesis.render` (barycentric weights, at most 3 x 3 images), so a
sampled pair gives the BTF's value itself. `eval` returns that value: the
BTF holds radiance per unit irradiance with the cosine already in it, which
is what Mitsuba's BSDF eval (BSDF times cosine) is. Light below the
horizon, or a view from below, gives black. Sampling is cosine-weighted.

Mitsuba is imported only when a function here is called (it is an optional
package: `pip install mitsuba`); the plugin evaluates in Python, one sample
at a time, so it is for pictures and checks, not for production rendering
(seconds per megapixel in docs/benchmarks.md).
"""

import re
from pathlib import Path

import numpy as np

from btfcore.directions import Sampling
from btfcore.errors import InputError
from synthesis.btf import CompressedBTF

__all__ = ["PLUGIN", "SCENES", "load_mitsuba", "register", "BTFLookup", "scene_dict", "render_mitsuba", "cloth_mesh"]

PLUGIN = "btfdome_btf"
SCENES = ("plane", "sphere", "cloth")
VARIANT = "scalar_rgb"


def load_mitsuba():
    """Import mitsuba with the scalar_rgb variant; an InputError with the install line when it is missing."""
    try:
        import mitsuba as mi
    except ImportError:
        raise InputError("--renderer mitsuba needs the mitsuba package: pip install mitsuba") from None
    if mi.variant() != VARIANT:
        mi.set_variant(VARIANT)
    return mi


class BTFLookup:
    """Radiance of a compressed BTF at one texel for local view and light directions (numpy, no mitsuba).

    SV is held in memory (k x H x W float32).
    """

    def __init__(self, path, tiles_per_uv=1.0):
        btf = CompressedBTF(path)
        self.U = btf.U.astype(np.float64)
        self.SV = np.asarray(btf.SV[:], np.float32)
        self.eps = btf.eps
        self.height, self.width = btf.height, btf.width
        self.views = Sampling.from_directions("views", btf.view_dirs)
        self.lights = Sampling.from_directions("lights", btf.light_dirs)
        self.tiles_per_uv = float(tiles_per_uv)
        self.texel_pitch_mm = btf.texel_pitch_mm

    def texel(self, u, v):
        """(row, col) of UV coordinates, the texture repeated `tiles_per_uv` times per UV unit."""
        col = int(np.floor(u * self.tiles_per_uv * self.width)) % self.width
        row = int(np.floor((1.0 - v) * self.tiles_per_uv * self.height)) % self.height
        return row, col

    def radiance(self, row, col, view, light):
        """RGB (3,) float64 at a texel for unit local directions (z = normal); 0 below either horizon."""
        if view[2] <= 0 or light[2] <= 0:
            return np.zeros(3)
        vi, vw = self.views.weights_at(view)
        li, lw = self.lights.weights_at(light)
        w = np.outer(vw, lw)
        used = w > 0
        a, b = np.broadcast_to(vi[:, None], w.shape)[used], np.broadcast_to(li[None, :], w.shape)[used]
        values = np.exp(self.U[a, b] @ self.SV[:, row, col].astype(np.float64)) - self.eps  # (pairs, 3)
        return np.maximum(w[used] @ values, 0.0)


def register():
    """Register the `btfdome_btf` BSDF with Mitsuba (scalar_rgb); returns the mitsuba module."""
    mi = load_mitsuba()

    class BTFBSDF(mi.BSDF):
        def __init__(self, props):
            mi.BSDF.__init__(self, props)
            path = str(props["filename"])
            tiles = float(props["tiles_per_uv"]) if "tiles_per_uv" in props else 1.0
            self.lookup = BTFLookup(path, tiles)
            if "uv_unit_mm" in props:
                pitch = self.lookup.texel_pitch_mm
                if not pitch:
                    raise InputError(f"{path} has no texel pitch; give tiles_per_uv instead of uv_unit_mm")
                self.lookup.tiles_per_uv = float(props["uv_unit_mm"]) / (pitch * self.lookup.width)
            flags = mi.BSDFFlags.GlossyReflection | mi.BSDFFlags.FrontSide | mi.BSDFFlags.Anisotropic
            self.m_flags = flags
            self.m_components = [flags]

        def _value(self, si, wo):
            row, col = self.lookup.texel(float(si.uv[0]), float(si.uv[1]))
            view = np.array([float(si.wi[0]), float(si.wi[1]), float(si.wi[2])])
            light = np.array([float(wo[0]), float(wo[1]), float(wo[2])])
            return mi.Color3f(*self.lookup.radiance(row, col, view, light))

        def eval(self, ctx, si, wo, active=True):
            return self._value(si, wo)

        def pdf(self, ctx, si, wo, active=True):
            return mi.warp.square_to_cosine_hemisphere_pdf(wo) if float(wo[2]) > 0 else 0.0

        def eval_pdf(self, ctx, si, wo, active=True):
            return self.eval(ctx, si, wo), self.pdf(ctx, si, wo)

        def sample(self, ctx, si, sample1, sample2, active=True):
            bs = mi.BSDFSample3f()
            bs.wo = mi.warp.square_to_cosine_hemisphere(sample2)
            bs.pdf = mi.warp.square_to_cosine_hemisphere_pdf(bs.wo)
            bs.eta = 1.0
            bs.sampled_type = int(+mi.BSDFFlags.GlossyReflection)
            bs.sampled_component = 0
            if float(bs.pdf) <= 0 or float(si.wi[2]) <= 0:
                return bs, mi.Color3f(0.0)
            return bs, self._value(si, bs.wo) / bs.pdf

        def to_string(self):
            return f"BTFBSDF[{self.lookup.height}x{self.lookup.width}]"

    mi.register_bsdf(PLUGIN, lambda props: BTFBSDF(props))
    return mi


def _frame_matrix(view, aspect, distance=3.0):
    """Sheared orthographic camera: rays along -view, the film (width / height = `aspect`) mapped onto the
    plane's [-1, 1]^2."""
    v = np.asarray(view, float) / np.linalg.norm(view)
    # Mitsuba's orthographic camera space spans x in [-1, 1] (+x to the image's left), y in
    # [-1 / aspect, 1 / aspect] (+y up); its rays run along +z.
    m = np.eye(4)
    m[:3, 0] = [-1.0, 0, 0]
    m[:3, 1] = [0, aspect, 0]
    m[:3, 2] = -v
    m[:3, 3] = v * distance
    return m


def cloth_mesh(path, n=48, folds=2.5, amplitude=0.18):
    """Write a draped-cloth OBJ (a square sheet with folds, UVs over [0, 1]^2) at `path`; returns the path."""
    s = np.linspace(-1.0, 1.0, n + 1)
    x, y = np.meshgrid(s, s)
    z = amplitude * np.sin(np.pi * folds * x) * (0.6 + 0.4 * np.cos(np.pi * y / 2)) + 0.1 * (1 - y**2)
    uv = np.stack([(x + 1) / 2, (y + 1) / 2], -1).reshape(-1, 2)
    verts = np.stack([x, y, z], -1).reshape(-1, 3)
    lines = [f"v {a:.6f} {b:.6f} {c:.6f}" for a, b, c in verts]
    lines += [f"vt {a:.6f} {b:.6f}" for a, b in uv]
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1) + 1
    for i in range(n):
        for j in range(n):
            a, b, c, d = idx[i, j], idx[i, j + 1], idx[i + 1, j + 1], idx[i + 1, j]
            lines += [f"f {a}/{a} {b}/{b} {c}/{c}", f"f {a}/{a} {c}/{c} {d}/{d}"]
    Path(path).write_text("\n".join(lines) + "\n")
    return Path(path)


def scene_dict(btf_path, scene, view_dir, light_dir, *, width, height, spp=1, tiles_per_uv=1.0, work_dir=None):
    """A Mitsuba scene dict: `scene` plane, sphere or cloth with our BTF, a directional light of irradiance 1
    from `light_dir`, an orthographic camera from `view_dir` (world frame: z up, the plane's normal)."""
    mi = register()
    bsdf = {"type": PLUGIN, "filename": str(Path(btf_path).resolve()), "tiles_per_uv": float(tiles_per_uv)}
    light = np.asarray(light_dir, float) / np.linalg.norm(light_dir)
    view = np.asarray(view_dir, float) / np.linalg.norm(view_dir)
    if scene == "plane":
        # The film maps onto the plane texel for texel (a sheared orthographic view): pixel (r, c) = texel (r, c).
        shape = {"type": "rectangle", "bsdf": bsdf}
        to_world = mi.ScalarTransform4f(_frame_matrix(view, width / height).tolist())
    else:
        if scene == "sphere":
            shape = {"type": "sphere", "radius": 1.0, "bsdf": bsdf}
        elif scene == "cloth":
            path = cloth_mesh(Path(work_dir or ".") / "btfdome-cloth.obj")
            shape = {"type": "obj", "filename": str(path), "bsdf": bsdf, "face_normals": False}
        else:
            raise InputError(f"unknown scene '{scene}'; choose one of {', '.join(SCENES)} or give a .xml file")
        up = [0, 0, 1] if abs(view[2]) < 0.99 else [0, 1, 0]
        to_world = mi.ScalarTransform4f().look_at(origin=(view * 4).tolist(), target=[0, 0, 0], up=up)
        to_world = to_world @ mi.ScalarTransform4f().scale([1.25, 1.25, 1.0])
    return {
        "type": "scene",
        "integrator": {"type": "direct", "emitter_samples": 1, "bsdf_samples": 0},
        "sensor": {
            "type": "orthographic",
            "to_world": to_world,
            "film": {"type": "hdrfilm", "width": int(width), "height": int(height), "rfilter": {"type": "box"}},
            "sampler": {"type": "independent", "sample_count": int(spp)},
        },
        "emitter": {"type": "directional", "direction": (-light).tolist(), "irradiance": {"type": "rgb", "value": 1.0}},
        "shape": shape,
    }


def scene_error_reason(exc):
    """The reason in one line of Mitsuba's error on loading a scene file: without the parser's source
    location ("[parser.cpp:1087] "), and of a plugin that raised in Python the last line of its traceback."""
    text = re.sub(r"^\[[\w.]+:\d+\]\s*", "", str(exc).strip())
    text = re.sub(r"^Parsing of XML file \".*?\" failed:\s*", "", text)
    if text.startswith("Found unused parameters") and "$btf=" in text:
        return 'it never uses $btf, the BTF given to the command (<string name="filename" value="$btf"/>)'
    if "Traceback (most recent call last)" in text:
        head, _, trace = text.partition("Traceback (most recent call last)")
        last = [line.strip() for line in trace.splitlines() if line.strip()][-1]
        text = f"{head.strip()} {last}"
    return " ".join(line.strip() for line in text.splitlines() if line.strip())


def render_mitsuba(btf_path, scene, view_dir, light_dir, *, width, height, spp=None, tiles_per_uv=1.0, work_dir=None):
    """Render with Mitsuba: `scene` plane, sphere, cloth or a scene .xml file (which may use the
    `btfdome_btf` plugin; view, light and size are then the file's). `spp` None: the scene's own (1 for
    ours). Returns radiance (height, width, 3) float32."""
    mi = register()
    if str(scene).lower().endswith(".xml"):
        if not Path(scene).is_file():
            raise InputError(f"{scene}: no such scene file")
        # The scene names the BTF as $btf (a <default name="btf" .../> in the file), set to `btf_path` here.
        try:
            loaded = mi.load_file(str(scene), btf=str(Path(btf_path).resolve()))
        except RuntimeError as e:  # Mitsuba's parser: malformed XML, an unknown element or plugin, ...
            raise InputError(
                f"cannot load the Mitsuba scene {scene}: {scene_error_reason(e)}; fix the scene file"
            ) from None
    else:
        loaded = mi.load_dict(
            scene_dict(
                btf_path,
                scene,
                view_dir,
                light_dir,
                width=width,
                height=height,
                spp=spp or 1,
                tiles_per_uv=tiles_per_uv,
                work_dir=work_dir,
            )
        )
    image = np.asarray(mi.render(loaded) if spp is None else mi.render(loaded, spp=int(spp)), np.float32)
    return image[..., :3]
