"""UBO2014 (DFMF) import and export, checked against a small independent decoder written from docs/formats.md."""

import json
import re
import struct

import numpy as np
import pytest
from distributed import Client, LocalCluster

from acquisition.measurement import Region
from btfcore.errors import FormatError, InputError
from pipeline.cli import main
from synthesis.btf import CompressedBTF
from synthesis.compress import compress
from synthesis.ubo2014 import (
    DRR_EPS,
    UBO2014File,
    decode_color_model,
    encode_color_model,
    export_ubo2014,
    import_ubo2014,
)

#: Unit roundoff of half floats (11-bit significand) and their smallest normal magnitude.
HALF_UNIT_ROUNDOFF = 2.0**-11
HALF_SMALLEST_NORMAL = 2.0**-14
#: Relative slack for float32 products on top of the half-float rounding bound.
FLOAT32_RTOL = 1e-5
#: The Bonn YUV matrix has 5-6 significant digits; RGB -> YUV -> RGB agrees to this.
YUV_ROUND_TRIP_ATOL = 1e-4
#: A full-rank re-fit of decoded radiance reproduces it to float32 round-off, relative to the peak.
FULL_RANK_REFIT_RTOL = 1e-3
#: Worst-image relative RMS of the default export (model 11) of the wood fixture (or a corner) at k = 12, half
#: floats (measured 0.14%; model 0 needs k = 64 for the same).
REFIT_EXPORT_RMS = 0.003
#: A full-rank import adds float32 round-off and the clipping of negative values to the export's error.
ROUND_TRIP_SLACK = 0.05
ROUND_TRIP_ATOL = 1e-4


# --- an independent reader and writer of the byte layout, written from docs/formats.md ---------------


def _read_dfmf(path):
    """Parse a DFMF file with struct only; returns a dict of header fields and per-channel factors."""
    data = path.read_bytes()
    pos = 0

    def take(fmt):
        nonlocal pos
        values = struct.unpack_from("<" + fmt, data, pos)
        pos += struct.calcsize("<" + fmt)
        return values if len(values) > 1 else values[0]

    assert data[:10] == b"!DFMF08FCR"
    pos = 10
    start = pos
    size, version = take("II")
    take("80s80s80s")
    ppmm = take("f")
    take("3f")
    cosine = take("I") if version > 1 else 0
    if version > 2:
        n = take("I")
        pos += n  # the XML string
    if version > 3:
        for _ in range(take("I")):
            n = take("I")
            pos += n  # a channel name
    assert pos - start == size
    n_views = take("I")
    views, lights = [], None
    for _ in range(n_views):
        views.append(take("2f"))
        n = take("I")
        ls = [take("2f") for _ in range(n)]
        lights = lights or ls
    width, height, n_rot = take("III")
    pos += 36 * n_rot
    take("I")
    model = take("i")
    mean, matrix = take("3f"), take("9f")
    channels = []
    for _ in range(3):
        scalar, k, rows, cols = take("BIII")
        dt = {2: "<f2", 4: "<f4", 8: "<f8"}[scalar]
        S = np.frombuffer(data, dt, k, pos)
        pos += k * scalar
        U = np.frombuffer(data, dt, rows * k, pos).reshape(rows, k)
        pos += rows * k * scalar
        SxV = np.frombuffer(data, dt, cols * k, pos).reshape(cols, k)
        pos += cols * k * scalar
        channels.append((S, U.astype(np.float64), SxV.astype(np.float64)))
    assert pos == len(data)
    return dict(
        views=np.array(views),
        lights=np.array(lights),
        width=width,
        height=height,
        model=model,
        channels=channels,
        cosine=cosine,
        ppmm=ppmm,
        mean=mean,
        matrix=matrix,
    )


def _sph(angles):
    t, p = np.asarray(angles, np.float64).T
    return np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], axis=1)


def _render_log_rgb(f, view, light):
    """Image (H, W, 3) of a colour-model-12 file the way the Bonn readers decode it (eps = 1e-5)."""
    lv = view * len(f["lights"]) + light
    chans = [np.exp(SxV @ U[lv]) - 1e-5 for _, U, SxV in f["channels"]]
    # Texel rows run bottom-up in the file (as btf.hh reads it and the Bonn database's files hold them).
    return np.stack(chans, axis=-1).reshape(f["height"], f["width"], 3)[::-1]


