"""The scene renderer of `simulators.camera` as one compiled pass over the camera's pixels (numba).

For every supersampled pixel it does what `simulators.camera._SceneGeometry.render_reference` does with
arrays, band by band: interpolate the undistortion between the lattice knots, follow the ray to the plane,
then look the point up (the sample's texel, nearest; the board's albedo, bilinear with replicated
border; the background), shade the board and background, and average the
supersamples. Nothing but the output image is allocated, so memory does not grow with the camera's size.
Every pixel is computed on its own, in the same order whatever rows the call covers, so the frame can be
rendered in row blocks on several threads (it releases the GIL) and is the same to the bit.
"""

import numba
import numpy as np

__all__ = ["render_scene_numba"]

_F32_HALF = np.float32(0.5)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _board_lookup(board, bx, by):
    """Bilinear value of `board` at (bx, by) (column, row) as cv2.remap INTER_LINEAR with BORDER_REPLICATE."""
    rows, cols = board.shape
    ix, iy = int(np.floor(bx)), int(np.floor(by))
    ax, ay = bx - ix, by - iy
    x0, x1 = min(max(ix, 0), cols - 1), min(max(ix + 1, 0), cols - 1)
    y0, y1 = min(max(iy, 0), rows - 1), min(max(iy + 1, 0), rows - 1)
    top = board[y0, x0] * (1.0 - ax) + board[y0, x1] * ax
    bottom = board[y1, x0] * (1.0 - ax) + board[y1, x1] * ax
    return top * (1.0 - ay) + bottom * ay


@numba.njit(cache=True, nogil=True, error_model="numpy")
def render_scene_numba(
    knots,
    u0,
    fu,
    v0,
    fv,
    R,
    centre,
    ss,
    sample_mm,
    board_mm,
    texture,
    board,
    ppmm,
    background,
    lambert,
    light,
    first_row,
    out,
):
    """Render image rows first_row:first_row + h into `out` float32 (h, W, 3).

    knots (kv, ku, 2), u0/fu (W ss,), v0/fv (H ss,): the `_Lattice` of the supersampled pixel centres; R (3, 3)
    and centre (3,): the camera's rotation and projection centre (m); ss: supersamples per axis; sample_mm,
    board_mm (2,): widths and heights (mm); texture float32 (h, w, 3); board float32: the board's albedo at
    `ppmm` pixels per mm; background: albedo off the board; lambert: irradiance / pi of a distant light
    facing the plane times its cosine, or of a point light at the sample centre; light (4,): (0, 0, 0, 0)
    for a distant light, else (x, y, z, 1) of a point light (m); first_row: the image row of out[0].
    """
    height, width = out.shape[0], out.shape[1]
    th, tw = texture.shape[0], texture.shape[1]
    sw, sh = sample_mm[0], sample_mm[1]
    bw, bh = board_mm[0], board_mm[1]
    scale_col, scale_row = np.float32(tw / sw), np.float32(th / sh)
    point = light[3] != 0.0
    light_r2 = light[0] * light[0] + light[1] * light[1] + light[2] * light[2]
    norm = 1.0 / (ss * ss)
    # The knot rows kv and kv + 1 interpolated along u (as the reference does first), redone only when the
    # supersampled row enters the next knot interval; then each supersample is a blend of two of them.
    rows = np.empty((4, width * ss))
    current = -1
    acc = np.empty((width, 3))
    for r in range(height):
        acc[:] = 0.0
        for i in range(ss):
            vi = (first_row + r) * ss + i
            kv, tv = v0[vi], fv[vi]
            if kv != current:
                current = kv
                for ui in range(width * ss):
                    ku, tu = u0[ui], fu[ui]
                    rows[0, ui] = knots[kv, ku, 0] * (1 - tu) + knots[kv, ku + 1, 0] * tu
                    rows[1, ui] = knots[kv, ku, 1] * (1 - tu) + knots[kv, ku + 1, 1] * tu
                    rows[2, ui] = knots[kv + 1, ku, 0] * (1 - tu) + knots[kv + 1, ku + 1, 0] * tu
                    rows[3, ui] = knots[kv + 1, ku, 1] * (1 - tu) + knots[kv + 1, ku + 1, 1] * tu
            for c in range(width):
                for j in range(ss):
                    ui = c * ss + j
                    x = rows[0, ui] * (1 - tv) + rows[2, ui] * tv
                    y = rows[1, ui] * (1 - tv) + rows[3, ui] * tv
                    dx = x * R[0, 0] + y * R[1, 0] + R[2, 0]
                    dy = x * R[0, 1] + y * R[1, 1] + R[2, 1]
                    dz = x * R[0, 2] + y * R[1, 2] + R[2, 2]
                    if dz == 0.0:
                        continue
                    s = -centre[2] / dz
                    if not s > 0.0:
                        continue  # the ray misses the plane: black
                    px, py = centre[0] + s * dx, centre[1] + s * dy
                    x_mm, y_mm = px * 1000.0, py * 1000.0
                    if abs(x_mm) <= sw / 2.0 and abs(y_mm) <= sh / 2.0:
                        col = np.rint(np.float32(np.float32(x_mm + sw / 2.0) * scale_col) - _F32_HALF)
                        row = np.rint(np.float32(np.float32(sh / 2.0 - y_mm) * scale_row) - _F32_HALF)
                        ic, ir = min(max(int(col), 0), tw - 1), min(max(int(row), 0), th - 1)
                        acc[c, 0] += texture[ir, ic, 0]
                        acc[c, 1] += texture[ir, ic, 1]
                        acc[c, 2] += texture[ir, ic, 2]
                        continue
                    if abs(x_mm) <= bw / 2.0 and abs(y_mm) <= bh / 2.0:
                        bx = np.float64(np.float32((x_mm + bw / 2.0) * ppmm - 0.5))
                        by = np.float64(np.float32((bh / 2.0 - y_mm) * ppmm - 0.5))
                        albedo = _board_lookup(board, bx, by)
                    else:
                        albedo = background
                    shade = lambert
                    if point:
                        lx, ly, lz = light[0] - px, light[1] - py, light[2]
                        r2 = lx * lx + ly * ly + lz * lz
                        shade = lambert * max(lz / np.sqrt(r2), 0.0) * light_r2 / r2
                    value = albedo * shade
                    acc[c, 0] += value
                    acc[c, 1] += value
                    acc[c, 2] += value
        for c in range(width):
            out[r, c, 0] = acc[c, 0] * norm
            out[r, c, 1] = acc[c, 1] * norm
            out[r, c, 2] = acc[c, 2] * norm
