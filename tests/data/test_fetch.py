"""``vipr fetch``: released archives from a loopback server unpack into the layouts the readers read,
downloads resume, and unsafe or broken archives are refused without leaving anything behind."""

from __future__ import annotations

import hashlib
import http.server
import io
import json
import os
import re
import stat
import zipfile
from pathlib import Path

import pytest
import torch
from datasets import known_poses, write_cambridge, write_seven_scenes
from helpers import free_port, loopback_server

from vipr.core.errors import DataError
from vipr.data import fetch as fetching
from vipr.data.fetch import DOWNLOADS, MANIFEST, MARKER, fetch
from vipr.data.readers import read_sequences
from vipr.orchestration import cli


@pytest.fixture(autouse=True)
def no_proxy_for_loopback(monkeypatch):
    """Requests to the loopback server go straight to it, also where a proxy is configured."""
    for name in ("no_proxy", "NO_PROXY"):
        monkeypatch.setenv(name, "127.0.0.1")


class Served:
    """What the loopback server serves (file name -> bytes), how it behaves, and what it was asked."""

    def __init__(self):
        self.files: dict[str, bytes] = {}
        self.requests: list[tuple[str, str | None]] = []
        self.ignore_range = False
        self.drop_once: set[str] = set()
        self.url = ""


