"""Downloads from a loopback HTTP server (clean, resumed, wrong checksum) and safe extraction."""

import hashlib
import http.server
import io
import os
import runpy
import tarfile
import threading
import zipfile

import pytest

from metareg.data.download import (
    ChecksumError,
    UnsafeArchiveError,
    download,
    download_script,
    fetch,
    safe_extract,
)

PAYLOAD = os.urandom(300_000)


class _Handler(http.server.BaseHTTPRequestHandler):
    files: dict = {}
    cut_first: set = set()
    log: list = []

    def log_message(self, *args):  # keep test output quiet
        pass

    def do_GET(self):
        body = self.files.get(self.path)
        rng = self.headers.get("Range")
        self.log.append((self.path, rng))
        if body is None:
            self.send_error(404)
            return
        start = int(rng.split("=")[1].split("-")[0]) if rng else 0
        part = body[start:]
        self.send_response(206 if rng else 200)
        if rng:
            self.send_header("Content-Range", f"bytes {start}-{len(body) - 1}/{len(body)}")
        self.send_header("Content-Length", str(len(part)))
        self.send_header("Accept-Ranges", "bytes")
        self.end_headers()
        if self.path in self.cut_first:  # promise the whole file, send a third, hang up
            self.cut_first.discard(self.path)
            self.wfile.write(part[: len(part) // 3])
            self.wfile.flush()
            self.close_connection = True
            return
        self.wfile.write(part)


@pytest.fixture
def server():
    _Handler.files, _Handler.cut_first, _Handler.log = {}, set(), []
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), _Handler)
    t = threading.Thread(target=httpd.serve_forever, daemon=True)
    t.start()
    yield _Handler, f"http://127.0.0.1:{httpd.server_address[1]}"
    httpd.shutdown()
    httpd.server_close()


def test_clean_download(server, tmp_path):
    h, url = server
    h.files["/a.bin"] = PAYLOAD
    out = download(f"{url}/a.bin", tmp_path / "a.bin", md5=hashlib.md5(PAYLOAD).hexdigest(), progress=False)
    assert open(out, "rb").read() == PAYLOAD
    assert not os.path.exists(tmp_path / "a.bin.part")
    download(f"{url}/a.bin", tmp_path / "a.bin", md5=hashlib.md5(PAYLOAD).hexdigest(), progress=False)
    assert len(h.log) == 1  # already there and verified: not downloaded again


def test_interrupted_download_resumes_with_range(server, tmp_path):
    h, url = server
    h.files["/big.bin"] = PAYLOAD
    h.cut_first.add("/big.bin")
    sha = hashlib.sha256(PAYLOAD).hexdigest()
    out = download(f"{url}/big.bin", tmp_path / "big.bin", sha256=sha, progress=False)
    assert open(out, "rb").read() == PAYLOAD
    assert len(h.log) == 2 and h.log[0][1] is None
    assert h.log[1][1] == f"bytes={len(PAYLOAD) // 3}-"  # resumed where the first response stopped


def test_wrong_checksum_is_reported_and_the_file_not_used(server, tmp_path):
    h, url = server
    h.files["/a.bin"] = PAYLOAD
    with pytest.raises(ChecksumError, match=r"a\.bin.*md5.*expected 0{32}"):
        download(f"{url}/a.bin", tmp_path / "a.bin", md5="0" * 32, progress=False)
    assert not os.path.exists(tmp_path / "a.bin") and os.path.exists(tmp_path / "a.bin.bad")


def test_missing_url_is_reported(server, tmp_path):
    _, url = server
    with pytest.raises(ValueError, match="404"):
        download(f"{url}/nothing.zip", tmp_path / "x.zip", progress=False)


def _zip(members: dict) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for name, data in members.items():
            z.writestr(name, data)
    return buf.getvalue()


def _tar(path, members, links=()):
    with tarfile.open(path, "w:gz") as t:
        for name, data in members.items():
            info = tarfile.TarInfo(name)
            info.size = len(data)
            t.addfile(info, io.BytesIO(data))
        for name, target in links:
            info = tarfile.TarInfo(name)
            info.type = tarfile.SYMTYPE
            info.linkname = target
            t.addfile(info)


