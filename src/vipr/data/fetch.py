"""``vipr fetch``: download the released 7-Scenes and Cambridge Landmarks and unpack them for the readers.

What ``vipr fetch 7scenes|cambridge --out OUT`` leaves (docs/design.md §3)::

    OUT/<scene>/TrainSplit.txt, TestSplit.txt,        7-Scenes (vipr.data.sevenscenes); the zip of each
        seq-XX/frame-XXXXXX.color.png|depth.png|pose.txt  sequence inside a scene zip is unpacked too
    OUT/<Landmark>/dataset_train.txt, dataset_test.txt,   Cambridge Landmarks (vipr.data.cambridge)
        seqN/frameXXXXX.png
    OUT/<name>/.vipr-fetch.json     marker: this folder was unpacked completely (a rerun skips it)
    OUT/fetch-manifest.json         per dataset and scene: URL, archive size and the sha256 of what was fetched
    OUT/.downloads/<name>.zip.part  a download under way; a rerun continues it with an HTTP Range request
    OUT/.downloads/<name>.zip       a finished archive, removed after unpacking unless ``keep_archives``;
                                    one placed here by hand is unpacked without any download

Every step survives an interruption: a download grows ``.part`` and is renamed when complete, a
scene is unpacked into ``OUT/.unpacking-<name>`` and renamed into place with its marker inside,
and the manifest is written atomically. Dot folders are no scenes to the readers, so ``OUT`` reads
as a dataset root at any moment. An archive is unpacked only after every member is checked: no
absolute path, drive letter, ``..`` component or symbolic link, the scene's total unpacked size
within a limit, and no member that expands far beyond its compressed size (a zip bomb).
"""

from __future__ import annotations

import http.client
import json
import os
import re
import shutil
import stat
import sys
import urllib.error
import urllib.request
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path

from vipr.core.errors import ConfigError, DataError
from vipr.core.files import atomic_write_json, file_sha256, is_disk_full, no_space

__all__ = ["DOWNLOADS", "MANIFEST", "MARKER", "RELEASES", "download", "fetch", "unpack"]

SEVEN_SCENES = ("chess", "fire", "heads", "office", "pumpkin", "redkitchen", "stairs")
SEVEN_SCENES_URL = "https://download.microsoft.com/download/2/8/5/28564B23-0828-408F-8631-23B1EFF1DAC8/{name}.zip"
# The University of Cambridge repository publishes each landmark of PoseNet (Kendall et al., 2015)
# as its own record, https://www.repository.cam.ac.uk/handle/1810/<handle>, the records the
# dataset's project page (mi.eng.cam.ac.uk/projects/relocalisation) links to.
CAMBRIDGE_HANDLES = {
    "KingsCollege": 251342,
    "OldHospital": 251340,
    "ShopFacade": 251336,
    "StMarysChurch": 251294,
    "GreatCourt": 251291,
    "Street": 251292,
}
CAMBRIDGE_URL = "https://www.repository.cam.ac.uk/bitstream/handle/1810/{handle}/{name}.zip"
# sha256 of released archives, "<dataset>/<name>" -> hex digest. Neither publisher gives one, so it
# is empty: each fetch records the sha256 of what it got in the manifest instead.
PUBLISHED_SHA256: dict[str, str] = {}

MANIFEST = "fetch-manifest.json"
MARKER = ".vipr-fetch.json"
DOWNLOADS = ".downloads"
PART_SUFFIX = ".part"
UNPACKING_PREFIX = ".unpacking-"
DEFAULT_MAX_UNPACKED_GB = 20.0
# Deflate expands at most about 1000:1 and the released images barely compress, so a member that
# expands more than this is a zip bomb; members under RATIO_MIN_BYTES cannot hurt at any ratio.
MAX_RATIO = 100.0
RATIO_MIN_BYTES = 1 << 20
# Seconds a connection or a read waits for the server: offline machines fail at once, a stalled
# transfer is retried.
TIMEOUT_S = 15.0
# Tries of one download when the connection breaks off mid-transfer; each continues the part.
ATTEMPTS = 3
CHUNK_BYTES = 1 << 20
USER_AGENT = "vipr-fetch (python urllib)"


