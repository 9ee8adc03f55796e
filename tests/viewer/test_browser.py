"""The page in a real browser (headless Chromium, software WebGL2): it draws what `btfdome render` computes,
turns under a drag, wraps the BTF on a sphere and a cylinder, compares two BTFs and works as a static export.

Skipped, with one line, where Debian's chromium and chromium-driver or selenium are not installed.
"""

import functools
import http.server
import threading

import numpy as np
import pytest

from btfcore.directions import Sampling, from_theta_phi, sampling, to_theta_phi
from synthesis.btf import BTFWriter, CompressedBTF
from synthesis.render import auto_exposure, render_flat, tonemap
from viewer import ViewerServer, export_site, prepare, site_files
from viewer.browser import browser_missing, canvas_pixels, element_pixels, headless_chromium, wait_ready

#: The page's screenshot against `btfdome render`'s PNG: RMS difference over RMS value, 8-bit sRGB.
REL_RMS_TOLERANCE = 0.02
#: One pixel of the page against another computed the same way in another geometry (8-bit levels).
PIXEL_LEVELS = 3
#: The shared-directions program against the per-pixel one (8-bit levels; float32 against double weights).
SHARED_LEVELS = 1
#: The page's direction weights against Sampling.interpolation_weights (the samples' disk positions are float32).
PAGE_WEIGHT_TOLERANCE = 1e-5

#: Five view/light pairs (THETA,PHI degrees): on and between samples, inside and outside the hull.
PAIRS = [("0,0", "30,60"), ("20,30", "40,100"), ("35,200", "10,300"), ("50,120", "60,45"), ("15,330", "70,170")]

pytestmark = pytest.mark.skipif(browser_missing() is not None, reason=f"no headless browser: {browser_missing()}")


@pytest.fixture(scope="module")
def driver():
    d = headless_chromium()
    yield d
    d.quit()


@pytest.fixture(scope="module")
def server(prepared):
    with ViewerServer(site_files(prepared)) as s:
        yield s


@pytest.fixture(scope="module")
def page(driver, server):
    """Open the page once (the shader compiles once); `show(query)` then moves it to another state."""
    driver.get(server.url + "?geometry=texels&btf=0")
    wait_ready(driver)

    def show(query):
        driver.execute_script("window.btfdomeSet(arguments[0])", query)
        wait_ready(driver)
        return element_pixels(driver)

    return show


def angles(text):
    return from_theta_phi(*(float(v) for v in text.split(",")))


def rel_rms(got, ref):
    got, ref = got.astype(np.float64), ref.astype(np.float64)
    return np.sqrt(np.mean((got - ref) ** 2)) / np.sqrt(np.mean(ref**2))


@pytest.mark.parametrize("view, light", PAIRS)
def test_texels_screenshot_equals_btfdome_render(page, wood_btf, view, light):
    image = render_flat(CompressedBTF(wood_btf), angles(view), angles(light))
    exposure = auto_exposure(image)
    got = page(f"?geometry=texels&view={view}&light={light}&exposure={exposure!r}&btf=0")
    ref = tonemap(image, exposure)
    assert got.shape == ref.shape
    assert rel_rms(got, ref) <= REL_RMS_TOLERANCE


def test_auto_exposure_is_renders(page, wood_btf):
    image = render_flat(CompressedBTF(wood_btf), angles("20,30"), angles("40,100"))
    got = page("?geometry=texels&view=20,30&light=40,100&exposure=auto&btf=0")
    assert rel_rms(got, tonemap(image)) <= REL_RMS_TOLERANCE


def test_nearest_sample_mode_is_the_nearest_measured_image(page, wood_btf):
    btf = CompressedBTF(wood_btf)
    v, li = sampling("dome1-13").nearest(angles("20,30")), sampling("dome1-13").nearest(angles("40,100"))
    image = btf.image(int(v), int(li))
    got = page(f"?geometry=texels&view=20,30&light=40,100&interp=nearest&exposure={auto_exposure(image)!r}&btf=0")
    assert rel_rms(got, tonemap(image, auto_exposure(image))) <= REL_RMS_TOLERANCE


def local_frame(geometry, point):
    """Rows: tangent, bitangent, normal at a surface point (the shader's frames)."""
    if geometry == "sphere":
        n = point / np.linalg.norm(point)
        lon = np.arctan2(n[0], n[2])
    else:
        lon = np.arctan2(point[0], point[2])
        n = np.array([np.sin(lon), 0.0, np.cos(lon)])
    t = np.array([np.cos(lon), 0.0, -np.sin(lon)])
    return np.stack([t, np.cross(n, t), n]), lon