def _write_dfmf(
    path,
    views,
    lights,
    size,
    channels,
    model,
    *,
    scalar=4,
    cosine=0,
    mean=(0, 0, 0),
    matrix=None,
    signature=b"!DFMF08FCR",
):
    """Write a DFMF file from (U (rows, k), SxV (texels, k)) per channel, version-3 header (no channel names)."""
    h, w = size
    dt = {2: "<f2", 4: "<f4"}[scalar]
    meta = struct.pack("<80s80s80sf3fII", b"test", b"", b"", 10.0, 1, 1, 1, cosine, 0)
    out = bytearray(signature) + struct.pack("<II", 8 + len(meta), 3) + meta
    th = lambda d: [np.arccos(d[2]), np.arctan2(d[1], d[0])]
    out += struct.pack("<I", len(views))
    for v in views:
        out += struct.pack("<2f", *th(v)) + struct.pack("<I", len(lights))
        out += b"".join(struct.pack("<2f", *th(l)) for l in lights)
    out += struct.pack("<III", w, h, 0)
    out += struct.pack(
        "<Ii3f9f",
        max(U.shape[1] for U, _ in channels),
        model,
        *mean,
        *(np.eye(3) if matrix is None else matrix).ravel(),
    )
    for U, SxV in channels:
        k = U.shape[1]
        out += struct.pack("<BIII", scalar, k, len(U), len(SxV))
        out += np.ones(k, dt).tobytes() + np.asarray(U, dt).tobytes() + np.asarray(SxV, dt).tobytes()
    path.write_bytes(bytes(out))
    return path


def _factor(values, k=None):
    """Exact (full or truncated) factorization of a (rows, texels) matrix: U (rows, k), SxV (texels, k)."""
    u, s, vt = np.linalg.svd(values, full_matrices=False)
    k = k or len(s)
    return u[:, :k], (s[:k, None] * vt[:k]).T


# --- tests ------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def wood_btf(wood_measurement, tmp_path_factory):
    path = tmp_path_factory.mktemp("ubo") / "wood.btf"
    compress(wood_measurement, path, components=12, progress=False)
    return CompressedBTF(path)


@pytest.mark.parametrize("dtype", ["half", "single"])
def test_export_then_import_gives_back_the_same_btf(wood_btf, tmp_path, dtype):
    stats = export_ubo2014(wood_btf, tmp_path / "w.ubo", color_model=12, dtype=dtype, progress=False)
    back = import_ubo2014(tmp_path / "w.ubo", tmp_path / "back.btf", progress=False)
    assert back["mode"] == "exact" and back["components"] == wood_btf.components == stats["components"]
    b = CompressedBTF(tmp_path / "back.btf")
    as_stored = np.float16 if dtype == "half" else np.float32
    # The factors come back exactly as the file holds them: our float32 values rounded to the file's type.
    np.testing.assert_array_equal(b.U, wood_btf.U.astype(as_stored).astype(np.float32))
    np.testing.assert_array_equal(np.asarray(b.SV[:]), np.asarray(wood_btf.SV[:]).astype(as_stored).astype(np.float32))
    assert b.eps == wood_btf.eps and b.SV.shape == wood_btf.SV.shape
    np.testing.assert_allclose(b.view_dirs, wood_btf.view_dirs, atol=1e-6)
    np.testing.assert_allclose(b.light_dirs, wood_btf.light_dirs, atol=1e-6)


