"""Download FlowNet3D's preprocessed FlyingThings3D (`data_processed_maxcut_35_20k_2k_8192`, ~11 GB).

    python data_scripts/download_flyingthings3d.py --mirror URL [--root data] [--md5 ... | --sha256 ...]

FlowNet3D distributes this archive through a Google Drive link in its README (no stable direct URL),
so the URL of the archive (tar / tar.gz / zip) must be given with --mirror; downloads resume after an
interruption (rerun the same command). Pass the archive's checksum with --md5 or --sha256 if you have it.
"""

import sys

from metareg.data.download import download_script

USAGE = (
    'python -c "from metareg.data import FlyingThings3DNpz; '
    "print(len(FlyingThings3DNpz('{where}', 'train')), len(FlyingThings3DNpz('{where}', 'test')))\""
)

if __name__ == "__main__":
    sys.exit(
        download_script(
            sys.argv[1:],
            dataset="FlyingThings3D (FlowNet3D npz)",
            filename="data_processed_maxcut_35_20k_2k_8192.tar.gz",
            default_urls=[],
            subdir="data_processed_maxcut_35_20k_2k_8192",
            usage=USAGE,
        )
    )
