"""Fetching files (TUM sequences, model weights): resumable, verified, atomic.

A download goes to ``NAME.part`` (resumed with an HTTP ``Range`` request on the next try) and is moved into
place only when complete; its sha256 is checked where one is known (:data:`KNOWN_SHA256`). A TUM archive is
extracted into a temporary directory, reading the whole gzip stream so that its CRC-32 is checked, and renamed
into place. A file that fails a check is moved aside as ``NAME.corrupt`` (named in the error), so the next run
fetches it again instead of failing on the same bad copy.

TUM sequences come from the TUM server, or from a mirror laid out like it (``BASE/freiburg1/NAME.tgz``;
``http(s)://`` or ``file://``) named by ``advslam download --mirror`` or ``$ADVSLAM_TUM_MIRROR``.

Written on urllib rather than pooch, which checks hashes and would fit otherwise: pooch streams each download
into a fresh temporary file that it deletes on any error, so an interrupted multi-GB archive restarts from byte
0; resuming the ``.part`` with a ``Range`` request is the feature that matters here, and a dozen lines.
"""

from __future__ import annotations

import gzip
import http.client
import logging
import os
import shutil
import socket
import tarfile
import urllib.error
import urllib.request
import zlib
from pathlib import Path

from tqdm.auto import tqdm

from advslam.errors import DownloadError
from advslam.core.provenance import sha256_file

logger = logging.getLogger(__name__)

TUM_BASE_URL = "https://cvg.cit.tum.de/rgbd/dataset"
#: Environment variable naming a TUM mirror (same layout as :data:`TUM_BASE_URL`).
MIRROR_ENV = "ADVSLAM_TUM_MIRROR"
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
#: sha256 of TUM archives where a record is known (TUM publishes none). fr1_desk: a third-party record of the
#: 344,011,403-byte archive. Archives without an entry are checked by length and the gzip CRC-32 only.
KNOWN_SHA256 = {
    "rgbd_dataset_freiburg1_desk.tgz": "e983d6830916e66dc4a46a71368046b149b283de87769690e7aa4e0b9483530c",
}
CONNECT_TIMEOUT_S = 10.0
_BLOCK = 1 << 20


def tum_base_url(mirror: str | None = None) -> str:
    """The base URL TUM archives come from: ``mirror``, else ``$ADVSLAM_TUM_MIRROR``, else the TUM server."""
    return (mirror or os.environ.get(MIRROR_ENV) or TUM_BASE_URL).rstrip("/")


def tum_url(seq: str, mirror: str | None = None) -> tuple[str, str]:
    """``(url, directory name)`` of a TUM sequence given as ``fr1_xyz`` or its full directory name."""
    key = seq
    if seq.startswith("rgbd_dataset_freiburg"):
        key = "fr" + seq[len("rgbd_dataset_freiburg"):]
    if key not in TUM_SEQUENCES:
        raise DownloadError(f"unknown TUM sequence {seq!r}; known: {', '.join(sorted(TUM_SEQUENCES))}")
    folder, name = TUM_SEQUENCES[key]
    return f"{tum_base_url(mirror)}/{folder}/{name}.tgz", name


def _move_aside(path: Path, suffix: str = ".corrupt") -> Path:
    """Rename a bad file out of the way (replacing an older copy set aside the same way)."""
    bad = path.with_name(path.name + suffix)
    path.replace(bad)
    return bad


def fetch(url: str, dest: Path, sha256: str | None = None, desc: str | None = None) -> Path:
    """Download ``url`` to ``dest``, resuming a ``dest.part`` left by an earlier try; verify the length and,
    when given, the sha256; move into place only when complete."""
    dest = Path(dest)
    if dest.is_file():
        if sha256 is None or sha256_file(dest) == sha256:
            return dest
        logger.warning("%s: sha256 differs from the expected %s; moved to %s, downloading again",
                       dest, sha256, _move_aside(dest))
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
        if have and getattr(resp, "status", None) != 206:  # Range ignored (or a file:// URL): start over
            have = 0
        length = resp.headers.get("Content-Length")
        total = int(length) + have if length is not None else None
        with open(part, "ab" if have else "wb") as fh, tqdm(total=total, initial=have, unit="B",
                                                             unit_scale=True, desc=desc or dest.name) as bar:
            while True:
                try:
                    block = resp.read(_BLOCK)
                except (OSError, http.client.HTTPException) as exc:  # reset, timeout, short read
                    raise DownloadError(f"{url}: connection lost after {part.stat().st_size} bytes ({exc}); "
                                        "run again to resume") from exc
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
            bad = _move_aside(path)
            raise DownloadError(f"{url}: sha256 {got} != expected {sha256}; moved to {bad}, run again")
    return path


def _extract_tgz(archive: Path, into: Path) -> None:
    """Extract a ``.tgz``, reading the gzip stream to its end: tarfile stops at tar's end-of-archive blocks
    (and takes a corrupt member header for them), so the gzip CRC-32 and length in the trailer are never
    checked unless the rest of the stream is read; what follows the last member must be zero padding."""
    with gzip.open(archive, "rb") as gz:
        with tarfile.open(fileobj=gz, mode="r|") as tar:
            tar.extractall(into, filter="data")
        while block := gz.read(_BLOCK):
            if block.strip(b"\0"):
                raise tarfile.ReadError("data after the tar end marker (a corrupt member header?)")


def _complete(target: Path) -> bool:
    return (target / "rgb.txt").is_file() and (target / "depth.txt").is_file()


def download_tum(seq: str, to: str | Path, mirror: str | None = None) -> Path:
    """Fetch and extract a TUM RGB-D sequence into ``to`` (from ``mirror`` or ``$ADVSLAM_TUM_MIRROR`` when
    given); returns the sequence directory."""
    url, name = tum_url(seq, mirror)
    to = Path(to)
    target = to / name
    if _complete(target):
        logger.info("%s already present", target)
        return target
    archive_name = f"{name}.tgz"
    try:
        archive = fetch(url, to / archive_name, sha256=KNOWN_SHA256.get(archive_name), desc=name)
    except DownloadError as exc:
        raise DownloadError(f"{exc}\nTo work offline, download {url} on another machine and extract it so "
                            f"that {target}/rgb.txt exists (or put the .tgz at {to / archive_name}), or "
                            f"name a mirror with --mirror or ${MIRROR_ENV}.") from exc
    tmp = to / f".{name}.extracting"
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        try:
            _extract_tgz(archive, tmp)
        except (tarfile.TarError, EOFError, gzip.BadGzipFile, zlib.error) as exc:
            reason = str(exc) or type(exc).__name__
            raise DownloadError(f"{archive}: corrupt archive ({reason}); moved to {_move_aside(archive)}, "
                                "run again to download it again") from exc
        inner = tmp / name
        missing = [f for f in ("rgb.txt", "depth.txt", "groundtruth.txt") if not (inner / f).is_file()]
        if missing:
            raise DownloadError(f"{archive}: archive lacks {', '.join(f'{name}/{f}' for f in missing)}; not a "
                                f"TUM sequence archive - moved to {_move_aside(archive)}; check the URL {url}")
        if target.exists() or target.is_symlink():
            # Not ours (extraction renames a whole tree into place): keep it, under another name.
            aside = target.with_name(f"{name}.incomplete")
            k = 1
            while aside.exists():
                k += 1
                aside = target.with_name(f"{name}.incomplete{k}")
            target.replace(aside)
            logger.warning("%s was incomplete (no rgb.txt/depth.txt); moved it to %s", target, aside)
        inner.replace(target)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return target