def test_images_decoded_by_an_independent_reader_match_ours(wood_btf, tmp_path):
    export_ubo2014(wood_btf, tmp_path / "w.ubo", color_model=12, dtype="half", progress=False)
    f = _read_dfmf(tmp_path / "w.ubo")
    assert f["model"] == 12 and (f["height"], f["width"]) == (wood_btf.height, wood_btf.width)
    np.testing.assert_allclose(_sph(f["views"]), wood_btf.view_dirs, atol=1e-6)
    np.testing.assert_allclose(_sph(f["lights"]), wood_btf.light_dirs, atol=1e-6)
    sv = np.asarray(wood_btf.SV[:], np.float64).reshape(wood_btf.components, -1)
    for view, light in [(0, 0), (3, 7), (12, 12)]:
        theirs = _render_log_rgb(f, view, light)
        ours = wood_btf.image(view, light)
        # Half-float rounding of each factor bounds the log error per texel; the readers' eps is 1e-5, ours is
        # carried in the file's XML, so they see our radiance shifted by (eps - 1e-5).
        u = np.abs(wood_btf.U[view, light].astype(np.float64))  # (3, k)
        du = np.maximum(HALF_UNIT_ROUNDOFF * u, HALF_UNIT_ROUNDOFF * HALF_SMALLEST_NORMAL)
        ds = np.maximum(HALF_UNIT_ROUNDOFF * np.abs(sv), HALF_UNIT_ROUNDOFF * HALF_SMALLEST_NORMAL)
        log_bound = (u @ ds + du @ np.abs(sv)).T.reshape(ours.shape)
        bound = (ours + wood_btf.eps) * (np.expm1(log_bound) + FLOAT32_RTOL) + abs(wood_btf.eps - 1e-5)
        assert np.all(np.abs(theirs - ours) <= bound), float(np.max(np.abs(theirs - ours) - bound))


def test_per_channel_factors_import_exactly_into_a_block_basis(tmp_path, rng, dome13):
    views, lights, size = dome13[:4], dome13[:5], (6, 7)
    rows, texels = len(views) * len(lights), size[0] * size[1]
    ks = (5, 3, 2)
    channels = [(rng.normal(0, 0.3, (rows, k)), rng.normal(0, 0.5, (texels, k))) for k in ks]
    _write_dfmf(tmp_path / "c.ubo", views, lights, size, channels, model=12)
    stats = import_ubo2014(tmp_path / "c.ubo", tmp_path / "c.btf", progress=False)
    assert stats["mode"] == "exact" and stats["components"] == sum(ks)
    b = CompressedBTF(tmp_path / "c.btf")
    assert b.eps == DRR_EPS
    f = _read_dfmf(tmp_path / "c.ubo")
    for view, light in [(0, 0), (3, 4), (1, 2)]:
        np.testing.assert_allclose(b.image(view, light), _render_log_rgb(f, view, light), rtol=FLOAT32_RTOL)
    # Channel c uses only its own block of the joint basis.
    assert np.all(b.U[:, :, 0, 5:] == 0) and np.all(b.U[:, :, 1, :5] == 0) and np.all(b.U[:, :, 2, :8] == 0)


def _rgb_to(model, rgb, eps=DRR_EPS, matrix=None, mean=None):
    """Forward colour transforms from their textbook definitions (independent of the module's inverse ones)."""
    r, g, b = rgb
    y = 0.299 * r + 0.587 * g + 0.114 * b
    u, v = 0.436 / (1 - 0.114) * (b - y), 0.615 / (1 - 0.299) * (r - y)  # BT.601 with U_max, V_max
    if model == 0:
        return rgb
    if model == 1:
        return np.stack([y, u, v])
    if model == 3:
        return np.tensordot(np.linalg.inv(matrix).T, rgb - np.reshape(mean, (3, 1)), 1)
    if model == 4:
        return np.stack([r / 4 + g / 2 + b / 4, r / 2 - b / 2, -r / 4 + g / 2 - b / 4])
    if model == 9:
        return np.stack([np.log(y + eps), u, v])
    if model == 11:
        return np.stack([np.log(y + eps), u / (y + eps), v / (y + eps)])
    if model == 12:
        return np.log(rgb + eps)
    raise AssertionError(model)


