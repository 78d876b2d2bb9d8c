"""scripts/download_kitti.py end to end against a local HTTP server with Range support."""

import hashlib
import io
import re
import subprocess
import sys
import threading
import zipfile
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import numpy as np
import pytest
from conftest import require_shared
from PIL import Image
from script_modules import SCRIPTS, script_module

DATE = "2011_09_26"
DRIVES = ("2011_09_26_drive_0001_sync", "2011_09_26_drive_0002_sync")
CALIB = "/raw_data/2011_09_26_calib.zip"
URL1 = "/raw_data/2011_09_26_drive_0001/2011_09_26_drive_0001_sync.zip"
URL2 = "/raw_data/2011_09_26_drive_0002/2011_09_26_drive_0002_sync.zip"
FRAMES = 3


def png_bytes(seed):
    pixels = np.random.default_rng(seed).integers(0, 256, (6, 20, 3), dtype=np.uint8)
    buffer = io.BytesIO()
    Image.fromarray(pixels).save(buffer, "PNG")
    return buffer.getvalue()


def build_zip(members):
    """A zip in KITTI's layout; stored, so that flipping a data byte breaks only a CRC."""
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_STORED) as archive:
        folders = {f"{DATE}/"} | {str(Path(name).parent) + "/" for name in members}
        for folder in sorted(folders):  # directory entries, as in KITTI's zips
            archive.writestr(folder, b"")
        for name, data in members.items():
            archive.writestr(name, data)
    return buffer.getvalue()


def drive_zip(drive, seed):
    members = {}
    for k in range(FRAMES):
        for camera in ("image_02", "image_03"):
            members[f"{DATE}/{drive}/{camera}/data/{k:010d}.png"] = png_bytes(seed * 100 + k)
        members[f"{DATE}/{drive}/velodyne_points/data/{k:010d}.bin"] = (
            np.full((4, 4), k, np.float32).tobytes()
        )
        members[f"{DATE}/{drive}/oxts/data/{k:010d}.txt"] = b"49.0 8.4 112.9\n"
    members[f"{DATE}/{drive}/image_02/timestamps.txt"] = b"2011-09-26 13:02:25.9\n" * FRAMES
    return build_zip(members)


def calib_zip():
    return build_zip({f"{DATE}/{name}": f"calib_time: {name}\n".encode() for name in (
        "calib_cam_to_cam.txt", "calib_velo_to_cam.txt", "calib_imu_to_velo.txt")})


