"""What the page receives: half-float U and SV levels that reconstruct the BTF, the SV pyramid, and the
direction lookups, each against a plain numpy reference."""

import json
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from btfcore.directions import Sampling, from_theta_phi, sampling
from synthesis.btf import BTFWriter, CompressedBTF
from synthesis.ubo2014 import export_ubo2014
from tests.cli_helpers import assert_one_line_error, run_json
from viewer import export_site, prepare, read_site, site_files
from viewer.data import CELL_TRIANGLE, Deferred, direction_lookup, resolve

#: Relative RMS of the radiance rebuilt from the served half floats against the float32 BTF.
HALF_FLOAT_REL_RMS = 2e-3
#: float32 emulation of the shader's weights against Sampling.interpolation_weights (float64).
WEIGHT_TOLERANCE = 1e-5
#: Hull edges whose distances differ by less than this are a tie (as EDGE_TIE in the shader).
EDGE_TIE = 1e-6
#: Pyramid levels against the reference mean, relative to the component's range (half-float rounding).
LEVEL_TOLERANCE = 1e-3


def served_arrays(p):
    """(U (nv, nl, 3, k4), [SV level (k4, h, w)]) decoded from the served bytes as the page lays them out."""
    m = p.meta
    k4 = 4 * m["layers"]
    n, pair = m["n_views"] * m["n_lights"], 3 * k4
    rows = np.frombuffer(p.files["U.bin"], "<f2").astype(np.float32).reshape(m["u_height"], 4 * m["u_width"])
    u = rows[:, : m["u_pairs_per_row"] * pair].reshape(-1, pair)[:n]
    levels = []
    for lv in m["levels"]:
        raw = np.frombuffer(resolve(p.files[lv["file"]]), "<f2").astype(np.float32)
        assert raw.size * 2 == lv["bytes"] == len(p.files[lv["file"]])
        layers = raw.reshape(m["layers"], lv["height"], lv["width"], 4)
        levels.append(layers.transpose(0, 3, 1, 2).reshape(k4, lv["height"], lv["width"]))
    return u.reshape(m["n_views"], m["n_lights"], 3, k4), levels


def test_served_halves_rebuild_the_btf(prepared, wood_btf):
    btf = CompressedBTF(wood_btf)
    u, levels = served_arrays(prepared[0])
    for v, li in [(0, 0), (3, 7), (12, 5)]:
        ref = btf.image(v, li)
        got = np.exp(np.einsum("ck,khw->hwc", u[v, li], levels[0])) - btf.eps
        assert np.sqrt(np.mean((got - ref) ** 2)) <= HALF_FLOAT_REL_RMS * np.sqrt(np.mean(ref**2))


@pytest.fixture(scope="module")
def odd_btf(tmp_path_factory):
    """A random BTF of 301 x 263 texels and k = 5 (not a multiple of 4): three pyramid levels, odd sizes."""
    rng = np.random.default_rng(7)
    dirs = sampling("dome1-13").directions
    path = tmp_path_factory.mktemp("odd") / "odd.btf"
    sv = rng.normal(size=(5, 301, 263)).astype(np.float32)
    with BTFWriter(path, rng.normal(size=(13, 13, 3, 5)) * 0.2, (301, 263), dirs, dirs, 1e-3) as w:
        w.SV[:] = sv
    return path, sv


def reference_downsample(sv):
    """Mean over rows {2i, min(2i + 1, h - 1)} and columns alike."""
    k, h, w = sv.shape
    r0, c0 = np.arange(0, h, 2), np.arange(0, w, 2)
    r1, c1 = np.minimum(r0 + 1, h - 1), np.minimum(c0 + 1, w - 1)
    return (sv[:, r0][:, :, c0] + sv[:, r1][:, :, c0] + sv[:, r0][:, :, c1] + sv[:, r1][:, :, c1]) / 4


def test_pyramid_levels_are_two_by_two_means(odd_btf):
    path, sv = odd_btf
    p = prepare(path, progress=False)
    u, levels = served_arrays(p)
    assert [(lv["height"], lv["width"]) for lv in p.meta["levels"]] == [(301, 263), (151, 132), (76, 66)]
    assert p.meta["components"] == 5 and p.meta["layers"] == 2
    scale = np.abs(sv.reshape(5, -1)).max(axis=1)
    np.testing.assert_allclose(u[..., :5] / scale, CompressedBTF(path).U, rtol=LEVEL_TOLERANCE, atol=1e-6)
    expected = sv / scale[:, None, None]
    for level in levels:
        np.testing.assert_allclose(level[:5], expected, atol=LEVEL_TOLERANCE)
        assert not level[5:].any()
        expected = reference_downsample(expected)


def test_a_level_is_made_once_when_first_served(odd_btf):
    """The half floats of a level are made on the first request, once, however many ask at the same time."""
    level = prepare(odd_btf[0], progress=False).files["SV0.bin"]
    assert isinstance(level, Deferred) and len(level) == 8 * 301 * 263 * 2
    with ThreadPoolExecutor(4) as pool:
        made = list(pool.map(lambda _: resolve(level), range(8)))
    assert all(m is made[0] for m in made) and len(made[0]) == len(level)