@pytest.mark.parametrize("model", [0, 1, 3, 4, 9, 11, 12])
def test_colour_models_invert_their_textbook_forward_transforms(rng, model):
    rgb = rng.uniform(0.01, 2.0, (3, 50))
    matrix = np.linalg.qr(rng.normal(size=(3, 3)))[0] * [1.0, 0.5, 0.25]
    mean = rng.uniform(0, 1, 3)
    c = _rgb_to(model, rgb, matrix=matrix, mean=mean)
    back = decode_color_model(c, model, mean, matrix)
    assert back.dtype == np.float32 and back.shape == rgb.shape
    np.testing.assert_allclose(back, rgb, rtol=FLOAT32_RTOL, atol=YUV_ROUND_TRIP_ATOL)


def test_a_ylog_file_is_decoded_and_refitted(tmp_path, rng, dome13):
    views, lights, size = dome13[:3], dome13[:4], (9, 10)
    rows, texels = len(views) * len(lights), size[0] * size[1]
    rgb = np.exp(rng.normal(0, 0.2, (3, rows, 2)) @ rng.normal(0, 1, (2, texels))) * 0.3  # positive radiance
    channels = [_factor(x) for x in _rgb_to(11, rgb)]
    _write_dfmf(tmp_path / "y.ubo", views, lights, size, channels, model=11)
    src = UBO2014File(tmp_path / "y.ubo")
    decoded = src.read_region(Region.full(*size))  # (nv, nl, h, w, 3)
    expected = rgb.reshape(3, len(views), len(lights), *size).transpose(1, 2, 3, 4, 0)[:, :, ::-1]  # bottom-up
    np.testing.assert_allclose(decoded, expected, rtol=1e-4, atol=YUV_ROUND_TRIP_ATOL)
    full_rank = rows * 3
    stats = import_ubo2014(tmp_path / "y.ubo", tmp_path / "y.btf", components=full_rank, progress=False)
    assert stats["mode"] == "refit" and stats["components"] == full_rank and stats["color_model"] == 11
    b = CompressedBTF(tmp_path / "y.btf")
    refit = b.read_region(Region.full(*size))
    assert np.abs(refit - expected).max() <= FULL_RANK_REFIT_RTOL * expected.max()


def test_the_refit_runs_on_a_dask_cluster_with_the_same_result(tmp_path, rng, dome13):
    views, lights, size = dome13[:3], dome13[:3], (20, 24)
    rows, texels = len(views) * len(lights), size[0] * size[1]
    rgb = np.exp(rng.normal(0, 0.2, (3, rows, 3)) @ rng.normal(0, 1, (3, texels))) * 0.2
    _write_dfmf(tmp_path / "y.ubo", views, lights, size, [_factor(x, 6) for x in _rgb_to(9, rgb)], model=9)
    options = dict(components=5, progress=False)
    local = import_ubo2014(
        tmp_path / "y.ubo", tmp_path / "local.btf", compress_options={"method": "randomized"}, **options
    )
    with (
        LocalCluster(n_workers=2, threads_per_worker=1, processes=False, dashboard_address=":0") as cluster,
        Client(cluster) as client,
    ):
        remote = import_ubo2014(
            tmp_path / "y.ubo",
            tmp_path / "remote.btf",
            compress_options={"method": "randomized", "client": client},
            **options,
        )
    assert remote["executor"].startswith("dask.distributed") and remote["mode"] == "refit"
    np.testing.assert_allclose(remote["singular_values"], local["singular_values"], rtol=FLOAT32_RTOL)
    a, b = CompressedBTF(tmp_path / "local.btf"), CompressedBTF(tmp_path / "remote.btf")
    np.testing.assert_allclose(a.image(2, 1), b.image(2, 1), rtol=FLOAT32_RTOL * 10, atol=1e-6)


def test_the_cosine_flag_divides_by_the_light_cosine(tmp_path, rng, dome13):
    views, lights, size = dome13[:2], dome13[[0, 5, 9]], (3, 4)
    rows, texels = len(views) * len(lights), size[0] * size[1]
    rgb = rng.uniform(0.1, 1.0, (3, rows, texels))
    cos = np.tile(lights[:, 2], len(views))[None, :, None]
    channels = [_factor(x) for x in rgb * cos]
    _write_dfmf(tmp_path / "cos.ubo", views, lights, size, channels, model=0, cosine=1)
    src = UBO2014File(tmp_path / "cos.ubo")
    assert not src.is_exact_log()
    img = src.image(1, 2)
    np.testing.assert_allclose(img, rgb[:, 1 * 3 + 2].T.reshape(*size, 3)[::-1], rtol=1e-4)