class Server:
    """Serves ``files`` (URL path -> bytes) with Range support; records every request."""

    def __init__(self, files):
        self.files = dict(files)
        self.requests = []  # (method, path, Range header or None)
        self.drop_once = set()  # paths whose next response is cut half-way
        self.always_short = set()  # paths always sent short of their Content-Length
        self.ignore_range = False
        server = self

        class Handler(BaseHTTPRequestHandler):
            def do_HEAD(self):
                self.respond(body=False)

            def do_GET(self):
                self.respond(body=True)

            def log_message(self, *args):
                pass

            def respond(self, body):
                wanted = self.headers.get("Range")
                server.requests.append((self.command, self.path, wanted))
                data = server.files.get(self.path)
                if data is None:
                    self.send_error(404)
                    return
                start, end, status = 0, len(data) - 1, 200
                if wanted and not server.ignore_range:
                    match = re.fullmatch(r"bytes=(\d+)-(\d*)", wanted)
                    start = int(match[1])
                    end = min(int(match[2]), end) if match[2] else end
                    if start >= len(data):
                        self.send_response(416)
                        self.send_header("Content-Range", f"bytes */{len(data)}")
                        self.send_header("Content-Length", "0")
                        self.end_headers()
                        return
                    status = 206
                payload = data[start:end + 1]
                self.send_response(status)
                self.send_header("Accept-Ranges", "bytes")
                self.send_header("Content-Length", str(len(payload)))
                if status == 206:
                    self.send_header("Content-Range", f"bytes {start}-{end}/{len(data)}")
                self.end_headers()
                if not body:
                    return
                if self.path in server.drop_once or self.path in server.always_short:
                    server.drop_once.discard(self.path)
                    payload = payload[: len(payload) // 2]  # then the connection closes
                self.wfile.write(payload)

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.httpd.daemon_threads = True
        self.base = f"http://127.0.0.1:{self.httpd.server_address[1]}/raw_data"
        self.thread = threading.Thread(
            target=self.httpd.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True
        )
        self.thread.start()

    def gets(self):
        return [(path, rng) for method, path, rng in self.requests if method == "GET"]

    def close(self):
        self.httpd.shutdown()
        self.httpd.server_close()
        self.thread.join(timeout=5)


@pytest.fixture(scope="module")
def zips():
    return {CALIB: calib_zip(), URL1: drive_zip(DRIVES[0], 1), URL2: drive_zip(DRIVES[1], 2)}


@pytest.fixture
def server(zips):
    served = Server(zips)
    yield served
    served.close()


@pytest.fixture(scope="module")
def script():
    with script_module("download_kitti") as module:
        yield module


@pytest.fixture
def split_file(tmp_path):
    path = tmp_path / "splits" / "fake" / "train_files.txt"
    path.parent.mkdir(parents=True)
    path.write_text("".join(
        f"{DATE}/{drive} {k} {side}\n" for drive in DRIVES for k in (1, 2) for side in "lr"
    ))
    return path


def run(script, server, out, *extra):
    return script.main(["--base-url", server.base, "--out", str(out), "--quiet",
                        "--timeout", "5", "--retry-wait", "0", *map(str, extra)])


def error_lines(err):
    return [line for line in err.splitlines() if ": error:" in line]


def assert_kitti_tree(out):
    for name in ("calib_cam_to_cam.txt", "calib_velo_to_cam.txt", "calib_imu_to_velo.txt"):
        assert (out / DATE / name).read_text() == f"calib_time: {name}\n"
    for seed, drive in enumerate(DRIVES, start=1):
        root = out / DATE / drive
        for k in range(FRAMES):
            assert (root / "image_02" / "data" / f"{k:010d}.png").read_bytes() == png_bytes(
                seed * 100 + k
            )
            assert (root / "image_03" / "data" / f"{k:010d}.png").is_file()
            assert (root / "velodyne_points" / "data" / f"{k:010d}.bin").stat().st_size == 64
    assert sorted(p.name for p in out.iterdir()) == [DATE, "archives"]  # no temp folders
    assert sorted(p.name for p in (out / DATE).iterdir()) == sorted(
        [*DRIVES, "calib_cam_to_cam.txt", "calib_imu_to_velo.txt", "calib_velo_to_cam.txt"]
    )


def test_archive_names_from_the_shared_splits_match_kitti(script):
    needed = ["eigen_zhou/train_files.txt", "eigen_zhou/val_files.txt",
              "eigen/test_files.txt", "kitti_archives_to_download.txt"]  # fmt: skip
    splits = require_shared(*(f"splits/{name}" for name in needed)) / "splits"
    archives = script.archives_for(
        [splits / "eigen_zhou" / "train_files.txt", splits / "eigen_zhou" / "val_files.txt",
         splits / "eigen" / "test_files.txt"]
    )
    urls = {f"{script.BASE_URL}/{a.url_path}" for a in archives}
    listed = set((splits / "kitti_archives_to_download.txt").read_text().split())
    # eigen_full's extra drive 2011_09_26_drive_0060 is the only one not in eigen_zhou + eigen
    assert listed - urls == {
        f"{script.BASE_URL}/2011_09_26_drive_0060/2011_09_26_drive_0060_sync.zip"
    }
    assert urls <= listed and len(archives) == 65


def test_dry_run_lists_the_archives_and_downloads_nothing(script, server, split_file, tmp_path,
                                                          capsys):
    out = tmp_path / "kitti"
    argv = ["--splits-dir", split_file.parents[1], "--split", "fake", "--dry-run"]
    assert run(script, server, out, *argv) == 0
    text = capsys.readouterr().out
    for url in (CALIB, URL1, URL2):
        assert f"http://127.0.0.1:{server.httpd.server_address[1]}{url}  [to download]" in text
    assert "3 archives (1 calibration, 2 drives); 3 not yet in" in text
    assert server.requests == [] and not out.exists()
    assert run(script, server, out, *argv, "--sizes") == 0
    total = sum(len(z) for z in server.files.values())
    assert f"({total} bytes)" in capsys.readouterr().out
    assert {m for m, _, _ in server.requests} == {"HEAD"} and not out.exists()


def test_downloads_verifies_and_unpacks_into_the_kitti_layout(script, server, split_file,
                                                              tmp_path, capsys, zips):
    out = tmp_path / "kitti"
    sums = tmp_path / "md5.txt"
    sums.write_text("".join(f"{hashlib.md5(d).hexdigest()}  {Path(u).name}\n"
                            for u, d in zips.items()))
    assert run(script, server, out, "--files", split_file, "--checksums", sums) == 0
    assert server.gets() == [(CALIB, None), (URL1, None), (URL2, None)]
    assert_kitti_tree(out)
    assert {p.name: p.read_bytes() for p in (out / "archives").iterdir()} == {
        Path(u).name: d for u, d in zips.items()
    }
    text = capsys.readouterr().out
    assert "ok      2011_09_26_drive_0002_sync.zip (verified, md5 ok, unpacked" in text
    assert "3 archives (1 calibration, 2 drives): 3 unpacked, 0 already in place, 0 failed" in text
    # a rerun finds everything in place and asks the server for nothing
    server.requests.clear()
    assert run(script, server, out, "--files", split_file) == 0
    assert server.requests == []
    assert "0 unpacked, 3 already in place" in capsys.readouterr().out


def test_a_dropped_connection_resumes_with_a_range_request(script, server, split_file, tmp_path,
                                                           capsys, zips):
    out = tmp_path / "kitti"
    server.drop_once.add(URL2)
    assert run(script, server, out, "--files", split_file, "--retries", "2") == 0
    half = len(zips[URL2]) // 2
    assert server.gets() == [(CALIB, None), (URL1, None), (URL2, None), (URL2, f"bytes={half}-")]
    assert (out / "archives" / Path(URL2).name).read_bytes() == zips[URL2]
    assert_kitti_tree(out)
    assert f"connection closed after {half} of {len(zips[URL2])} bytes" in capsys.readouterr().err


def test_an_existing_part_file_is_resumed(script, server, split_file, tmp_path, zips):
    out = tmp_path / "kitti"
    (out / "archives").mkdir(parents=True)
    half = len(zips[URL1]) // 2
    (out / "archives" / (Path(URL1).name + ".part")).write_bytes(zips[URL1][:half])
    assert run(script, server, out, "--files", split_file, "--delete-archives") == 0
    assert (URL1, f"bytes={half}-") in server.gets() and (URL1, None) not in server.gets()
    assert_kitti_tree(out)
    assert list((out / "archives").iterdir()) == []  # --delete-archives


def test_a_server_without_range_support_restarts_the_download(script, server, split_file,
                                                              tmp_path, capsys, zips):
    out = tmp_path / "kitti"
    (out / "archives").mkdir(parents=True)
    (out / "archives" / (Path(URL1).name + ".part")).write_bytes(b"garbage" * 50)
    server.ignore_range = True
    assert run(script, server, out, "--files", split_file) == 0
    assert (URL1, "bytes=350-") in server.gets()
    assert (out / "archives" / Path(URL1).name).read_bytes() == zips[URL1]
    assert_kitti_tree(out)
    assert "ignored the Range request; restarting from byte 0" in capsys.readouterr().err


def corrupt(data):
    flipped = bytearray(data)
    flipped[len(data) // 2] ^= 0xFF  # inside a stored member: a CRC error
    return bytes(flipped)


@pytest.mark.parametrize("case", ["crc", "not_a_zip", "md5", "short", "missing"])
def test_a_bad_archive_fails_with_one_line_and_no_partial_drive(case, script, server, split_file,
                                                                tmp_path, capsys, zips):
    out = tmp_path / "kitti"
    extra = ["--retries", "1"]
    if case == "crc":
        server.files[URL1] = corrupt(zips[URL1])
    elif case == "not_a_zip":
        server.files[URL1] = b"<html>503 Slow Down</html>" * 20
    elif case == "md5":
        sums = tmp_path / "md5.txt"
        sums.write_text(f"{'0' * 32}  2011_09_26_drive_0001_sync.zip\n")
        extra += ["--checksums", sums]
    elif case == "short":
        server.always_short.add(URL1)
    else:
        del server.files[URL1]
    assert run(script, server, out, "--files", split_file, *extra) == 2
    captured = capsys.readouterr()
    lines = error_lines(captured.err)
    assert len(lines) == 1 and lines[0].startswith(
        "download_kitti.py: error: 2011_09_26_drive_0001_sync.zip: "
    )
    assert lines[0].endswith("; stopping (--keep-going goes on)")
    size = len(zips[URL1])
    got = size // 2 + (size - size // 2) // 2  # half, then half of the rest on the retry
    expected = {
        "crc": "corrupt zip: CRC check failed for member",
        "not_a_zip": "not a readable zip archive",
        "md5": f"md5 mismatch: expected {'0' * 32}",
        "missing": f"HTTP 404 Not Found from {server.base}/2011_09_26_drive_0001/",
        "short": f"download failed: connection closed after {got} of {size} bytes, after 1 "
        "retry (the .part file is kept: rerun to resume)",
    }[case]
    assert expected in lines[0]
    assert not (out / DATE / DRIVES[0]).exists()
    assert [p.name for p in out.iterdir() if p.name.startswith(".")] == []  # no temp folder
    assert (out / DATE / "calib_cam_to_cam.txt").is_file()  # the archive before it is in place
    assert URL2 not in [path for path, _ in server.gets()]  # stopped at the failure
    assert "1 failed (2011_09_26_drive_0001_sync.zip), 1 not tried" in captured.out
    left = sorted(p.name for p in (out / "archives").iterdir())
    if case == "short":  # a correct beginning is kept for the next run to resume
        assert left == ["2011_09_26_calib.zip", "2011_09_26_drive_0001_sync.zip.part"]
        assert "rerun to resume" in lines[0]
    elif case == "missing":
        assert left == ["2011_09_26_calib.zip"]
    else:
        assert left == ["2011_09_26_calib.zip"] and "the download was deleted" in lines[0]


def test_keep_going_unpacks_the_others_and_exits_2(script, server, split_file, tmp_path, capsys,
                                                   zips):
    out = tmp_path / "kitti"
    server.files[URL1] = corrupt(zips[URL1])
    assert run(script, server, out, "--files", split_file, "--keep-going") == 2
    captured = capsys.readouterr()
    assert len(error_lines(captured.err)) == 1
    assert not (out / DATE / DRIVES[0]).exists() and (out / DATE / DRIVES[1]).is_dir()
    assert "2 unpacked, 0 already in place, 1 failed (2011_09_26_drive_0001_sync.zip)" in (
        captured.out
    )
    server.files[URL1] = zips[URL1]  # fixed upstream: a rerun fetches only the missing drive
    server.requests.clear()
    assert run(script, server, out, "--files", split_file) == 0
    assert server.gets() == [(URL1, None)]
    assert_kitti_tree(out)


def test_jpeg_conversion_after_unpacking(script, server, split_file, tmp_path):
    out = tmp_path / "kitti"
    argv = ["--files", split_file, "--jpeg", "--delete-png", "--workers", "1"]
    assert run(script, server, out, *argv) == 0
    for drive in DRIVES:
        for camera in ("image_02", "image_03"):
            data = out / DATE / drive / camera / "data"
            assert sorted(p.name for p in data.iterdir()) == [f"{k:010d}.jpg" for k in range(3)]
    assert (out / "jpg_conversion.json").is_file()


def test_subprocess_exit_status_and_usage_errors(server, split_file, tmp_path, zips):
    script = str(SCRIPTS / "download_kitti.py")
    server.files[URL2] = b"not a zip"
    out = tmp_path / "kitti"
    cmd = [sys.executable, script, "--base-url", server.base, "--out", str(out), "--quiet",
           "--files", str(split_file), "--retry-wait", "0", "--timeout", "5"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert error_lines(done.stderr) == [
        "download_kitti.py: error: 2011_09_26_drive_0002_sync.zip: not a readable zip archive "
        "(File is not a zip file); the download was deleted; stopping (--keep-going goes on)"
    ]
    assert (out / DATE / DRIVES[0]).is_dir() and not (out / DATE / DRIVES[1]).exists()
    bad = tmp_path / "bad.txt"
    bad.write_text(f"{DATE}/{DRIVES[0]} 1 l\nodometry/00 12 l\n")
    done = subprocess.run([sys.executable, script, "--files", str(bad), "--dry-run"],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert done.stderr.strip() == (
        f"download_kitti.py: error: {bad}:2: 'odometry/00' is not a KITTI raw drive folder "
        "DATE/DATE_drive_NNNN_sync (line: 'odometry/00 12 l')"
    )
    done = subprocess.run([sys.executable, script, "--help"], capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 0 and "ESTIMATES" in done.stdout and "175 GB" in done.stdout
