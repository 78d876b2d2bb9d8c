"""Raw Cityscapes sequences -> the preprocessed triplet layout (PROTOCOL.md E.2).

Input (``--raw``, the folder holding the unzipped packages)::

    leftImg8bit_sequence/<split>/<city>/<city>_<seq>_<frame>_leftImg8bit.png   (2048x1024)
    camera/<split>/<city>/<city>_<seq>_<frame>_camera.json
    (``leftImg8bit_sequence_trainvaltest/`` and ``camera_trainvaltest/`` parents work too)

Output (``--out``), one entry per frame t whose neighbours t - gap and t + gap exist::

    <city>/<city>_<seq>_<frame>.jpg      frames t-gap | t | t+gap, each resized to W x H with
                                         PIL bilinear, then cut to the top ``crop`` rows
                                         (default 1024x512 -> 1024x384), side by side
    <city>/<city>_<seq>_<frame>_cam.txt  "fx,0,cx,0,fy,cy,0,0,1" of one frame: the first
                                         (sorted) camera json of the sequence, scaled by
                                         W / 2048 and H / 1024 (the crop leaves cy alone)
    <city>/<city>_<seq>_<frame>_camera.json
                                         that same camera json, copied unchanged: the loader
                                         reads the triplet's camera height (extrinsic z) and
                                         pitch / roll from it (PROTOCOL F.2; the cities differ:
                                         1.22 m at 0.038 rad or 1.18 m at 0.05 rad)
    prepare_info.json                    the settings used (JPEG quality and chroma
                                         subsampling, resize filter, sizes, gap, counts)

PIL replaces SciPy's removed ``imresize`` / ``imsave``; the reference wrote JPEGs with PIL's
default quality 75 (our default too, recorded in prepare_info.json). The run is resumable:
existing outputs are kept unless ``--overwrite``; a triplet written before the camera json was
copied gets only its ``_camera.json`` added. A camera json without extrinsic z, pitch and roll
fails its frames. Exit status 0 done, 1 a frame failed, 2 usage error.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import tempfile
from collections import defaultdict
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from PIL import Image
from tqdm import tqdm

PROG = "prepare_cityscapes.py"
FRAME_RE = re.compile(r"^(?P<city>[a-z_]+?)_(?P<seq>\d{6})_(?P<frame>\d{6})_leftImg8bit\.png$")


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def _first_dir(*candidates: Path) -> Path | None:
    return next((c for c in candidates if c.is_dir()), None)


def find_targets(raw: Path, split: str, gap: int) -> tuple[list[dict], list[str]]:
    """Every frame with both neighbours, with its camera json.

    Args:
        raw: The raw Cityscapes folder.
        split: "train", "val" or "test".
        gap: Frame gap to the neighbours.

    Returns:
        (jobs, problems): jobs as dicts of paths and the output stem; problems as messages
        (sequences without a camera json).
    """
    images = _first_dir(
        raw / "leftImg8bit_sequence" / split,
        raw / "leftImg8bit_sequence_trainvaltest" / "leftImg8bit_sequence" / split,
    )
    cameras = _first_dir(raw / "camera" / split, raw / "camera_trainvaltest" / "camera" / split)
    if images is None:
        raise FileNotFoundError(f"no leftImg8bit_sequence/{split} folder under {raw}")
    sequences: dict[tuple[str, str, str], dict[int, Path]] = defaultdict(dict)
    for city_dir in sorted(p for p in images.iterdir() if p.is_dir()):
        for path in city_dir.iterdir():
            match = FRAME_RE.match(path.name)
            if match:
                key = (city_dir.name, match["city"], match["seq"])
                sequences[key][int(match["frame"])] = path
    jobs, problems = [], []
    for (city_dir, city, seq), frames in sorted(sequences.items()):
        jsons = sorted((cameras / city_dir).glob(f"{city}_{seq}_*_camera.json")) if cameras else []
        if not jsons:
            problems.append(
                f"no camera json {city}_{seq}_*_camera.json for sequence "
                f"{city}_{seq} under {cameras or raw}"
            )
            continue
        for frame in sorted(frames):
            if frame - gap in frames and frame + gap in frames:
                jobs.append(
                    {
                        "stem": f"{city}_{seq}_{frame:06d}",
                        "city": city_dir,
                        "frames": [
                            str(frames[frame - gap]),
                            str(frames[frame]),
                            str(frames[frame + gap]),
                        ],
                        "camera": str(jsons[0]),
                    }
                )
    return jobs, problems


def _write_atomic(path: Path, write) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=path.suffix)
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def read_camera(path: str | Path) -> tuple[bytes, dict]:
    """The bytes and the parsed content of a camera json whose extrinsic has z, pitch, roll.

    Raises:
        OSError: Unreadable file.
        ValueError: Not json, or extrinsic z / pitch / roll absent or not numbers.
    """
    raw = Path(path).read_bytes()
    data = json.loads(raw)
    extrinsic = data.get("extrinsic") if isinstance(data, dict) else None
    absent = [
        key
        for key in ("z", "pitch", "roll")
        if not isinstance(extrinsic, dict)
        or isinstance(extrinsic.get(key), bool)
        or not isinstance(extrinsic.get(key), (int, float))
    ]
    if absent:
        raise ValueError(f"camera json {path} has no numeric extrinsic {', '.join(absent)}")
    return raw, data


def process(
    job: dict, out: str, width: int, height: int, crop: float, quality: int, overwrite: bool
) -> str:
    """Write one triplet image, its intrinsics and its camera json.

    Returns:
        "written", "kept", "camera added" (an existing triplet got its missing camera json)
        or "error: ...".
    """
    folder = Path(out) / job["city"]
    image_path = folder / f"{job['stem']}.jpg"
    cam_path = folder / f"{job['stem']}_cam.txt"
    camera_path = folder / f"{job['stem']}_camera.json"
    done = image_path.is_file() and cam_path.is_file()
    if not overwrite and done and camera_path.is_file():
        return "kept"
    try:
        camera_bytes, camera_json = read_camera(job["camera"])
        if not overwrite and done:
            _write_atomic(camera_path, lambda p: Path(p).write_bytes(camera_bytes))
            return "camera added"
        rows = int(height * crop)
        parts = []
        size = None
        for frame in job["frames"]:
            with Image.open(frame) as img:
                img = img.convert("RGB")
                size = size or img.size
                if img.size != size:
                    return f"error: {frame} is {img.size}, its neighbours {size}"
                parts.append(
                    img.resize((width, height), Image.Resampling.BILINEAR).crop((0, 0, width, rows))
                )
        triplet = Image.new("RGB", (3 * width, rows))
        for k, part in enumerate(parts):
            triplet.paste(part, (k * width, 0))
        camera = camera_json["intrinsic"]
        zoom_x, zoom_y = width / size[0], height / size[1]
        values = [
            camera["fx"] * zoom_x,
            0.0,
            camera["u0"] * zoom_x,
            0.0,
            camera["fy"] * zoom_y,
            camera["v0"] * zoom_y,
            0.0,
            0.0,
            1.0,
        ]
        folder.mkdir(parents=True, exist_ok=True)
        _write_atomic(image_path, lambda p: triplet.save(p, "JPEG", quality=quality, subsampling=2))
        _write_atomic(
            cam_path, lambda p: Path(p).write_text(",".join(f"{v:f}" for v in values) + "\n")
        )
        _write_atomic(camera_path, lambda p: Path(p).write_bytes(camera_bytes))
    except (OSError, ValueError, KeyError, TypeError) as error:
        return f"error: {job['stem']}: {error}"
    return "written"


def main(argv: Sequence[str] | None = None) -> int:
    """Run the preprocessing; returns the exit status."""
    parser = _Parser(prog=PROG, description="Cityscapes sequences -> preprocessed triplets.")
    parser.add_argument(
        "--raw", required=True, metavar="DIR", help="folder with leftImg8bit_sequence/ and camera/"
    )
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder")
    parser.add_argument("--split", default="train", choices=("train", "val", "test"))
    parser.add_argument("--width", type=int, default=1024, help="frame width after resizing")
    parser.add_argument(
        "--height",
        type=int,
        default=512,
        help="frame height after resizing, before the bottom crop",
    )
    parser.add_argument(
        "--crop",
        type=float,
        default=0.75,
        help="fraction of the rows kept from the top (default 0.75)",
    )
    parser.add_argument("--gap", type=int, default=2, help="frame gap to the neighbours")
    parser.add_argument("--quality", type=int, default=75, help="JPEG quality (default 75)")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--overwrite", action="store_true", help="rewrite existing outputs")
    parser.add_argument(
        "--split-out",
        metavar="FILE",
        help="also write a 'city stem' split file of every target written",
    )
    args = parser.parse_args(argv)

    raw, out = Path(args.raw), Path(args.out)
    if not raw.is_dir():
        print(f"{PROG}: error: --raw {raw} is not a folder", file=sys.stderr)
        return 2
    if not 1 <= args.quality <= 100 or args.gap < 1 or not 0 < args.crop <= 1:
        print(
            f"{PROG}: error: need 1 <= --quality <= 100, --gap >= 1, 0 < --crop <= 1",
            file=sys.stderr,
        )
        return 2
    try:
        jobs, problems = find_targets(raw, args.split, args.gap)
    except FileNotFoundError as error:
        print(f"{PROG}: error: {error}", file=sys.stderr)
        return 2
    for problem in problems:
        print(f"{PROG}: warning: {problem}", file=sys.stderr)
    out.mkdir(parents=True, exist_ok=True)
    counts: dict[str, int] = defaultdict(int)
    errors, done = [], []
    settings = (str(out), args.width, args.height, args.crop, args.quality, args.overwrite)
    with ProcessPoolExecutor(max_workers=max(1, args.workers)) as pool:
        results = pool.map(process, jobs, *[[s] * len(jobs) for s in settings], chunksize=16)
        bar = tqdm(results, total=len(jobs), desc="triplets", unit="img")
        for job, result in zip(jobs, bar, strict=True):
            if result.startswith("error"):
                errors.append(result)
            else:
                counts[result] += 1
                done.append(job)
    info = {
        "source": str(raw),
        "split": args.split,
        "gap": args.gap,
        "frame_size": [args.width, int(args.height * args.crop)],
        "resize": f"PIL bilinear to {args.width}x{args.height}, top {args.crop} of the rows",
        "jpeg_quality": args.quality,
        "jpeg_subsampling": "4:2:0",
        "targets": len(jobs),
        "written": counts["written"],
        "kept": counts["kept"],
        "camera_added": counts["camera added"],
        "camera_file": "<stem>_camera.json: the sequence's first camera json, copied unchanged",
        "errors": len(errors),
        "sequences_without_camera": len(problems),
    }
    (out / "prepare_info.json").write_text(json.dumps(info, indent=2) + "\n")
    if args.split_out:
        Path(args.split_out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.split_out).write_text("".join(f"{j['city']} {j['stem']}\n" for j in done))
    for error in errors[:20]:
        print(f"{PROG}: {error}", file=sys.stderr)
    print(
        f"{len(jobs)} targets: {counts['written']} written, {counts['kept']} kept, "
        f"{counts['camera added']} given their camera json, {len(errors)} failed; "
        f"JPEG quality {args.quality} -> {out}"
    )
    return 1 if errors else 0


if __name__ == "__main__":
    sys.exit(main())