def _a_file(tmp_path, wood_btf):
    export_ubo2014(wood_btf, tmp_path / "good.ubo", color_model=12, dtype="half", progress=False)
    return (tmp_path / "good.ubo").read_bytes()


def _cli_error(capsys, *argv):
    assert main([str(a) for a in argv]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    return err


def test_truncated_foreign_and_unsupported_files_exit_2_with_one_line(tmp_path, wood_btf, capsys):
    good = _a_file(tmp_path, wood_btf)
    for cut in (len(good) - 10, 2000, 300, 12):
        (tmp_path / "cut.btf").write_bytes(good[:cut])
        assert "truncated" in _cli_error(capsys, "import", tmp_path / "cut.btf", "--out", tmp_path / "o.btf")
    xml_length_at = 10 + 8 + 3 * 80 + 4 + 12 + 4  # after signature, size, version, strings, ppmm, scale, cosine
    damaged = good[:xml_length_at] + struct.pack("<I", 0xFFFFFFF0) + good[xml_length_at + 4 :]
    (tmp_path / "damaged.btf").write_bytes(damaged)
    assert "truncated" in _cli_error(capsys, "import", tmp_path / "damaged.btf", "--out", tmp_path / "o.btf")
    (tmp_path / "foreign.btf").write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(100))
    assert "not a UBO2014 DFMF file" in _cli_error(
        capsys, "import", tmp_path / "foreign.btf", "--out", tmp_path / "o.btf"
    )
    (tmp_path / "fmf.btf").write_bytes(b"!FMF12FCER" + bytes(100))
    assert "another kind" in _cli_error(capsys, "import", tmp_path / "fmf.btf", "--out", tmp_path / "o.btf")
    (tmp_path / "long.btf").write_bytes(good + b"\0\0\0\0")
    assert "unexpected bytes" in _cli_error(capsys, "import", tmp_path / "long.btf", "--out", tmp_path / "o.btf")
    assert not (tmp_path / "o.btf").exists()


@pytest.mark.parametrize("model, name", [(2, "LAB"), (10, "Ylog_Ulog_Vlog"), (77, "unknown")])
def test_an_unsupported_colour_model_exits_2_naming_it(tmp_path, capsys, rng, dome13, model, name):
    channels = [(rng.normal(size=(4, 2)), rng.normal(size=(6, 2)))] * 3
    _write_dfmf(tmp_path / "m.btf", dome13[:2], dome13[:2], (2, 3), channels, model=model)
    err = _cli_error(capsys, "import", tmp_path / "m.btf", "--out", tmp_path / "o.btf")
    assert f"colour model {model}" in err and name in err and "not supported" in err
    with pytest.raises(FormatError):
        UBO2014File(tmp_path / "m.btf")