def handler_for(served: Served):
    class Handler(http.server.BaseHTTPRequestHandler):
        def log_message(self, *args):
            pass

        def do_GET(self):
            name, wanted = self.path.lstrip("/"), self.headers.get("Range")
            served.requests.append((name, wanted))
            if name not in served.files:
                self.send_error(404)
                return
            data, start = served.files[name], 0
            match = re.fullmatch(r"bytes=(\d+)-", wanted or "")
            if match and not served.ignore_range:
                start = int(match[1])
                if start >= len(data):
                    self.send_response(416)
                    self.send_header("Content-Range", f"bytes */{len(data)}")
                    self.send_header("Content-Length", "0")
                    self.end_headers()
                    return
                self.send_response(206)
                self.send_header("Content-Range", f"bytes {start}-{len(data) - 1}/{len(data)}")
            else:
                self.send_response(200)
            body = data[start:]
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            if name in served.drop_once:
                # Half the body, then the server closes the connection: the client sees a short transfer.
                served.drop_once.discard(name)
                self.wfile.write(body[:len(body) // 2])
                return
            self.wfile.write(body)

    return Handler


@pytest.fixture
def server():
    served = Served()
    with loopback_server(handler_for(served)) as served.url:
        yield served


# -- archives in the released layouts -------------------------------------------------------------
def zip_bytes(members: list[tuple[str | zipfile.ZipInfo, bytes]], compression=zipfile.ZIP_DEFLATED) -> bytes:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", compression) as archive:
        for name, data in members:
            archive.writestr(name, data)
    return buffer.getvalue()


def folder_members(folder: Path, prefix: str) -> list[tuple[str, bytes]]:
    """Every file under ``folder`` as ``(prefix/relative path, bytes)``, after a directory entry ``prefix/``."""
    files = sorted(path for path in folder.rglob("*") if path.is_file())
    return [(f"{prefix}/", b""), *((f"{prefix}/{path.relative_to(folder).as_posix()}", path.read_bytes())
                                   for path in files)]


def seven_scenes_zip(released: Path, scene: str, offset: float = 0.0,
                     extra: list[tuple[str | zipfile.ZipInfo, bytes]] = (),
                     inner_extra: list[tuple[str | zipfile.ZipInfo, bytes]] = ()) -> bytes:
    """A scene zip as Microsoft publishes it: ``<scene>/`` with the split files and one zip per sequence,
    each holding ``seq-XX/frame-…``; the scene is also written unzipped under ``released`` for reference."""
    folder = write_seven_scenes(released, {"seq-01": known_poses(5, offset), "seq-02": known_poses(5, offset + 1.0)},
                                train=["seq-01"], test=["seq-02"], scene=scene, released=True)
    # The extra members come first: each case's member is the first the checks meet.
    members = [(f"{scene}/", b""), *extra, *((f"{scene}/{name}", (folder / name).read_bytes())
                                             for name in ("TrainSplit.txt", "TestSplit.txt"))]
    for sequence in ("seq-01", "seq-02"):
        inner = folder_members(folder / sequence, sequence)
        inner[1:1] = inner_extra if sequence == "seq-01" else []
        # The frames are PNGs already: the publisher stores the sequence zips without compressing them again.
        members.append((f"{scene}/{sequence}.zip", zip_bytes(inner, zipfile.ZIP_STORED)))
    return zip_bytes(members)


def cambridge_zip(released: Path, landmark: str) -> bytes:
    folder = write_cambridge(released / landmark, train={"seq1": known_poses(5)}, test={"seq2": known_poses(4, 2.0)})
    return zip_bytes(folder_members(folder, landmark))


def same_sequences(fetched, reference) -> None:
    assert [s.name for s in fetched] == [s.name for s in reference]
    for ours, theirs in zip(fetched, reference):
        assert torch.equal(ours.positions, theirs.positions) and torch.equal(ours.quaternions, theirs.quaternions)
        assert [path.read_bytes() for path in ours.images] == [path.read_bytes() for path in theirs.images]


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


# -- fetching -------------------------------------------------------------------------------------
def test_two_scenes_from_a_mirror_read_with_the_seven_scenes_reader(server, tmp_path):
    released = tmp_path / "released"
    for offset, scene in enumerate(("chess", "fire")):
        server.files[f"{scene}.zip"] = seven_scenes_zip(released, scene, offset=10.0 * offset)
    out = tmp_path / "out"
    assert fetch("7scenes", out, ["chess", "fire"], mirror=server.url + "/", progress=False) == {"chess": True,
                                                                                                 "fire": True}
    for split in ("train", "test"):
        same_sequences(read_sequences(out, "7scenes", split), read_sequences(released, "7scenes", split))
    assert read_sequences(out, "7scenes", "train", ["fire"])[0].depths is not None
    # The sequence zips are unpacked and gone, the scene archives removed once unpacked.
    assert sorted(path.name for path in (out / "chess").iterdir()) == [MARKER, "TestSplit.txt", "TrainSplit.txt",
                                                                      "seq-01", "seq-02"]
    assert list((out / DOWNLOADS).iterdir()) == []
    manifest = json.loads((out / MANIFEST).read_text())
    for scene in ("chess", "fire"):
        entry = manifest["7scenes"][scene]
        assert entry["url"] == f"{server.url}/{scene}.zip" and entry["sha256"] == sha256(server.files[f"{scene}.zip"])
        assert entry["bytes"] == len(server.files[f"{scene}.zip"]) and entry["published_sha256"] is None
        assert json.loads((out / scene / MARKER).read_text())["sha256"] == entry["sha256"]


def test_a_cambridge_landmark_reads_with_the_cambridge_reader(server, tmp_path):
    released = tmp_path / "released"
    server.files["KingsCollege.zip"] = cambridge_zip(released, "KingsCollege")
    out = tmp_path / "out"
    fetch("cambridge", out, ["KingsCollege"], mirror=server.url, keep_archives=True, progress=False)
    for split in ("train", "test"):
        same_sequences(read_sequences(out, "cambridge", split), read_sequences(released, "cambridge", split))
    assert (out / DOWNLOADS / "KingsCollege.zip").read_bytes() == server.files["KingsCollege.zip"]


def test_a_rerun_skips_finished_scenes_without_a_request(server, tmp_path):
    server.files["chess.zip"] = seven_scenes_zip(tmp_path / "released", "chess")
    out = tmp_path / "out"
    fetch("7scenes", out, ["chess"], mirror=server.url, progress=False)
    server.requests.clear()
    assert fetch("7scenes", out, ["chess"], mirror=server.url, progress=False) == {"chess": False}
    assert server.requests == []


def test_a_broken_off_download_continues_with_a_range_request(server, tmp_path):
    data = seven_scenes_zip(tmp_path / "released", "chess")
    server.files["chess.zip"] = data
    server.drop_once.add("chess.zip")
    out = tmp_path / "out"
    fetch("7scenes", out, ["chess"], mirror=server.url, keep_archives=True, progress=False)
    assert server.requests == [("chess.zip", None), ("chess.zip", f"bytes={len(data) // 2}-")]
    assert sha256((out / DOWNLOADS / "chess.zip").read_bytes()) == sha256(data)
    assert json.loads((out / MANIFEST).read_text())["7scenes"]["chess"]["sha256"] == sha256(data)
    assert read_sequences(out, "7scenes", "train")


@pytest.mark.parametrize("kept", ["half", "all"])
def test_a_part_left_by_an_earlier_run_is_continued(server, tmp_path, kept):
    data = seven_scenes_zip(tmp_path / "released", "chess")
    server.files["chess.zip"] = data
    out = tmp_path / "out"
    have = len(data) // 2 if kept == "half" else len(data)
    (out / DOWNLOADS).mkdir(parents=True)
    (out / DOWNLOADS / "chess.zip.part").write_bytes(data[:have])
    fetch("7scenes", out, ["chess"], mirror=server.url, keep_archives=True, progress=False)
    # A complete part gets a 416 answer (nothing left to send) and is used as it is.
    assert server.requests == [("chess.zip", f"bytes={have}-")]
    assert (out / DOWNLOADS / "chess.zip").read_bytes() == data
    assert not (out / DOWNLOADS / "chess.zip.part").exists()


def test_a_server_ignoring_range_replaces_the_part(server, tmp_path):
    data = seven_scenes_zip(tmp_path / "released", "chess")
    server.files["chess.zip"] = data
    server.ignore_range = True
    out = tmp_path / "out"
    (out / DOWNLOADS).mkdir(parents=True)
    # Bytes that are not the file's: appending the 200 answer to them would give a broken archive.
    (out / DOWNLOADS / "chess.zip.part").write_bytes(b"x" * 100)
    fetch("7scenes", out, ["chess"], mirror=server.url, keep_archives=True, progress=False)
    assert server.requests == [("chess.zip", "bytes=100-")]
    assert (out / DOWNLOADS / "chess.zip").read_bytes() == data
    assert read_sequences(out, "7scenes", "test")


def test_an_archive_placed_by_hand_is_unpacked_without_a_request(server, tmp_path):
    data = seven_scenes_zip(tmp_path / "released", "chess")
    out = tmp_path / "out"
    (out / DOWNLOADS).mkdir(parents=True)
    (out / DOWNLOADS / "chess.zip").write_bytes(data)
    fetch("7scenes", out, ["chess"], mirror=server.url, progress=False)
    assert server.requests == [] and read_sequences(out, "7scenes", "train")
    assert json.loads((out / MANIFEST).read_text())["7scenes"]["chess"]["sha256"] == sha256(data)


def test_a_published_sha256_is_checked(server, tmp_path, monkeypatch):
    data = seven_scenes_zip(tmp_path / "released", "chess")
    server.files["chess.zip"] = data
    out = tmp_path / "out"
    monkeypatch.setitem(fetching.PUBLISHED_SHA256, "7scenes/chess", "0" * 64)
    with pytest.raises(DataError, match=rf"chess.zip \(from {re.escape(server.url)}/chess.zip\): sha256 "
                                        rf"{sha256(data)} differs from the published 0{{64}}"):
        fetch("7scenes", out, ["chess"], mirror=server.url, progress=False)
    assert list((out / DOWNLOADS).iterdir()) == [] and not (out / "chess").exists()
    monkeypatch.setitem(fetching.PUBLISHED_SHA256, "7scenes/chess", sha256(data))
    fetch("7scenes", out, ["chess"], mirror=server.url, progress=False)
    assert json.loads((out / MANIFEST).read_text())["7scenes"]["chess"]["published_sha256"] == sha256(data)


def test_a_download_that_is_no_zip_is_removed_with_an_error_naming_it(server, tmp_path):
    server.files["chess.zip"] = b"<html><body>Sign in to download</body></html>"
    out = tmp_path / "out"
    with pytest.raises(DataError) as error:
        fetch("7scenes", out, ["chess"], mirror=server.url, progress=False)
    message = str(error.value)
    assert f"{out / DOWNLOADS / 'chess.zip'} (from {server.url}/chess.zip): not a zip archive" in message
    assert list((out / DOWNLOADS).iterdir()) == []
    assert sorted(path.name for path in out.iterdir()) == [DOWNLOADS, MANIFEST]


def test_a_missing_file_names_the_answer_and_the_url(server, tmp_path):
    with pytest.raises(DataError, match=rf"{re.escape(server.url)}/chess.zip: the server answered 404"):
        fetch("7scenes", tmp_path / "out", ["chess"], mirror=server.url, progress=False)


def test_an_unreachable_server_is_one_line_naming_the_url_and_the_ways_out(tmp_path):
    port = free_port()
    # The port is closed now: the connection is refused.
    out = tmp_path / "out"
    with pytest.raises(DataError) as error:
        fetch("7scenes", out, ["chess"], mirror=f"http://127.0.0.1:{port}", progress=False)
    message = str(error.value)
    assert message.startswith(f"cannot download http://127.0.0.1:{port}/chess.zip (")
    assert "--mirror" in message and str(out / DOWNLOADS / "chess.zip") in message
    assert "\n" not in message


# -- unsafe archives ------------------------------------------------------------------------------
def symlink(name: str) -> zipfile.ZipInfo:
    info = zipfile.ZipInfo(name)
    info.external_attr = (stat.S_IFLNK | 0o777) << 16
    return info


UNSAFE = {
    "absolute": ("outer", "/{tmp}/evil.txt"),
    "dot-dot": ("outer", "chess/../../evil.txt"),
    "backslash dot-dot": ("outer", "chess\\..\\..\\evil.txt"),
    "drive letter": ("outer", "C:/evil.txt"),
    "symlink": ("outer", "chess/evil-link"),
    "inner dot-dot": ("inner", "seq-01/../../../evil.txt"),
    "inner symlink": ("inner", "seq-01/evil-link"),
}


@pytest.mark.parametrize("case", UNSAFE)
def test_unsafe_members_are_refused_by_name_and_nothing_is_written(server, tmp_path, case):
    level, name = UNSAFE[case]
    name = name.format(tmp=str(tmp_path).lstrip("/"))
    member = (symlink(name) if "link" in name else name, str(tmp_path / "evil.txt").encode())
    server.files["chess.zip"] = seven_scenes_zip(tmp_path / "released", "chess",
                                                 extra=[member] if level == "outer" else [],
                                                 inner_extra=[member] if level == "inner" else [])
    out = tmp_path / "out"
    with pytest.raises(DataError, match=f"refused member {re.escape(repr(name))}"):
        fetch("7scenes", out, ["chess"], mirror=server.url, progress=False)
    assert_nothing_unpacked(tmp_path, out)


def assert_nothing_unpacked(tmp_path: Path, out: Path) -> None:
    """No scene, no staging folder, no file outside the target; the archive is kept for a look or a rerun."""
    assert sorted(path.name for path in out.iterdir()) == [DOWNLOADS, MANIFEST]
    assert [path.name for path in (out / DOWNLOADS).iterdir()] == ["chess.zip"]
    assert [path for path in tmp_path.rglob("*") if "evil" in path.name or path.is_symlink()] == []
    assert not Path("C:").exists() and not Path(os.getcwd(), "evil.txt").exists()


def test_a_member_expanding_like_a_zip_bomb_is_refused(server, tmp_path):
    bomb = "chess/seq-01/frame-000099.color.png"
    server.files["chess.zip"] = seven_scenes_zip(tmp_path / "released", "chess", extra=[(bomb, bytes(4 << 20))])
    out = tmp_path / "out"
    with pytest.raises(DataError, match=f"refused member '{bomb}': it expands .* more than 100 times"):
        fetch("7scenes", out, ["chess"], mirror=server.url, progress=False)
    assert_nothing_unpacked(tmp_path, out)


def test_a_scene_over_the_size_limit_is_refused_and_unpacks_with_a_higher_one(server, tmp_path):
    big = zipfile.ZipInfo("chess/notes.bin")
    big.compress_type = zipfile.ZIP_STORED
    server.files["chess.zip"] = seven_scenes_zip(tmp_path / "released", "chess", extra=[(big, os.urandom(5000))])
    out = tmp_path / "out"
    with pytest.raises(DataError, match=r"refused member 'chess/notes.bin': unpacking it would exceed 1e-06 GB "
                                        r"for this scene \(raise --max_unpacked_gb"):
        fetch("7scenes", out, ["chess"], mirror=server.url, max_unpacked_gb=1e-6, progress=False)
    assert_nothing_unpacked(tmp_path, out)
    server.requests.clear()
    fetch("7scenes", out, ["chess"], mirror=server.url, progress=False)
    assert server.requests == [] and read_sequences(out, "7scenes", "train")


def test_a_folder_not_written_by_fetch_is_left_alone(server, tmp_path):
    out = tmp_path / "out"
    (out / "chess").mkdir(parents=True)
    with pytest.raises(DataError, match=f"{re.escape(str(out / 'chess'))} exists but was not unpacked by vipr fetch"):
        fetch("7scenes", out, ["chess"], mirror=server.url, progress=False)
    assert server.requests == []


# -- the command line -----------------------------------------------------------------------------
def test_vipr_fetch_on_the_command_line(server, tmp_path, capsys):
    server.files["chess.zip"] = seven_scenes_zip(tmp_path / "released", "chess")
    out = tmp_path / "out"
    assert cli.main(["fetch", "7scenes", "--out", str(out), "--scenes", "[chess]", "--mirror", server.url]) == 0
    assert f"vipr fetch: 7scenes chess in {out}" in capsys.readouterr().out
    assert read_sequences(out, "7scenes", "train", ["chess"])

    assert cli.main(["fetch", "7scenes", "--out", str(out), "--scenes", "[chess, kitchen]",
                     "--mirror", server.url]) == 2
    error = capsys.readouterr().err.strip()
    assert error.startswith("vipr: error: vipr fetch 7scenes: unknown scene 'kitchen'; expected some of chess, ")
    assert "\n" not in error and server.requests == [("chess.zip", None)]
