"""Fetch the demo footage of ``make demo`` into ``data/demo/`` (dev and build time only).

The demo is real footage nobody on the project made, taken from two packages on the Python registry
(BSD-3-Clause, perfanalytics):

* the source: ``Sports2D/Demo/demo.mp4`` of ``sports2d==0.8.34`` (a man jumps off a utility box, backlit,
  static camera, 1768x994, 30 fps, 230 frames);
* the target: the four synchronised, calibrated views ``Pose2Sim/Demo_SinglePerson/videos/cam01..04.mp4``
  and ``calibration/Calib.qca.txt`` of ``pose2sim==0.10.49`` (another person, 1080x1920, 60 fps).

Steps, each skipped when done: ``pip download --no-deps`` the two wheels into the download cache
(``$XDG_CACHE_HOME/doasido/downloads``, shared with ``fetch_models.py``), check each wheel's SHA-256,
extract the members above and check theirs, and write them with each package's LICENSE under
``<out>/sports2d/`` and ``<out>/pose2sim/``. A second run only re-hashes the outputs.

Usage: ``.venv/bin/python scripts/fetch_demo.py [--out data/demo] [--cache DIR]``; prints the folder.
"""

from __future__ import annotations

import argparse
import hashlib
import logging
import os
import subprocess
import sys
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path

from fetch_models import default_cache, sha256_file  # the same download cache and hashing

ROOT = Path(__file__).resolve().parent.parent
log = logging.getLogger("fetch_demo")


@dataclass(frozen=True)
class Wheel:
    """A pinned registry wheel and the files the demo takes out of it."""

    requirement: str
    filename: str
    sha256: str
    folder: str
    #: member path in the wheel -> (file name under ``<out>/<folder>``, SHA-256)
    members: dict[str, tuple[str, str]]
    license_member: str


WHEELS = (
    Wheel(
        "sports2d==0.8.34",
        "sports2d-0.8.34-py3-none-any.whl",
        "733b6db70742636ae9c35d870c22bd416582f579abd5881bee93a14bb0e2655d",
        "sports2d",
        {
            "Sports2D/Demo/demo.mp4": (
                "demo.mp4",
                "d9a66417185647b112304b57093f0c180f37a768e6a14daca75ca541f3b78039",
            ),
        },
        "sports2d-0.8.34.dist-info/licenses/LICENSE",
    ),
    Wheel(
        "pose2sim==0.10.49",
        "pose2sim-0.10.49-py3-none-any.whl",
        "403e0dc4065898ba6a595e72a8970950310979253d60e24c2e00b16b36bf21e1",
        "pose2sim",
        {
            "Pose2Sim/Demo_SinglePerson/videos/cam01.mp4": (
                "cam01.mp4",
                "cf4f2816c86bea4bfbea255333d8626ff32a3ecabdab8b0fb147cea9167fde3a",
            ),
            "Pose2Sim/Demo_SinglePerson/videos/cam02.mp4": (
                "cam02.mp4",
                "94ff87cf978b8406e8aa36ab3c5362e72848994e87652f0dc7a33c315e8e0442",
            ),
            "Pose2Sim/Demo_SinglePerson/videos/cam03.mp4": (
                "cam03.mp4",
                "b8b329f832f178f27ecb78d024d5026b96c6adb36c387bfe2c0af85eab8a11ca",
            ),
            "Pose2Sim/Demo_SinglePerson/videos/cam04.mp4": (
                "cam04.mp4",
                "b5c0e7863fd70d008e7178d3c556b045b0ea5f78fcd61ca548a0b2e807e641f7",
            ),
            "Pose2Sim/Demo_SinglePerson/calibration/Calib.qca.txt": (
                "Calib.qca.txt",
                "fd90e4bbae3278ef1dc0cdd42a34ee06bf88286f628a02c00a29407aa39e34c5",
            ),
        },
        "pose2sim-0.10.49.dist-info/licenses/LICENSE",
    ),
)


class FetchError(Exception):
    """A step failed; the message says what to do."""


def up_to_date(out: Path, wheel: Wheel) -> bool:
    """True when every member and the licence are in ``out/<folder>`` with the pinned hashes."""
    folder = out / wheel.folder
    if not (folder / "LICENSE").is_file():
        return False
    return all(
        (folder / name).is_file() and sha256_file(folder / name) == digest
        for name, digest in wheel.members.values()
    )


def fetch_wheel(cache: Path, wheel: Wheel) -> Path:
    """The wheel in the cache (pip-downloaded when absent), checked against its SHA-256."""
    path = cache / wheel.filename
    if not path.is_file():
        cache.mkdir(parents=True, exist_ok=True)
        log.info("pip download %s into %s", wheel.requirement, cache)
        cmd = [sys.executable, "-m", "pip", "--disable-pip-version-check", "download", "--no-deps"]
        cmd += ["-q", "-d", str(cache), wheel.requirement]
        proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
        if proc.returncode != 0 or not path.is_file():
            raise FetchError(f"pip download failed ({proc.returncode}): {' '.join(cmd)}\n{proc.stderr}")
    got = sha256_file(path)
    if got != wheel.sha256:
        raise FetchError(f"{path} has SHA-256 {got}, expected {wheel.sha256}: delete it and run again")
    return path


def extract(wheel_path: Path, wheel: Wheel, out: Path) -> None:
    """Write the members and the licence to ``out/<folder>``, each checked, each file atomically."""
    folder = out / wheel.folder
    folder.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(wheel_path) as zf:
        items = [(m, name, digest) for m, (name, digest) in wheel.members.items()]
        items.append((wheel.license_member, "LICENSE", None))
        for member, name, digest in items:
            data = zf.read(member)
            got = hashlib.sha256(data).hexdigest()
            if digest is not None and got != digest:
                raise FetchError(f"{wheel.filename}:{member} has SHA-256 {got}, expected {digest}")
            fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{name}.")
            os.fchmod(fd, 0o644)
            with os.fdopen(fd, "wb") as fh:
                fh.write(data)
            os.replace(tmp, folder / name)


def fetch(out: Path, cache: Path) -> Path:
    """Make ``out`` hold the demo footage; returns ``out``."""
    for wheel in WHEELS:
        if up_to_date(out, wheel):
            continue
        extract(fetch_wheel(cache, wheel), wheel, out)
        if not up_to_date(out, wheel):
            raise FetchError(f"{out / wheel.folder} is incomplete after extraction")
    return out


def main(argv: list[str] | None = None) -> int:
    """Command line entry point."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "data" / "demo")
    ap.add_argument("--cache", type=Path, default=None)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="fetch_demo: %(message)s")
    try:
        out = fetch(args.out, args.cache or default_cache())
    except (FetchError, OSError, zipfile.BadZipFile, KeyError) as err:
        sys.stderr.write(f"fetch_demo: error: {err}\n")
        return 1
    print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
