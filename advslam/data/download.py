"""Fetching files (TUM sequences, model weights): resumable, verified, atomic.

Written on urllib rather than a download library because the one feature that matters here, resuming a
multi-GB ``.tgz`` with an HTTP ``Range`` request into a ``.part`` file, is a dozen lines.
"""

from __future__ import annotations

import logging
import shutil
import socket
import tarfile
import urllib.error
import urllib.request
from pathlib import Path

from tqdm.auto import tqdm

from advslam.errors import DownloadError
from advslam.provenance import sha256_file

logger = logging.getLogger(__name__)

TUM_BASE_URL = "https://cvg.cit.tum.de/rgbd/dataset"
#: Short names accepted by ``advslam download`` -> (sensor folder, sequence directory name).
TUM_SEQUENCES = {
    f"fr{s}_{n}": (f"freiburg{s}", f"rgbd_dataset_freiburg{s}_{n}")
    for s, names in {
        1: ["360", "floor", "desk", "desk2", "room", "xyz", "rpy", "plant", "teddy"],
        2: ["xyz", "rpy", "desk", "360_hemisphere", "large_no_loop", "pioneer_360"],
        3: ["long_office_household", "structure_texture_far", "sitting_xyz", "walking_xyz"],
    }.items()
    for n in names
}
CONNECT_TIMEOUT_S = 10.0


def tum_url(seq: str) -> tuple[str, str]:
    """``(url, directory name)`` of a TUM sequence given as ``fr1_xyz`` or its full directory name."""
    key = seq
    if seq.startswith("rgbd_dataset_freiburg"):
        key = "fr" + seq[len("rgbd_dataset_freiburg"):]
    if key not in TUM_SEQUENCES:
        raise DownloadError(f"unknown TUM sequence {seq!r}; known: {', '.join(sorted(TUM_SEQUENCES))}")
    folder, name = TUM_SEQUENCES[key]
    return f"{TUM_BASE_URL}/{folder}/{name}.tgz", name


def fetch(url: str, dest: Path, sha256: str | None = None, desc: str | None = None) -> Path:
    """Download ``url`` to ``dest``, resuming a ``dest.part`` left by an earlier try; verify size and,
    when given, the sha256; move into place only when complete."""
    dest = Path(dest)
    if dest.is_file() and (sha256 is None or sha256_file(dest) == sha256):
        return dest
    dest.parent.mkdir(parents=True, exist_ok=True)
    part = dest.with_name(dest.name + ".part")
    have = part.stat().st_size if part.is_file() else 0
    req = urllib.request.Request(url, headers={"Range": f"bytes={have}-"} if have else {})
    try:
        resp = urllib.request.urlopen(req, timeout=CONNECT_TIMEOUT_S)
    except urllib.error.HTTPError as exc:
        if exc.code == 416 and have:  # range past the end: the .part is already whole
            part.replace(dest)
            return _verify(dest, sha256, url)
        raise DownloadError(f"{url}: HTTP {exc.code} {exc.reason}") from exc
    except (urllib.error.URLError, socket.timeout, OSError) as exc:
        raise DownloadError(f"{url}: cannot connect ({exc}); no network? Download it elsewhere and put it "
                            f"at {dest}") from exc
    with resp:
        if have and resp.status != 206:  # server ignored Range: start over
            have = 0
        total = resp.length + have if resp.length is not None else None
        mode = "ab" if have else "wb"
        with open(part, mode) as fh, tqdm(total=total, initial=have, unit="B", unit_scale=True,
                                          desc=desc or dest.name) as bar:
            while True:
                block = resp.read(1 << 20)
                if not block:
                    break
                fh.write(block)
                bar.update(len(block))
    if total is not None and part.stat().st_size != total:
        raise DownloadError(f"{url}: got {part.stat().st_size} of {total} bytes; run again to resume")
    part.replace(dest)
    return _verify(dest, sha256, url)


def _verify(path: Path, sha256: str | None, url: str) -> Path:
    if sha256 is not None:
        got = sha256_file(path)
        if got != sha256:
            bad = path.with_name(path.name + ".corrupt")
            path.replace(bad)
            raise DownloadError(f"{url}: sha256 {got} != expected {sha256}; moved to {bad}, run again")
    return path


def download_tum(seq: str, to: str | Path) -> Path:
    """Fetch and extract a TUM RGB-D sequence into ``to``; returns the sequence directory."""
    url, name = tum_url(seq)
    to = Path(to)
    target = to / name
    if (target / "rgb.txt").is_file() and (target / "depth.txt").is_file():
        logger.info("%s already present", target)
        return target
    try:
        archive = fetch(url, to / f"{name}.tgz", desc=name)
    except DownloadError as exc:
        raise DownloadError(f"{exc}\nTo work offline, download {url} on another machine and extract it so "
                            f"that {target}/rgb.txt exists (or put the .tgz at {to / (name + '.tgz')}).") from exc
    tmp = to / f".{name}.extracting"
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        with tarfile.open(archive) as tar:
            tar.extractall(tmp, filter="data")
    except (tarfile.TarError, EOFError) as exc:
        archive.replace(archive.with_name(archive.name + ".corrupt"))
        raise DownloadError(f"{archive}: broken archive ({exc}); moved aside, run again to re-download") from exc
    inner = tmp / name
    for f in ("rgb.txt", "depth.txt", "groundtruth.txt"):
        if not (inner / f).is_file():
            raise DownloadError(f"{archive}: archive lacks {name}/{f}; not a TUM sequence archive")
    inner.replace(target)
    shutil.rmtree(tmp, ignore_errors=True)
    return target
