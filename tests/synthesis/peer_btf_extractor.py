"""Run by the peer reader's own interpreter (.venv-peers/btf-extractor): decode images of a UBO2014 file.

Usage: python peer_btf_extractor.py FILE.btf OUT.npz VIEW,LIGHT [VIEW,LIGHT ...]
Writes `images` (n, H, W, 3) float32 RGB as btf-extractor's public API returns them (it gives BGR), found
by the (light, view) index pair that the reader derives from the file's angles. Imports nothing of btfdome.
"""

import sys

import numpy as np
from btf_extractor import Ubo2014


def main(argv):
    path, out, *pairs = argv
    btf = Ubo2014(path)
    by_index = {index: angles for angles, index in btf.angles_vs_index_dict.items()}
    images = []
    for pair in pairs:
        view, light = (int(x) for x in pair.split(","))
        bgr = btf.angles_to_image(*by_index[(light, view)])
        images.append(bgr[..., ::-1])
    np.savez(out, images=np.asarray(images, np.float32), shape=np.asarray(btf.img_shape))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
