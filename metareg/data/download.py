"""Downloading and unpacking the public datasets: resumable HTTP, checksums, safe extraction.

The data_scripts/ are thin wrappers around `fetch`. Everything uses the standard library (urllib,
zipfile, tarfile) plus tqdm for the progress bar.

- download(url, dest): writes to dest + '.part' and resumes it with an HTTP Range request after an
  interruption (a server that ignores Range restarts the file); verifies md5 / sha256 when given.
  A file with the wrong checksum is moved to dest + '.bad' and ChecksumError is raised.
- safe_extract(archive, folder): zip or tar (any compression). Every member is checked before anything
  is written: absolute paths, '..' components, links pointing outside the folder, device files are refused.
"""

from __future__ import annotations

import hashlib
import http.client
import os
import stat
import tarfile
import urllib.error
import urllib.request
import zipfile

from tqdm import tqdm


class ChecksumError(ValueError):
    """A downloaded or extracted file does not have the expected checksum."""


class UnsafeArchiveError(ValueError):
    """An archive member would be written outside the target folder (or is a device / bad link)."""


def file_hash(path, algo: str = "md5", chunk_size: int = 1 << 20) -> str:
    h = hashlib.new(algo)
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(chunk_size), b""):
            h.update(block)
    return h.hexdigest()


def verify(path, md5: str | None = None, sha256: str | None = None) -> None:
    """Raise ChecksumError naming the file unless it matches the given digests (None: not checked)."""
    for algo, want in (("md5", md5), ("sha256", sha256)):
        if want:
            got = file_hash(path, algo)
            if got.lower() != want.lower():
                raise ChecksumError(
                    f"{path}: {algo} is {got}, expected {want.lower()}; the file is not used."
                )


def download(
    url: str,
    dest,
    md5: str | None = None,
    sha256: str | None = None,
    retries: int = 5,
    timeout: float = 60.0,
    chunk_size: int = 1 << 16,
    progress: bool = True,
) -> str:
    """Download `url` to `dest` (resuming a previous partial download); returns dest.

    If dest already exists and matches the checksums, nothing is downloaded.
    """
    dest = os.fspath(dest)
    os.makedirs(os.path.dirname(os.path.abspath(dest)), exist_ok=True)
    if os.path.exists(dest):
        try:
            verify(dest, md5, sha256)
            return dest
        except ChecksumError:
            os.replace(dest, dest + ".bad")
    part = dest + ".part"
    last_error: Exception | None = None
    for _ in range(retries + 1):
        have = os.path.getsize(part) if os.path.exists(part) else 0
        req = urllib.request.Request(url, headers={"Range": f"bytes={have}-"} if have else {})
        try:
            resp = urllib.request.urlopen(req, timeout=timeout)
        except urllib.error.HTTPError as e:
            if e.code == 416 and have:  # our partial file is not a prefix of what the server has: restart
                os.remove(part)
                last_error = e
                continue
            raise ValueError(f"{url}: HTTP error {e.code} ({e.reason}) while downloading to {dest}.") from e
        except (urllib.error.URLError, OSError) as e:
            last_error = e
            continue
        with resp:
            resumed = have > 0 and resp.status == 206
            if not resumed:
                have = 0  # the server sent the whole file
            length = resp.headers.get("Content-Length")
            total = have + int(length) if length is not None else None
            got = 0
            try:
                with (
                    open(part, "ab" if resumed else "wb") as f,
                    tqdm(
                        total=total,
                        initial=have,
                        unit="B",
                        unit_scale=True,
                        disable=not progress,
                        desc=os.path.basename(dest),
                    ) as bar,
                ):
                    while True:
                        block = resp.read(chunk_size)
                        if not block:
                            break
                        f.write(block)
                        got += len(block)
                        bar.update(len(block))
            except (TimeoutError, http.client.IncompleteRead, ConnectionError, OSError) as e:
                last_error = e
                continue
        if length is not None and got < int(length):  # connection closed early: resume
            last_error = ConnectionError(f"received {got} of {length} bytes")
            continue
        try:
            verify(part, md5, sha256)
        except ChecksumError as e:
            os.replace(part, dest + ".bad")
            raise ChecksumError(
                f"{url} -> {dest}: {e.args[0].split(': ', 1)[1]} Kept as {dest}.bad."
            ) from None
        os.replace(part, dest)
        return dest
    raise ConnectionError(f"{url}: download to {dest} failed after {retries + 1} attempts ({last_error}).")


def _check_member_path(name: str, folder: str, archive) -> str:
    if name.startswith(("/", "\\")) or (len(name) > 1 and name[1] == ":"):
        raise UnsafeArchiveError(f"{archive}: refusing member {name!r}, an absolute path.")
    parts = name.replace("\\", "/").split("/")
    if ".." in parts:
        raise UnsafeArchiveError(f"{archive}: refusing member {name!r}, it contains '..'.")
    out = os.path.realpath(os.path.join(folder, name))
    if os.path.commonpath([out, folder]) != folder:
        raise UnsafeArchiveError(
            f"{archive}: refusing member {name!r}, it would be written outside {folder}."
        )
    return out