def test_export_and_import_commands(tmp_path, wood_btf, capsys):
    args = ["export", str(wood_btf.path), "--format", "ubo2014", "--color-model", "12"]
    assert main([*args, "--out", str(tmp_path / "w.ubo"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert (
        out["format"] == "ubo2014" and out["color_model"] == 12 and out["bytes"] == (tmp_path / "w.ubo").stat().st_size
    )
    assert main(["import", str(tmp_path / "w.ubo"), "--out", str(tmp_path / "r.btf"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["mode"] == "exact" and out["components"] == wood_btf.components
    # the colour space btfdome wrote into the file's XML comes back (it came back as "linear-rgb")
    assert CompressedBTF(tmp_path / "r.btf").color_space == wood_btf.color_space == "linear-rec709"
    assert "already exists" in _cli_error(capsys, "export", wood_btf.path, "--out", tmp_path / "w.ubo")
    assert main(["info", str(tmp_path / "w.ubo")]) == 0  # info describes it, and how to import it
    assert "UBO2014 (DFMF) file" in capsys.readouterr().out
    assert "it is a UBO2014 file: 'btfdome import w.ubo" in _cli_error(
        capsys, "render", tmp_path / "w.ubo", "--out", tmp_path / "r.png"
    )
    assert "re-fit" in _cli_error(
        capsys, "import", tmp_path / "w.ubo", "--out", tmp_path / "s.btf", "--components", "3"
    )
    assert "--texel-pitch-mm applies only to a folder of images" in _cli_error(
        capsys, "import", tmp_path / "w.ubo", "--out", tmp_path / "s.btf", "--texel-pitch-mm", "0.5"
    )
    assert "model 12 keeps" in _cli_error(capsys, *args, "--components", "3", "--out", tmp_path / "x.ubo")
    assert "--seed applies only to a re-fit" in _cli_error(capsys, *args, "--seed", "3", "--out", tmp_path / "x.ubo")
    assert "it is a UBO2014 file: 'btfdome import w.ubo" in _cli_error(
        capsys, "export", tmp_path / "w.ubo", "--out", tmp_path / "x.ubo"
    )
    err = _cli_error(capsys, "import", wood_btf.path, "--out", tmp_path / "i.btf")
    assert "is already a btfdome compressed BTF; import is not needed" in err, err
    assert not (tmp_path / "x.ubo").exists() and not (tmp_path / "i.btf").exists()


def test_the_default_export_is_colour_model_11_and_prints_its_error(tmp_path, wood_btf, capsys):
    assert main(["export", str(wood_btf.path), "--out", str(tmp_path / "d.ubo")]) == 0
    text = capsys.readouterr().out
    assert "colour model 11" in text and "re-fit error:" in text and "relative RMS" in text
    f = _read_dfmf(tmp_path / "d.ubo")
    assert f["model"] == 11 and all(U.shape[1] == wood_btf.components for _, U, _ in f["channels"])
    src = UBO2014File(tmp_path / "d.ubo")
    stored = {k.decode(): float(v) for k, v in re.findall(rb'(refit_\w+)="([^"]+)"', src.xml)}
    assert f"{100 * stored['refit_rms']:.3f}%" in text and stored["refit_rms"] <= stored["refit_worst_image_rms"]
    assert src.eps == DRR_EPS


def test_a_refit_export_round_trips_within_its_stated_error(tmp_path, wood_measurement):
    # A 32 x 24 corner keeps the full-rank import's SVD small.
    compress(wood_measurement, tmp_path / "c.btf", components=12, region=Region(0, 0, 32, 24), progress=False)
    truth = CompressedBTF(tmp_path / "c.btf")
    stats = export_ubo2014(truth, tmp_path / "r.ubo", progress=False)
    assert stats["color_model"] == 11 and stats["refit_worst_image_rms"] < REFIT_EXPORT_RMS
    # Import at full rank, so that what comes back is what the file holds (exact up to float32 round-off).
    rows = 3 * truth.n_views * truth.n_lights
    back = import_ubo2014(tmp_path / "r.ubo", tmp_path / "r.btf", components=rows, progress=False)
    assert back["mode"] == "refit"
    got = CompressedBTF(tmp_path / "r.btf")
    err = ref = 0.0
    for t in truth.tiles():
        a, b = got.read_region(t).astype(np.float64), truth.read_region(t).astype(np.float64)
        err, ref = err + ((a - b) ** 2).sum(), ref + (b**2).sum()
    assert np.sqrt(err / ref) <= stats["refit_rms"] * (1 + ROUND_TRIP_SLACK) + ROUND_TRIP_ATOL


def test_encode_inverts_decode_for_the_models_we_write(rng):
    rgb = rng.uniform(0.0, 2.0, (3, 50)).astype(np.float32)
    for model in (0, 11):
        back = decode_color_model(encode_color_model(rgb, model), model)
        np.testing.assert_allclose(back, rgb, rtol=1e-5, atol=YUV_ROUND_TRIP_ATOL)


def test_an_unknown_export_colour_model_is_refused(tmp_path, wood_btf):
    with pytest.raises(InputError, match="choose one of 11"):
        export_ubo2014(wood_btf, tmp_path / "x.ubo", color_model=9, progress=False)
