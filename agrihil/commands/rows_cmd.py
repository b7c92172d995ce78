"""`agrihil rows images DIR`: the camera row detector (seed 000) on still images.

Every jpg/png in DIR (sorted by name) goes through the single-image pipeline (no tracking)
and one file per image is written to OUT: ``--format crbd`` the CRBD ``.tmg`` (the image
scaled to 320 × 240 first, as the benchmark's images are), ``--format lines`` a JSON of row
polylines in the image's own pixels (formats in ``perception.rows_camera.formats``). An
image that cannot be read is skipped with one line naming it and counted.
"""

from __future__ import annotations

import sys
from pathlib import Path

import typer

from agrihil.errors import UserError

app = typer.Typer(help="Crop rows from camera images (seed 000).", no_args_is_help=True)

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png")
FORMATS = ("crbd", "lines")


def image_files(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)


def read_rgb(path: Path):  # -> np.ndarray | None
    """The image as RGB uint8, or None when OpenCV cannot read it (or it is empty)."""
    import cv2

    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None or bgr.size == 0:
        return None
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


@app.command("images")
def images(
    folder: Path = typer.Argument(..., help="A folder of jpg/png images"),
    method: str = typer.Option("classical", "--method", help="Segmentation: classical "
                               "(ExG + Otsu) or deeplab (the trained network)"),
    out: Path = typer.Option(..., "--out", help="Folder for one output file per image"),
    fmt: str = typer.Option("lines", "--format", help="crbd (.tmg, CRBD's result format) or "
                            "lines (.json polylines)"),
) -> None:
    """Detect crop rows on every image in FOLDER and write one result file per image."""
    import cv2
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    from agrihil.perception.rows_camera import formats
    from agrihil.perception.rows_camera.detector import CameraRowDetector, CameraRowsConfig
    from agrihil.perception.rows_camera.segment import SEGMENTERS

    if not folder.is_dir():
        raise UserError(f"{folder}: no such folder")
    if method not in SEGMENTERS:
        raise UserError(f"--method {method}: expected one of {', '.join(SEGMENTERS)}")
    if fmt not in FORMATS:
        raise UserError(f"--format {fmt}: expected one of {', '.join(FORMATS)}")
    files = image_files(folder)
    if not files:
        raise UserError(f"{folder}: no jpg or png images")
    out.mkdir(parents=True, exist_ok=True)
    det = CameraRowDetector(CameraRowsConfig(segmentation=method, track=False))
    done, skipped, rows_total = 0, 0, 0
    err = Console(stderr=True)
    with Progress(TextColumn("[bold]rows"), BarColumn(), MofNCompleteColumn(),
                  TextColumn("{task.description}"), console=err, transient=True) as bar:
        task = bar.add_task("", total=len(files))
        for p in files:
            bar.update(task, description=p.name)
            rgb = read_rgb(p)
            if rgb is None:
                skipped += 1
                bar.console.print(f"skipped {p}: not a readable image", markup=False,
                                  highlight=False, soft_wrap=True)
                bar.advance(task)
                continue
            if fmt == "crbd":
                rgb = cv2.resize(rgb, (formats.CRBD_W, formats.CRBD_H),
                                 interpolation=cv2.INTER_AREA)
            rows = det.rows(rgb)[0]
            for i, r in enumerate(rows):
                r.id = i
            h, w = rgb.shape[:2]
            if fmt == "crbd":
                formats.write_tmg(out / f"{p.stem}.tmg", formats.crbd_matrix(rows, w, h))
            else:
                formats.write_lines(out / f"{p.stem}.json", rows, w, h)
            done += 1
            rows_total += len(rows)
            bar.advance(task)
    print(f"{done} images, {rows_total} rows, written to {out}; {skipped} skipped")
    if done == 0:
        raise UserError(f"{folder}: none of the {len(files)} images could be read")
    sys.stdout.flush()