def safe_extract(archive, folder) -> list[str]:
    """Extract a zip / tar archive into `folder` after checking every member; returns the member names."""
    archive = os.fspath(archive)
    os.makedirs(folder, exist_ok=True)
    folder = os.path.realpath(folder)
    if zipfile.is_zipfile(archive):
        with zipfile.ZipFile(archive) as z:
            infos = z.infolist()
            for info in infos:
                _check_member_path(info.filename, folder, archive)
                if stat.S_ISLNK(info.external_attr >> 16):
                    raise UnsafeArchiveError(
                        f"{archive}: refusing member {info.filename!r}, a symbolic link."
                    )
            z.extractall(folder)
            return [i.filename for i in infos]
    try:
        tar = tarfile.open(archive)
    except tarfile.TarError as e:
        raise ValueError(f"{archive}: not a zip or tar archive ({e}).") from e
    with tar:
        members = tar.getmembers()
        for m in members:
            out = _check_member_path(m.name, folder, archive)
            if m.ischr() or m.isblk() or m.isfifo() or m.isdev():
                raise UnsafeArchiveError(f"{archive}: refusing member {m.name!r}, a device or FIFO.")
            if m.issym() or m.islnk():
                base = os.path.dirname(out) if m.issym() else folder
                if os.path.isabs(m.linkname):
                    raise UnsafeArchiveError(
                        f"{archive}: refusing link {m.name!r} -> {m.linkname!r} (absolute)."
                    )
                target = os.path.realpath(os.path.join(base, m.linkname))
                if os.path.commonpath([target, folder]) != folder:
                    raise UnsafeArchiveError(
                        f"{archive}: refusing link {m.name!r} -> {m.linkname!r}, it points outside {folder}."
                    )
        if hasattr(tarfile, "data_filter"):  # Python >= 3.11.4: the stdlib filter as a second guard
            tar.extractall(folder, members=members, filter="data")
        else:
            tar.extractall(folder, members=members)
        return [m.name for m in members]


def fetch(
    urls,
    filename: str,
    download_dir,
    extract_dir=None,
    md5: str | None = None,
    sha256: str | None = None,
    progress: bool = True,
) -> str:
    """Download `filename` from the first working URL of `urls` (mirrors), verify it, optionally extract.

    Returns the archive path (or extract_dir when given).
    """
    urls = [urls] if isinstance(urls, str) else list(urls)
    if not urls:
        raise ValueError(f"no URL given for {filename}; pass --mirror URL.")
    dest = os.path.join(download_dir, filename)
    errors = []
    for url in urls:
        try:
            download(url, dest, md5=md5, sha256=sha256, progress=progress)
            break
        except ChecksumError:
            raise
        except (ConnectionError, ValueError) as e:
            errors.append(f"{url}: {e}")
    else:
        raise ConnectionError(f"could not download {filename} from any mirror: " + "; ".join(errors))
    if extract_dir is None:
        return dest
    safe_extract(dest, extract_dir)
    return os.fspath(extract_dir)


def verify_tree(folder, md5s: dict[str, str]) -> list[str]:
    """Check files named in md5s (basename -> md5) anywhere under folder; returns problem sentences."""
    found = {}
    for d, _, files in os.walk(folder):
        for f in files:
            if f in md5s:
                found[f] = os.path.join(d, f)
    problems = []
    for name, want in md5s.items():
        if name not in found:
            problems.append(f"{name} is missing under {folder}.")
        elif file_hash(found[name]) != want:
            problems.append(f"{found[name]}: md5 is {file_hash(found[name])}, expected {want}.")
    return problems


def download_script(
    argv,
    *,
    dataset: str,
    filename: str,
    default_urls,
    subdir: str,
    usage: str,
    file_md5s: dict[str, str] | None = None,
) -> int:
    """The shared main() of data_scripts/download_*.py. Returns a process exit code."""
    import argparse

    p = argparse.ArgumentParser(description=f"Download and unpack {dataset}.")
    p.add_argument(
        "--root", default="data", help="where the archive and the unpacked data go (default: data)"
    )
    p.add_argument(
        "--mirror", action="append", default=[], help="a URL of the archive; repeat to try several"
    )
    p.add_argument("--md5", help="expected md5 of the archive")
    p.add_argument("--sha256", help="expected sha256 of the archive")
    p.add_argument("--no-progress", action="store_true")
    a = p.parse_args(argv)
    urls = a.mirror + list(default_urls)
    if not urls:
        p.error(f"{dataset} has no stable public URL; pass --mirror URL (see the script's docstring).")
    try:
        fetch(
            urls, filename, a.root, extract_dir=a.root, md5=a.md5, sha256=a.sha256, progress=not a.no_progress
        )
    except (ValueError, ConnectionError) as e:
        print(f"error: {e}")
        return 1
    where = os.path.join(a.root, subdir)
    if file_md5s:
        problems = verify_tree(a.root, file_md5s)
        if problems:
            print("error: checksum problems:\n  " + "\n  ".join(problems))
            return 1
        print(f"verified the md5 of {len(file_md5s)} files.")
    print(f"{dataset} is in {where}")
    print("use it with:\n  " + usage.format(where=where))
    return 0
