"""Download ModelNet40 (`modelnet40_ply_hdf5_2048`, ~435 MB zip) and check every .h5 file's md5.

    python data_scripts/download_modelnet40.py [--root data] [--mirror URL ...] [--md5 ...]

The original host (shapenet.cs.stanford.edu) is often down: pass a mirror of the same zip with --mirror.
The archive checksum is not published; the seven .h5 files are checked against the known md5s.
"""

import sys

from metareg.data.download import download_script

URLS = ["https://shapenet.cs.stanford.edu/media/modelnet40_ply_hdf5_2048.zip"]
H5_MD5 = {
    "ply_data_train0.h5": "3176385ffc31a7b6b5af22191fd920d1",
    "ply_data_train1.h5": "e3f613fb500559403b34925112754dc4",
    "ply_data_train2.h5": "0c56e233a090ff87c3049d4ce08e7d8b",
    "ply_data_train3.h5": "9d2af465adfa33a3285c369f3ca66c45",
    "ply_data_train4.h5": "dff38de489b2c41bfaeded86c2208984",
    "ply_data_test0.h5": "e9732e6d83b09e79e9a7617df058adee",
    "ply_data_test1.h5": "aba4b12a67c34391cc3c015a6f08ed4b",
}
USAGE = (
    'python -c "from metareg.data import modelnet40_pairs; '
    "train, test = modelnet40_pairs('{where}', setting='unseen'); print(len(train), len(test))\""
)

if __name__ == "__main__":
    sys.exit(
        download_script(
            sys.argv[1:],
            dataset="ModelNet40 (HDF5, 2048 points)",
            filename="modelnet40_ply_hdf5_2048.zip",
            default_urls=URLS,
            subdir="modelnet40_ply_hdf5_2048",
            usage=USAGE,
            file_md5s=H5_MD5,
        )
    )
