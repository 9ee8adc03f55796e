"""Import a folder of images `v{view:03d}_l{light:03d}.exr|png` with `directions.json`.

`directions.json` is `{"views": [[x, y, z], ...], "lights": [[x, y, z], ...]}`
in the sample frame (see `btfcore.directions`). EXR images are linear float;
PNG images are 16-bit linear (0..65535 -> 0..1).
"""

import json
import re
from pathlib import Path

from acquisition.image_files import read_image
from acquisition.measurement import MeasurementWriter, check_directions
from btfcore.errors import DataError, FormatError, InputError
from btfcore.progress import progress_bar

__all__ = ["import_image_folder", "IMAGE_NAME"]

IMAGE_NAME = re.compile(r"^v(\d{3})_l(\d{3})\.(exr|png)$", re.IGNORECASE)


def _read_directions(folder):
    path = folder / "directions.json"
    if not path.is_file():
        raise InputError(f"{folder} has no directions.json; it must list the view and light directions")
    try:
        data = json.loads(path.read_text())
        views, lights = data["views"], data["lights"]
    except json.JSONDecodeError as e:
        raise FormatError(f"{path}: not valid JSON ({e.msg} at line {e.lineno})") from None
    except (KeyError, TypeError):
        views = lights = None
    if not all(isinstance(d, list) and d and all(isinstance(v, list) for v in d) for d in (views, lights)):
        raise FormatError(f'{path}: must be an object with "views" and "lights" lists of [x, y, z]')
    try:  # named here, in the file that holds them, not in the store they would go to
        return check_directions(views, "views", path), check_directions(lights, "lights", path)
    except ValueError:  # rows of other lengths than 3
        raise FormatError(f'{path}: must be an object with "views" and "lights" lists of [x, y, z]') from None


def _find_images(folder, n_views, n_lights):
    found = {}
    for p in sorted(folder.iterdir()):
        m = IMAGE_NAME.match(p.name)
        if not m:
            continue
        v, l = int(m.group(1)), int(m.group(2))
        if v >= n_views or l >= n_lights:
            raise DataError(
                f"{p.name} has view {v}, light {l} but directions.json lists "
                f"{n_views} views and {n_lights} lights; the counts do not match"
            )
        if (v, l) in found:
            raise DataError(f"{folder}: both {found[(v, l)].name} and {p.name} exist; keep one of them")
        found[(v, l)] = p
    missing = [(v, l) for v in range(n_views) for l in range(n_lights) if (v, l) not in found]
    if missing:
        v, l = missing[0]
        raise DataError(
            f"{folder}: {len(missing)} of {n_views * n_lights} images are missing "
            f"(first: v{v:03d}_l{l:03d}.exr or .png); directions.json and the images must match"
        )
    return found


def import_image_folder(
    folder, out, *, texel_pitch_mm=1.0, color_space="linear-rec709", overwrite=False, progress=True
):
    """Build a measurement at `out` from an image folder; returns (n_views, n_lights, H, W)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"{folder}: no such folder")
    views, lights = _read_directions(folder)
    images = _find_images(folder, len(views), len(lights))
    first = read_image(images[(0, 0)], linear=True)
    size = first.shape[:2]
    provenance = {"source": "image folder", "folder": str(folder.resolve())}
    with MeasurementWriter(
        out,
        views,
        lights,
        size,
        texel_pitch_mm=texel_pitch_mm,
        color_space=color_space,
        provenance=provenance,
        overwrite=overwrite,
    ) as writer:
        for (v, l), path in progress_bar(
            images.items(), total=len(images), desc="import", enabled=progress, unit="image"
        ):
            image = first if (v, l) == (0, 0) else read_image(path, linear=True)
            if image.shape[:2] != size:
                raise DataError(
                    f"{path.name} is {image.shape[1]}x{image.shape[0]} but "
                    f"{images[(0, 0)].name} is {size[1]}x{size[0]}; all images must have one size"
                )
            try:
                writer.write_image(v, l, image)
            except DataError as e:
                raise DataError(f"{path.name}: {e}") from None
    return len(views), len(lights), size[0], size[1]