@dataclass(frozen=True)
class Release:
    """One released dataset: the URL of each scene's zip (a zip holding the folder ``<name>/``), and
    whether that folder holds one zip per sequence to unpack in place (7-Scenes)."""

    urls: dict[str, str]
    nested_zips: bool


RELEASES: dict[str, Release] = {
    "7scenes": Release({name: SEVEN_SCENES_URL.format(name=name) for name in SEVEN_SCENES}, nested_zips=True),
    "cambridge": Release({name: CAMBRIDGE_URL.format(handle=handle, name=name)
                          for name, handle in CAMBRIDGE_HANDLES.items()}, nested_zips=False),
}


class _BrokenOff(Exception):
    """A transfer that stopped before its end; the part file keeps what arrived."""


def fetch(dataset: str, out: str | Path, scenes: list[str] | None = None, *, mirror: str | None = None,
          max_unpacked_gb: float = DEFAULT_MAX_UNPACKED_GB, keep_archives: bool = False,
          progress: bool = True) -> dict[str, bool]:
    """Download and unpack the ``scenes`` of ``dataset`` into ``out``.

    Args:
        dataset: a key of :data:`RELEASES` (``"7scenes"`` or ``"cambridge"``).
        out: the dataset root to fill (created where missing).
        scenes: scene (landmark) names, None for all of the release.
        mirror: a base URL serving the same file names (``<mirror>/<name>.zip``) instead of the publishers.
        max_unpacked_gb: the most one scene may take unpacked, in GB (1e9 bytes).
        keep_archives: keep ``out/.downloads/<name>.zip`` after unpacking.
        progress: a byte progress bar on a terminal and one line per step on stderr.

    Returns:
        Per scene, True where it was unpacked now, False where a previous run had done it.
    """
    names, out = _check_request(dataset, out, scenes, mirror, max_unpacked_gb)
    release = RELEASES[dataset]
    done = {}
    for name in names:
        url = f"{mirror.rstrip('/')}/{name}.zip" if mirror else release.urls[name]
        done[name] = fetch_scene(dataset, name, url, out, nested_zips=release.nested_zips,
                                 max_bytes=int(max_unpacked_gb * 1e9), keep_archive=keep_archives, progress=progress)
    return done