def shader_weights(table, samples, n_hull, q):
    """float32 emulation of the page's weightsOf (viewer/static/shaders.js) for unit directions q (n, 3)."""
    size = table.shape[0]
    disk = samples[0, :, :2]
    hull = samples[2, :n_hull, :2].astype(int)
    out_i, out_w = [], []
    for d in q.astype(np.float32):
        r = np.arccos(np.clip(d[2], -1, 1)) / (np.pi / 2)
        length = np.hypot(d[0], d[1])
        p = r * d[:2] / length if length > 1e-12 else np.zeros(2, np.float32)
        cell = np.clip(np.floor((p * 0.5 + 0.5) * size).astype(int), 0, size - 1)
        idx = None
        for n in range(9):
            off = (0, 0) if n == 0 else ((n - 1) % 3 - 1, (n - 1) // 3 - 1)
            cx, cy = np.clip(cell + off, 0, size - 1)
            e = table[cy, cx]
            if e[3] != CELL_TRIANGLE:
                continue
            a, b, c = disk[e[0]], disk[e[1]], disk[e[2]]
            det = (b[0] - a[0]) * (c[1] - a[1]) - (c[0] - a[0]) * (b[1] - a[1])
            wb = ((p[0] - a[0]) * (c[1] - a[1]) - (c[0] - a[0]) * (p[1] - a[1])) / det
            wc = ((b[0] - a[0]) * (p[1] - a[1]) - (p[0] - a[0]) * (b[1] - a[1])) / det
            bary = np.array([1 - wb - wc, wb, wc])
            if bary.min() >= -1e-6:
                idx, w = e[:3], np.maximum(bary, 0)
                break
        if idx is None:
            best, best_clamped = np.inf, True
            for i0, i1 in hull:
                a, ab = disk[i0], disk[i1] - disk[i0]
                s = np.dot(p - a, ab) / np.dot(ab, ab)
                t = np.clip(s, 0, 1)
                dist = np.linalg.norm(p - a - t * ab)
                if dist < best - EDGE_TIE or (dist < best + EDGE_TIE and best_clamped and s == t):
                    best, best_clamped, idx, w = dist, s != t, np.array([i0, i1, 0]), np.array([1 - t, t, 0])
        w = np.where(w < 1e-9, 0, w)
        out_i.append(idx)
        out_w.append(w / w.sum())
    return np.array(out_i), np.array(out_w)


@pytest.mark.parametrize("name", ["dome1-13", "dome1-25", "dome1"])
def test_lookup_weights_match_interpolation_weights(name, rng):
    """Random directions, plus every sample and points on the hull's edges and outside it."""
    s = sampling(name)
    table, samples, n_hull = direction_lookup(s.directions)
    q = np.concatenate(
        [
            from_theta_phi(np.degrees(np.arccos(rng.uniform(0, 1, 400))), rng.uniform(0, 360, 400)),
            s.directions,
            from_theta_phi(rng.uniform(70, 90, 100), rng.uniform(0, 360, 100)),
        ]
    )
    got_i, got_w = shader_weights(table, samples, n_hull, q)
    ref_i, ref_w = Sampling.from_directions(name, s.directions).interpolation_weights(q)
    dense = np.zeros((len(q), len(s))), np.zeros((len(q), len(s)))
    for dense_w, i, w in zip(dense, (got_i, ref_i), (got_w, ref_w)):
        np.add.at(dense_w, (np.arange(len(q))[:, None], i), w)
    np.testing.assert_allclose(dense[0], dense[1], atol=WEIGHT_TOLERANCE)


def test_measurement_is_refused_naming_compress(capsys, wood_measurement):
    assert_one_line_error(capsys, "view", wood_measurement.path, "--no-browser", match="btfdome compress")


def test_ubo2014_file_is_refused_naming_import(capsys, wood_btf, tmp_path):
    export_ubo2014(CompressedBTF(wood_btf), tmp_path / "wood.ubo", progress=False)
    assert_one_line_error(capsys, "view", tmp_path / "wood.ubo", "--no-browser", match="btfdome import")


@pytest.mark.parametrize(
    "args, match",
    [(["missing.btf"], "no such file"), (["{btf}", "--port", "70000"], "--port"), (["{btf}", "--geometry", "x"], "")],
)
def test_bad_input_is_one_line_error(capsys, wood_btf, args, match):
    assert_one_line_error(capsys, "view", *[a.format(btf=wood_btf) for a in args], "--no-browser", match=match)


def test_export_writes_the_site(capsys, wood_btf, wood_btf_k4, tmp_path):
    out = tmp_path / "site"
    result = run_json(capsys, "view", wood_btf, wood_btf_k4, "--export", out)
    names = {str(p.relative_to(out)) for p in out.rglob("*") if p.is_file()}
    assert result["files"] == len(names) and {"index.html", "viewer.js", "btf/1/SV0.bin"} <= names
    assert [b["name"] for b in json.loads((out / "btfdome-site.json").read_text())["btfs"]] == [
        "wood.btf",
        "wood-k4.btf",
    ]
    assert json.loads((out / "btfdome-site.json").read_text())["opening"] == {"geometry": "plane"}
    assert_one_line_error(capsys, "view", wood_btf, "--export", out, match="exists")
    run_json(capsys, "view", wood_btf, "--export", out, "--overwrite", "--geometry", "cloth")
    assert not (out / "btf" / "1").exists()
    assert json.loads((out / "btfdome-site.json").read_text())["opening"] == {"geometry": "cloth"}


def test_an_exported_site_is_served_again_as_it_is(capsys, prepared, tmp_path, wood_btf):
    export_site(prepared, tmp_path / "site")
    files = read_site(tmp_path / "site")
    assert {name: bytes(data) for name, (_, data) in files.items()} == {
        name: bytes(resolve(data)) for name, (_, data) in site_files(prepared).items()
    }
    assert_one_line_error(capsys, "view", tmp_path / "site", wood_btf, "--no-browser", match="served alone")
    (tmp_path / "site" / "btf" / "1" / "U.bin").unlink()
    assert_one_line_error(capsys, "view", tmp_path / "site", "--no-browser", match="not a complete viewer site")
