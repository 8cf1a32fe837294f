"""Download FlowNet3D's KITTI scene-flow evaluation set (`kitti_rm_ground`, 150 npz, ~266 MB).

    python data_scripts/download_kitti.py --mirror URL [--root data] [--md5 ... | --sha256 ...]

FlowNet3D distributes kitti_rm_ground.zip through a Google Drive link in its README (no stable direct
URL), so the archive's URL must be given with --mirror. Pass its checksum with --md5 or --sha256 if known.
"""

import sys

from metareg.data.download import download_script

USAGE = "python -c \"from metareg.data import KITTISceneFlowNpz; print(len(KITTISceneFlowNpz('{where}')))\""

if __name__ == "__main__":
    sys.exit(
        download_script(
            sys.argv[1:],
            dataset="KITTI scene flow (FlowNet3D kitti_rm_ground)",
            filename="kitti_rm_ground.zip",
            default_urls=[],
            subdir="kitti_rm_ground",
            usage=USAGE,
        )
    )