def _check_request(dataset: str, out: str | Path, scenes: list[str] | None, mirror: str | None,
                   max_unpacked_gb: float) -> tuple[list[str], Path]:
    """The scene names to fetch and the created ``out`` folder; ConfigError for a bad argument."""
    if dataset not in RELEASES:
        raise ConfigError(f"vipr fetch: unknown dataset {dataset!r}; expected one of {', '.join(RELEASES)}")
    known = RELEASES[dataset].urls
    if scenes is None:
        names = list(known)
    elif isinstance(scenes, str) or not scenes:
        raise ConfigError(f"vipr fetch {dataset}: --scenes expects a list of names like '[{', '.join(list(known)[:2])}]', "
                          f"got {scenes!r}")
    else:
        names = list(dict.fromkeys(scenes))
    unknown = [name for name in names if name not in known]
    if unknown:
        raise ConfigError(f"vipr fetch {dataset}: unknown scene{'s' if len(unknown) > 1 else ''} "
                          f"{', '.join(map(repr, unknown))}; expected some of {', '.join(known)}")
    if mirror is not None and not re.match(r"(https?|file)://", mirror):
        raise ConfigError(f"vipr fetch: --mirror expects a URL like https://host/path, got {mirror!r}")
    if not max_unpacked_gb > 0:
        raise ConfigError(f"vipr fetch: --max_unpacked_gb expects a positive number of GB, got {max_unpacked_gb}")
    out = Path(out).expanduser()
    if out.exists() and not out.is_dir():
        raise ConfigError(f"vipr fetch: --out {out} is a file; expected a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as error:  # a file where a parent folder should be, no permission
        raise ConfigError(f"vipr fetch: --out {out}: cannot create it ({error.strerror}); expected a folder "
                          "that exists or can be made") from None
    return names, out


def fetch_scene(dataset: str, name: str, url: str, out: Path, *, nested_zips: bool, max_bytes: int,
                keep_archive: bool = False, progress: bool = True) -> bool:
    """Fetch one scene into ``out/<name>``: False where its marker shows it done (nothing is requested)."""
    target = out / name
    if (target / MARKER).is_file():
        _say(progress, f"{name}: already in {target}, skipped")
        return False
    if target.exists():
        raise DataError(f"{target} exists but was not unpacked by vipr fetch (it has no {MARKER}); move it away "
                        f"to fetch {name} again, or read it as it is")
    archive = out / DOWNLOADS / f"{name}.zip"
    if archive.is_file():
        _say(progress, f"{name}: using {archive}")
    else:
        _say(progress, f"{name}: downloading {url}")
    download(url, archive, progress=progress)
    digest = _verified_sha256(archive, url, PUBLISHED_SHA256.get(f"{dataset}/{name}"))
    _record(out, dataset, name, {"url": url, "archive": archive.name, "bytes": archive.stat().st_size,
                                 "sha256": digest, "published_sha256": PUBLISHED_SHA256.get(f"{dataset}/{name}")})
    unpack(archive, url, out, name, nested_zips=nested_zips, max_bytes=max_bytes,
           marker={"dataset": dataset, "name": name, "url": url, "sha256": digest})
    if not keep_archive:
        archive.unlink()
    _say(progress, f"{name}: unpacked into {target}")
    return True


def _say(progress: bool, line: str) -> None:
    if progress:
        print(f"vipr fetch: {line}", file=sys.stderr, flush=True)


# -- download ------------------------------------------------------------------------------------
def download(url: str, target: Path, *, progress: bool = True) -> Path:
    """``url`` as the file ``target``, downloaded through ``target.part`` where ``target`` is missing.

    A part left by an earlier run is continued with ``Range: bytes=<its size>-``; a server that
    answers 200 instead sends the whole file, which replaces the part. The finished size must
    equal Content-Length (or the Content-Range total); the part is then renamed to ``target``.
    A transfer that breaks off is continued up to :data:`ATTEMPTS` times.

    Raises:
        DataError: the server cannot be reached or answers an error (one line naming the URL, the
            --mirror option and where a manual download goes), or the transfer keeps breaking off.
    """
    if target.is_file():
        return target
    target.parent.mkdir(parents=True, exist_ok=True)
    part = target.with_name(target.name + PART_SUFFIX)
    for attempt in range(1, ATTEMPTS + 1):
        try:
            _transfer(url, part, target, progress)
            break
        except _BrokenOff as error:
            if attempt == ATTEMPTS:
                raise DataError(f"download of {url} broke off {ATTEMPTS} times, the last after {_size(part)} bytes "
                                f"({error}); run the same command again to continue from {part}") from None
    os.replace(part, target)
    return target


def _transfer(url: str, part: Path, target: Path, progress: bool) -> None:
    """One request: append to ``part`` from its size (206) or write it anew (200)."""
    have = _size(part)
    response = _open(url, have, target)
    with response:
        code = getattr(response, "code", None)
        if code == 416:
            # The range starts at or past the end: the part is complete already, or not this file.
            total = _range_total(response.headers.get("Content-Range", ""))
            if total == have:
                return
            part.unlink()
            return _transfer(url, part, target, progress)
        if code == 206:
            start, total = _content_range(response.headers.get("Content-Range", ""), url)
            if start != have:
                raise DataError(f"{url}: asked for bytes from {have}, the server sent bytes from {start}; "
                                f"remove {part} and run again")
        else:
            length = response.headers.get("Content-Length")
            start, total = 0, int(length) if length and length.isdigit() else None
        _copy(response, part, start, total, target.stem, progress)
    if total is not None and _size(part) != total:
        raise _BrokenOff(f"{_size(part)} of {total} bytes")


def _open(url: str, have: int, target: Path):
    headers = {"User-Agent": USER_AGENT, **({"Range": f"bytes={have}-"} if have else {})}
    try:
        return urllib.request.urlopen(urllib.request.Request(url, headers=headers), timeout=TIMEOUT_S)
    except urllib.error.HTTPError as error:
        if error.code == 416 and have:
            return error
        raise DataError(f"{url}: the server answered {error.code} {error.reason}; {_advice(target)}") from None
    except (urllib.error.URLError, OSError, http.client.HTTPException, ValueError) as error:
        reason = getattr(error, "reason", error)
        reason = getattr(reason, "strerror", None) or reason
        raise DataError(f"cannot download {url} ({reason}); {_advice(target)}") from None


def _advice(target: Path) -> str:
    part = target.with_name(target.name + PART_SUFFIX)
    resume = f" (a rerun continues the {_size(part)} bytes in {part})" if _size(part) else ""
    return (f"check the network, pass --mirror URL (a server with the same file names), or download the file "
            f"yourself to {target} and run again{resume}")


def _copy(response, part: Path, start: int, total: int | None, name: str, progress: bool) -> None:
    from tqdm import tqdm

    # disable=None: a bar on a terminal only.
    # Unbuffered: a full disk fails the write that found it, and closing has nothing left to flush.
    with open(part, "ab" if start else "wb", buffering=0) as handle, \
            tqdm(total=total, initial=start, unit="B", unit_scale=True, unit_divisor=1024, desc=name,
                 disable=None if progress else True, leave=False) as bar:
        while True:
            try:
                chunk = response.read(CHUNK_BYTES)
            except (OSError, http.client.HTTPException) as error:
                raise _BrokenOff(f"{type(error).__name__}: {error}") from None
            if not chunk:
                break
            try:
                view = memoryview(chunk)
                while view:
                    view = view[handle.write(view):]
            except OSError as error:
                if is_disk_full(error):
                    # The .part keeps what was written; a rerun continues it with a Range request.
                    raise no_space(part) from None
                raise
            bar.update(len(chunk))


def _content_range(header: str, url: str) -> tuple[int, int | None]:
    """``(first byte, total size or None)`` of a Content-Range header ``bytes 100-199/200``."""
    match = re.fullmatch(r"bytes (\d+)-(\d+)/(\d+|\*)", header.strip())
    if match is None:
        raise DataError(f"{url}: answered a range request without a valid Content-Range header (got {header!r})")
    return int(match[1]), None if match[3] == "*" else int(match[3])


def _range_total(header: str) -> int | None:
    """The total of a 416 answer's ``bytes */200``; None where the server gives none."""
    match = re.fullmatch(r"bytes \*/(\d+)", header.strip())
    return int(match[1]) if match else None


def _size(path: Path) -> int:
    try:
        return path.stat().st_size
    except FileNotFoundError:
        return 0


def _verified_sha256(archive: Path, url: str, published: str | None) -> str:
    """The sha256 of ``archive``; where a published one differs, the file is removed and DataError raised."""
    digest = file_sha256(archive)
    if published is not None and digest != published.lower():
        archive.unlink()
        raise DataError(f"{archive} (from {url}): sha256 {digest} differs from the published {published}; "
                        "removed it, run again to download it anew")
    return digest


def _record(out: Path, dataset: str, name: str, entry: dict) -> None:
    """Add ``entry`` to the manifest's ``dataset`` section under ``name`` (an atomic rewrite)."""
    path = out / MANIFEST
    manifest = {}
    if path.is_file():
        try:
            manifest = json.loads(path.read_text(encoding="utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError) as error:
            raise DataError(f"{path}: not a JSON manifest ({error}); remove it and run again") from None
    manifest.setdefault(dataset, {})[name] = entry
    atomic_write_json(path, manifest)


# -- unpack --------------------------------------------------------------------------------------
def unpack(archive: Path, url: str, out: Path, name: str, *, nested_zips: bool, max_bytes: int,
           max_ratio: float = MAX_RATIO, marker: dict | None = None) -> Path:
    """Unpack the folder ``name/`` of ``archive`` to ``out/name``, every member checked first.

    The archive is unpacked into ``out/.unpacking-<name>`` (the same filesystem, so the final
    rename is atomic); with ``nested_zips`` each ``name/*.zip`` is then unpacked in place and
    removed. ``marker`` is written into the folder before the rename, so a folder with a marker is
    always complete. An archive that is not a zip is removed.

    Raises:
        DataError: naming the archive, its URL and the refused member (or the missing folder).
    """
    staging = out / f"{UNPACKING_PREFIX}{name}"
    # Left by an interrupted run; one fetch at a time writes to one OUT.
    shutil.rmtree(staging, ignore_errors=True)
    staging.mkdir()
    what = f"{archive} (from {url})"
    try:
        try:
            used = _extract(archive, staging, used=0, max_bytes=max_bytes, max_ratio=max_ratio, what=what)
        except _NotAZip as error:
            archive.unlink()
            raise DataError(f"{what}: not a zip archive ({error}); removed it, run again to download it anew") from None
        folder = staging / name
        if not folder.is_dir():
            raise DataError(f"{what}: holds no folder {name}/ (expected the released layout, {name}/… inside)")
        if nested_zips:
            for inner in sorted(folder.glob("*.zip")):
                inner_what = f"{inner.name} in {what}"
                # The inner zip is removed once unpacked: its own bytes no longer count.
                used -= inner.stat().st_size
                try:
                    used = _extract(inner, folder, used=used, max_bytes=max_bytes, max_ratio=max_ratio, what=inner_what)
                except _NotAZip as error:
                    raise DataError(f"{inner_what}: not a zip archive ({error})") from None
                if not (folder / inner.stem).is_dir():
                    raise DataError(f"{inner_what}: holds no folder {inner.stem}/ (expected {inner.stem}/frame-…)")
                inner.unlink()
        atomic_write_json(folder / MARKER, marker or {"url": url})
        os.rename(folder, out / name)
    except OSError as error:
        if is_disk_full(error):
            # The staging folder goes; the archive stays in place for the rerun to unpack.
            raise no_space(out / name) from None
        raise
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return out / name


class _NotAZip(Exception):
    """An archive zipfile cannot read (not a zip, cut short, a CRC mismatch)."""


def _extract(path: Path, dest: Path, *, used: int, max_bytes: int, max_ratio: float, what: str) -> int:
    """Extract every member of the zip ``path`` under ``dest`` after checking them all; returns
    ``used`` plus their uncompressed sizes.

    The declared sizes bound what is written: zipfile stops each member at its declared size and
    fails on a CRC mismatch.
    """
    try:
        with zipfile.ZipFile(path) as archive:
            members = archive.infolist()
            checked = []
            for info in members:
                parts = _member_parts(info, what, max_ratio)
                used += info.file_size
                if used > max_bytes:
                    raise DataError(f"{what}: refused member {info.filename!r}: unpacking it would exceed "
                                    f"{max_bytes / 1e9:g} GB for this scene (raise --max_unpacked_gb if the "
                                    "archive is the one you expect)")
                checked.append((info, parts))
            for info, parts in checked:
                _write_member(archive, info, dest.joinpath(*parts), what)
    except (zipfile.BadZipFile, zlib.error, EOFError) as error:
        raise _NotAZip(str(error)) from None
    return used


def _member_parts(info: zipfile.ZipInfo, what: str, max_ratio: float) -> tuple[str, ...]:
    """The path components of a member, or DataError naming it where it is unsafe."""
    name = info.filename
    # Both separators count: a backslash is one on Windows, and some zip tools write it.
    parts = tuple(part for part in re.split(r"[/\\]", name) if part not in ("", "."))
    reason = None
    if name.startswith(("/", "\\")) or re.match(r"[A-Za-z]:", name):
        reason = "an absolute path"
    elif ".." in parts:
        reason = "a '..' component, which points outside the target"
    elif stat.S_ISLNK(info.external_attr >> 16):
        reason = "a symbolic link"
    elif info.file_size > RATIO_MIN_BYTES and info.file_size > max_ratio * max(info.compress_size, 1):
        reason = (f"it expands {info.compress_size} bytes to {info.file_size}, more than {max_ratio:g} times "
                  "(a zip bomb)")
    elif not parts:
        reason = "an empty path"
    if reason is not None:
        raise DataError(f"{what}: refused member {name!r}: {reason}; nothing was unpacked")
    return parts


def _write_member(archive: zipfile.ZipFile, info: zipfile.ZipInfo, target: Path, what: str) -> None:
    if info.filename.endswith(("/", "\\")):
        target.mkdir(parents=True, exist_ok=True)
        return
    target.parent.mkdir(parents=True, exist_ok=True)
    try:
        # "x": a member named twice is an error, not a silent overwrite.
        with archive.open(info) as source, open(target, "xb") as sink:
            shutil.copyfileobj(source, sink, CHUNK_BYTES)
    except (FileExistsError, IsADirectoryError, NotADirectoryError) as error:
        raise DataError(f"{what}: member {info.filename!r} collides with another member ({error.strerror})") from None


# -- vipr fetch ----------------------------------------------------------------------------------
def declare_fetch(parser) -> None:
    """The options of ``vipr fetch`` on a :class:`~vipr.orchestration.parsing.ToolParser`."""
    from jsonargparse import ActionYesNo

    parser.add_argument("dataset", type=str, help="7scenes (Microsoft 7-Scenes) or cambridge (Cambridge Landmarks)")
    parser.add_argument("--out", type=str, required=True,
                        help="dataset root to fill: OUT/<scene>/ in the layout of --dataset.format 7scenes|cambridge")
    parser.add_argument("--scenes", type=list[str] | None, default=None,
                        help=f"scenes to fetch, e.g. '[chess, fire]' (default: all); 7scenes: {', '.join(SEVEN_SCENES)}; "
                             f"cambridge: {', '.join(CAMBRIDGE_HANDLES)}")
    parser.add_argument("--mirror", type=str | None, default=None,
                        help="base URL serving the same file names (<mirror>/<scene>.zip) instead of the publishers")
    parser.add_argument("--max_unpacked_gb", type=float, default=DEFAULT_MAX_UNPACKED_GB,
                        help="refuse a scene whose archive would unpack to more than this many GB")
    parser.add_argument("--keep_archives", action=ActionYesNo, default=False,
                        help=f"keep the downloaded zips in OUT/{DOWNLOADS}/ after unpacking")


def run_fetch(options) -> None:
    done = fetch(options.dataset, options.out, options.scenes, mirror=options.mirror,
                 max_unpacked_gb=options.max_unpacked_gb, keep_archives=options.keep_archives)
    fetched = [name for name, new in done.items() if new]
    skipped = [name for name, new in done.items() if not new]
    print(f"vipr fetch: {options.dataset} {', '.join(done)} in {options.out} "
          f"(fetched {len(fetched)}, already there {len(skipped)}; manifest {Path(options.out) / MANIFEST})")