def test_safe_extract_accepts_a_good_archive(tmp_path):
    (tmp_path / "ok.zip").write_bytes(_zip({"set/a.txt": b"a", "set/sub/b.txt": b"b"}))
    safe_extract(tmp_path / "ok.zip", tmp_path / "out")
    assert (tmp_path / "out" / "set" / "sub" / "b.txt").read_bytes() == b"b"
    _tar(tmp_path / "ok.tar.gz", {"set/c.txt": b"c"}, links=[("set/d.txt", "c.txt")])
    safe_extract(tmp_path / "ok.tar.gz", tmp_path / "out2")
    assert (tmp_path / "out2" / "set" / "d.txt").read_bytes() == b"c"


def test_zip_with_dotdot_member_is_refused(tmp_path):
    (tmp_path / "evil.zip").write_bytes(_zip({"fine.txt": b"x", "../escaped.txt": b"evil"}))
    with pytest.raises(UnsafeArchiveError, match=r"evil\.zip.*\.\./escaped\.txt"):
        safe_extract(tmp_path / "evil.zip", tmp_path / "out")
    assert not (tmp_path / "escaped.txt").exists() and not (tmp_path / "out" / "fine.txt").exists()


def test_tar_with_absolute_member_is_refused(tmp_path):
    victim = tmp_path / "victim.txt"
    _tar(tmp_path / "abs.tar.gz", {str(victim): b"evil"})
    with pytest.raises(UnsafeArchiveError, match="absolute"):
        safe_extract(tmp_path / "abs.tar.gz", tmp_path / "out")
    assert not victim.exists()


def test_tar_with_dotdot_and_escaping_symlink_is_refused(tmp_path):
    _tar(tmp_path / "dd.tar", {"a/../../x.txt": b"evil"})
    with pytest.raises(UnsafeArchiveError, match=r"\.\."):
        safe_extract(tmp_path / "dd.tar", tmp_path / "out")
    _tar(tmp_path / "link.tar", {}, links=[("data/link", "../../outside")])
    with pytest.raises(UnsafeArchiveError, match="points outside"):
        safe_extract(tmp_path / "link.tar", tmp_path / "out")


def test_fetch_tries_mirrors_and_extracts(server, tmp_path):
    h, url = server
    h.files["/m/kitti_rm_ground.zip"] = _zip({"kitti_rm_ground/000000.npz": b"123"})
    out = fetch(
        [f"{url}/dead/kitti_rm_ground.zip", f"{url}/m/kitti_rm_ground.zip"],
        "kitti_rm_ground.zip",
        tmp_path,
        extract_dir=tmp_path,
        progress=False,
    )
    assert (tmp_path / "kitti_rm_ground" / "000000.npz").read_bytes() == b"123" and out == os.fspath(tmp_path)


def test_download_script_reports_bad_member_md5(server, tmp_path, capsys):
    h, url = server
    h.files["/mn.zip"] = _zip({"modelnet40_ply_hdf5_2048/ply_data_train0.h5": b"fake"})
    script = runpy.run_path(
        os.path.join(os.path.dirname(__file__), "..", "data_scripts", "download_modelnet40.py")
    )
    code = download_script(
        ["--root", str(tmp_path), "--mirror", f"{url}/mn.zip", "--no-progress"],
        dataset="ModelNet40",
        filename="modelnet40_ply_hdf5_2048.zip",
        default_urls=[],
        subdir="modelnet40_ply_hdf5_2048",
        usage=script["USAGE"],
        file_md5s=script["H5_MD5"],
    )
    out = capsys.readouterr().out
    assert code == 1 and "ply_data_train0.h5: md5 is" in out and "ply_data_test1.h5 is missing" in out


def test_download_script_success_prints_where_and_how(server, tmp_path, capsys):
    h, url = server
    data = _zip({"kitti_rm_ground/000000.npz": b"123"})
    h.files["/k.zip"] = data
    code = download_script(
        [
            "--root",
            str(tmp_path),
            "--mirror",
            f"{url}/k.zip",
            "--no-progress",
            "--md5",
            hashlib.md5(data).hexdigest(),
        ],
        dataset="KITTI",
        filename="kitti_rm_ground.zip",
        default_urls=[],
        subdir="kitti_rm_ground",
        usage="KITTISceneFlowNpz('{where}')",
    )
    out = capsys.readouterr().out
    assert code == 0 and f"KITTISceneFlowNpz('{tmp_path}/kitti_rm_ground')" in out
