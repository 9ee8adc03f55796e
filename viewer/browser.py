"""Headless Chromium driven by selenium, for the viewer's tests, benchmarks and screenshots.

Debian's `chromium` and `chromium-driver` (apt-get), software WebGL2 through ANGLE's SwiftShader. The
driver and browser are named by path, so selenium never looks for (or downloads) one of its own.
"""

import base64
import shutil
import time

import numpy as np

__all__ = ["BROWSER_FLAGS", "browser_missing", "headless_chromium", "wait_ready", "canvas_pixels", "element_pixels"]

#: Seconds a script call may wait for the page (a frame of a large BTF in software takes seconds).
SCRIPT_TIMEOUT_S = 600
#: Software WebGL2 with float framebuffers; colours as the page writes them (sRGB, no scaling).
BROWSER_FLAGS = (
    "--headless",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--force-color-profile=srgb",
    "--force-device-scale-factor=1",
    "--no-sandbox",
    "--disable-gpu-sandbox",
    "--disable-dev-shm-usage",
    "--window-size=1400,1100",
)


def _paths():
    return shutil.which("chromium") or shutil.which("chromium-browser"), shutil.which("chromedriver")


def browser_missing():
    """Why no headless browser can be started here (one line), or None."""
    try:
        import selenium  # noqa: F401
    except ImportError:
        return "selenium is not installed (pip install selenium)"
    browser, driver = _paths()
    if not browser or not driver:
        return "Debian's chromium and chromium-driver are not installed (apt-get install chromium chromium-driver)"
    return None


def headless_chromium():
    """A selenium WebDriver of headless Chromium (quit it when done)."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    browser, driver = _paths()
    options = webdriver.ChromeOptions()
    options.binary_location = browser
    for flag in BROWSER_FLAGS:
        options.add_argument(flag)
    d = webdriver.Chrome(service=Service(executable_path=driver), options=options)
    # Software rendering of a large view can hold the page's thread for long: a script may wait for it.
    d.set_script_timeout(SCRIPT_TIMEOUT_S)
    return d


def wait_ready(driver, timeout=120.0):
    """Wait until the page sets window.btfdomeReady; raise with the page's error if it reports one."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        ready, error = driver.execute_script("return [window.btfdomeReady === true, window.btfdomeError || null]")
        if error:
            raise RuntimeError(f"viewer page: {error}")
        if ready:
            return
        time.sleep(0.05)
    raise TimeoutError(f"the viewer page was not ready within {timeout} s")


def _decode_png(data):
    import cv2

    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    return image[..., ::-1].copy()


def element_pixels(driver, css="#view"):
    """Screenshot of one element (the canvas by default) as (H, W, 3) uint8 RGB."""
    from selenium.webdriver.common.by import By

    return _decode_png(driver.find_element(By.CSS_SELECTOR, css).screenshot_as_png)


def canvas_pixels(driver):
    """The canvas's own pixels (toDataURL) as (H, W, 3) uint8 RGB."""
    url = driver.execute_script("return document.getElementById('view').toDataURL('image/png')")
    return _decode_png(base64.b64decode(url.split(",", 1)[1]))
