"""KITTI raw PNG frames -> JPEG at quality 92 with 4:2:0 chroma (PROTOCOL.md A.2).

The monodepth2 tables were made from JPEGs written by ImageMagick with ``-quality 92
-sampling-factor 2x2,1x1,1x1``; this script writes the same settings with Pillow (libjpeg,
standard tables scaled to quality 92, 4:2:0 subsampling), next to each PNG:

    python scripts/kitti_png_to_jpg.py --data-path data/kitti --workers 8 [--delete-png]

Every ``<date>/<drive>/image_0{2,3}/data/*.png`` is converted (``--cameras`` picks others). The
run is parallel and resumable: a JPEG that already exists is kept (each one is written to a
temporary file and renamed, so an interrupted run never leaves a partial JPEG). The settings
are recorded in ``<data-path>/jpg_conversion.json``. Exit status 0 done, 1 a file failed,
2 usage error.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from PIL import Image
from tqdm import tqdm

PROG = "kitti_png_to_jpg.py"


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def find_pngs(root: Path, cameras: Sequence[str]) -> list[Path]:
    """The PNG frames ``<date>/<drive>/image_XX/data/*.png`` of the given cameras, sorted."""
    found = []
    for camera in cameras:
        found += root.glob(f"*/*/image_{camera}/data/*.png")
    return sorted(found)


def convert(png: str, quality: int, delete_png: bool) -> str:
    """Convert one PNG; returns "written", "kept" or "error: ..."."""
    source = Path(png)
    target = source.with_suffix(".jpg")
    status = "kept"
    if not target.is_file():
        fd, tmp = tempfile.mkstemp(dir=source.parent, prefix=f".{target.name}.", suffix=".jpg")
        os.close(fd)
        try:
            with Image.open(source) as img:
                img.convert("RGB").save(tmp, "JPEG", quality=quality, subsampling=2)
            os.chmod(tmp, 0o644)
            os.replace(tmp, target)
        except (OSError, ValueError) as error:
            Path(tmp).unlink(missing_ok=True)
            return f"error: {source}: {error}"
        status = "written"
    if delete_png:
        source.unlink()
    return status


def main(argv: Sequence[str] | None = None) -> int:
    """Run the conversion; returns the exit status."""
    parser = _Parser(prog=PROG, description="KITTI PNG frames -> JPEG q92 4:2:0.")
    parser.add_argument(
        "--data-path", required=True, metavar="DIR", help="KITTI raw root (date folders)"
    )
    parser.add_argument("--quality", type=int, default=92, help="JPEG quality (default 92)")
    parser.add_argument(
        "--cameras",
        nargs="+",
        default=["02", "03"],
        help="image_XX folders to convert (default: 02 03)",
    )
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument(
        "--delete-png",
        action="store_true",
        help="delete each PNG once its JPEG exists (as ImageMagick mogrify did)",
    )
    args = parser.parse_args(argv)

    root = Path(args.data_path)
    if not root.is_dir():
        print(f"{PROG}: error: --data-path {root} is not a folder", file=sys.stderr)
        return 2
    if not 1 <= args.quality <= 100:
        print(f"{PROG}: error: --quality {args.quality} is not in 1..100", file=sys.stderr)
        return 2
    pngs = find_pngs(root, args.cameras)
    if not pngs:
        if any(root.glob(f"*/*/image_{args.cameras[0]}/data/*.jpg")):
            print(f"no PNGs left under {root}: nothing to convert")
            return 0
        print(f"{PROG}: error: no */*/image_XX/data/*.png under {root}", file=sys.stderr)
        return 2
    counts = {"written": 0, "kept": 0}
    errors = []
    with ProcessPoolExecutor(max_workers=max(1, args.workers)) as pool:
        results = pool.map(
            convert,
            [str(p) for p in pngs],
            [args.quality] * len(pngs),
            [args.delete_png] * len(pngs),
            chunksize=32,
        )
        for result in tqdm(results, total=len(pngs), desc="png->jpg", unit="img"):
            if result.startswith("error"):
                errors.append(result)
            else:
                counts[result] += 1
    info = {
        "quality": args.quality,
        "subsampling": "4:2:0",
        "encoder": "Pillow " + Image.__version__,
        "cameras": args.cameras,
        "files": len(pngs),
        **counts,
        "errors": len(errors),
    }
    (root / "jpg_conversion.json").write_text(json.dumps(info, indent=2) + "\n")
    for error in errors[:20]:
        print(f"{PROG}: {error}", file=sys.stderr)
    print(
        f"{len(pngs)} PNGs: {counts['written']} converted, {counts['kept']} already done, "
        f"{len(errors)} failed (quality {args.quality}, 4:2:0)"
    )
    return 1 if errors else 0


if __name__ == "__main__":
    sys.exit(main())