@pytest.mark.parametrize("geometry", ["sphere", "cylinder"])
def test_sphere_and_cylinder_centre_pixel_is_the_planes_at_its_local_angles(page, prepared, geometry):
    """The centre pixel of an odd-sized view lies on the ray through the origin along the view direction."""
    view, light, size = angles("25,45"), angles("30,60"), 65
    h, w = prepared[0].meta["height"], prepared[0].meta["width"]
    if geometry == "sphere":
        point = view
        frame, lon = local_frame(geometry, point)
        col, row = (np.degrees(lon) / 360 + 0.5) * w, (0.5 - np.degrees(np.arcsin(point[1])) / 180) * h
    else:
        point = view / np.hypot(view[0], view[2])
        frame, lon = local_frame(geometry, point)
        col, row = (np.degrees(lon) / 180 + 0.5) * w, (1 - point[1]) / 2 * h
    got = page(f"?geometry={geometry}&view=25,45&light=30,60&size={size}&exposure=2&btf=0")
    assert got.shape == (size, size, 3) and got.std() > 0
    (tv, pv), (tl, pl) = (to_theta_phi(frame @ d) for d in (view, light))
    flat = page(f"?geometry=texels&view={float(tv)!r},{float(pv)!r}&light={float(tl)!r},{float(pl)!r}&exposure=2&btf=0")
    centre = got[size // 2, size // 2].astype(int)
    assert np.abs(centre - flat[int(row), int(col)]).max() <= PIXEL_LEVELS, (centre, flat[int(row), int(col)])


@pytest.mark.parametrize(
    "query",
    [
        "geometry=texels&view=20,30&light=40,100",
        "geometry=texels&view=50,120&light=60,45",
        "geometry=texels&view=15,330&light=70,170&interp=nearest",
        "geometry=plane&view=35,200&light=10,300&size=96",
    ],
)
def test_shared_directions_program_equals_the_per_pixel_one(page, query):
    """Texels and plane: one interpolation per frame, U rows compiled in; shader=pixel: per pixel, as the sphere."""
    shared = page(f"?{query}&exposure=2&btf=0")
    per_pixel = page(f"?{query}&exposure=2&btf=0&shader=pixel")
    assert shared.std() > 0
    assert np.abs(shared.astype(int) - per_pixel).max() <= SHARED_LEVELS


@pytest.mark.parametrize("which", ["views", "lights"])
def test_page_weights_are_interpolation_weights(driver, page, which, rng):
    """viewer.js's weights (the shared program's directions): random, sample and outside-the-hull directions."""
    s = sampling("dome1-13")
    q = np.concatenate(
        [
            from_theta_phi(np.degrees(np.arccos(rng.uniform(0, 1, 150))), rng.uniform(0, 360, 150)),
            s.directions,
            from_theta_phi(rng.uniform(70, 90, 50), rng.uniform(0, 360, 50)),
        ]
    )
    got = driver.execute_script(
        "const g = window.btfdomeViewer.btfs[0];"
        "return arguments[0].map((d) => [g.weights(arguments[1], d, false), g.weights(arguments[1], d, true)]);",
        q.tolist(),
        which,
    )
    ref_i, ref_w = Sampling.from_directions("dome1-13", s.directions).interpolation_weights(q)
    dense = np.zeros((2, len(q), len(s)))
    for row, ((gi, gw), _) in enumerate(got):
        np.add.at(dense[0, row], gi, gw)
    np.add.at(dense[1], (np.arange(len(q))[:, None], ref_i), ref_w)
    np.testing.assert_allclose(dense[0], dense[1], atol=PAGE_WEIGHT_TOLERANCE)
    assert [g[1][0][0] for g in got] == list(s.nearest(q))


@pytest.fixture(scope="module")
def levels_page(tmp_path_factory):
    """A random BTF of 300 x 300 texels, k = 4: SV levels 300, 150 and 75 texels wide, in a browser of its
    own; `show(query)` opens it afresh (the page loads only what the state needs)."""
    rng = np.random.default_rng(5)
    dirs = sampling("dome1-13").directions
    path = tmp_path_factory.mktemp("levels") / "levels.btf"
    with BTFWriter(path, rng.normal(size=(13, 13, 3, 4)) * 0.2, (300, 300), dirs, dirs, 1e-3) as w:
        w.SV[:] = rng.normal(size=(4, 300, 300)).astype(np.float32)
    driver = headless_chromium()
    try:
        with ViewerServer(site_files([prepare(path, progress=False)])) as server:

            def show(query):
                driver.get(server.url + query)
                wait_ready(driver)
                return driver.execute_script(
                    "return [window.btfdomeState.level, [...window.btfdomeViewer.btfs[0].levels.keys()]]"
                )

            yield show
    finally:
        driver.quit()


@pytest.mark.parametrize(
    "query, level",
    [
        ("geometry=plane&size=75", 2),  # four texels per pixel: the 75-texel level
        ("geometry=plane&size=150", 1),  # two texels per pixel
        ("geometry=sphere&size=96", 0),  # 300 texels around the sphere, 96 pixels across half of it
        ("geometry=texels&zoom=0.5", 1),
        ("geometry=plane&size=300&lod=2", 2),
    ],
)
def test_the_page_draws_the_level_that_matches_the_view(levels_page, query, level):
    """The coarsest level first (a preview), then the level of at least one texel per pixel, and no other."""
    drawn, loaded = levels_page(f"?{query}&view=20,30&light=40,100&btf=0")
    assert drawn == level and sorted(loaded) == sorted({2, level})


def test_cloth_renders(page):
    got = page("?geometry=cloth&view=40,0&light=30,60&size=96&btf=0")
    assert got.shape == (96, 96, 3) and got.std() > 0


def test_drag_turns_the_object(driver, page):
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By

    before = page("?geometry=plane&view=20,0&light=30,60&size=128&exposure=2&btf=0")
    text = driver.find_element(By.ID, "angles").text
    canvas = driver.find_element(By.ID, "view")
    ActionChains(driver).move_to_element(canvas).click_and_hold().move_by_offset(40, 30).release().perform()
    wait_ready(driver)
    after = element_pixels(driver)
    state = driver.execute_script("return window.btfdomeState")
    assert state["view"] != [20, 0] and driver.find_element(By.ID, "angles").text != text
    assert "view=" in driver.current_url and "view=20%2C0" not in driver.current_url
    assert np.abs(after.astype(int) - before).mean() > 1


def test_side_by_side_wipe_and_difference(page):
    q = "?geometry=texels&view=20,30&light=40,100&exposure=2"
    a, b = page(q + "&btf=0"), page(q + "&btf=1")
    side = page(q + "&btf=0&compare=side&with=1")
    assert side.shape == (a.shape[0], 2 * a.shape[1], 3)
    np.testing.assert_array_equal(side[:, : a.shape[1]], a)
    np.testing.assert_array_equal(side[:, a.shape[1] :], b)
    wipe = page(q + "&btf=0&compare=wipe&with=1&wipe=0.25")
    cut = a.shape[1] // 4
    np.testing.assert_array_equal(wipe[:, :cut], a[:, :cut])
    np.testing.assert_array_equal(wipe[:, cut:], b[:, cut:])
    assert not page(q + "&btf=0&compare=diff&with=0").any()
    assert page(q + "&btf=0&compare=diff&with=1").mean() > 0.5
    assert np.abs(a.astype(int) - b).mean() > 0.5


def test_static_export_shows_the_same(driver, server, page, prepared, tmp_path):
    query = "?geometry=texels&view=20,30&light=40,100&exposure=2&btf=0"
    live = page(query)
    export_site(prepared, tmp_path / "site")
    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(tmp_path / "site"))
    handler.log_message = lambda *a: None
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=httpd.serve_forever, daemon=True)
    thread.start()
    try:
        driver.get(f"http://127.0.0.1:{httpd.server_address[1]}/index.html{query}")
        wait_ready(driver)
        np.testing.assert_array_equal(canvas_pixels(driver), live)
        # `btfdome view --export --geometry sphere`: the page opens on the sphere where its URL names none
        # (the option was ignored for exports: a newcomer's trial)
        sphere = page("?geometry=sphere&view=20,30&light=40,100&exposure=2&btf=0")
        export_site(prepared, tmp_path / "site", overwrite=True, geometry="sphere")
        driver.get(f"http://127.0.0.1:{httpd.server_address[1]}/index.html?view=20,30&light=40,100&exposure=2&btf=0")
        wait_ready(driver)
        np.testing.assert_array_equal(canvas_pixels(driver), sphere)
    finally:
        httpd.shutdown()
        httpd.server_close()
        thread.join()
        driver.get(server.url + query)  # back to the served page, for the module's other tests
        wait_ready(driver)
