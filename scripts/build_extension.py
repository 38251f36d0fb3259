"""Build the Blender extension zip, dist/<id>-<version>-linux_x64.zip, without a Blender binary.

Steps (each one skipped when already done):

1. Download the bundled wheels into ./wheels/ from requirements/extension-wheels.txt, hash-pinned
   (``pip download --require-hashes``, cp311 manylinux x86_64). Wheels already there with a locked hash
   are kept; other ``*.whl`` files in ./wheels/ are removed.
2. Check that ``wheels`` in blender_manifest.toml lists exactly the files in ./wheels/.
3. Generate data/makehuman_hm08.npz (``python -m solvers.body.assets``) when it is missing.
4. Validate and build with Blender's own CLI, ``bpy/<ver>/scripts/addons_core/bl_pkg/cli/blender_ext.py``
   from the bpy wheel, with ``--split-platforms``; then check the zip's listing.

Run with the venv's Python: ``.venv/bin/python scripts/build_extension.py`` (or ``make extension``).
``--relock`` re-downloads the versions pinned in constraints.txt, rewrites the lock file's hashes and
the manifest's wheels list.
"""

from __future__ import annotations

import argparse
import importlib.util
import re
import subprocess
import sys
import tempfile
import time
import tomllib
import zipfile
from pathlib import Path

from fetch_models import pip_target, sha256_file  # the same pip target arguments and hashing

ROOT = Path(__file__).resolve().parent.parent
MANIFEST = ROOT / "blender_manifest.toml"
CONSTRAINTS = ROOT / "constraints.txt"
LOCK = ROOT / "requirements" / "extension-wheels.txt"
WHEELS = ROOT / "wheels"
DIST = ROOT / "dist"
ASSET = Path("data") / "makehuman_hm08.npz"
#: Pose models that must be in the zip (made by `make models`, scripts/fetch_models.py).
MODELS = tuple(
    f"data/models/{n}"
    for n in ("pose_detection.onnx", "pose_landmark_full.onnx", "LICENSE-Apache-2.0.txt", "NOTICE")
)

#: Blender's Python and the platforms of the linux-x64 build.
PIP_TARGET = pip_target(
    "manylinux_2_28_x86_64", "manylinux_2_27_x86_64", "manylinux_2_17_x86_64", "manylinux2014_x86_64"
)
PLATFORM = "linux-x64"

#: Paths that must never be in the zip (prefixes of archive names).
FORBIDDEN_PREFIXES = (
    ".",
    "tests/",
    "bench/",
    "scripts/",
    "requirements/",
    "dist/",
    "out/",
    "build/",
    "Makefile",
    "pyproject.toml",
    "constraints.txt",
    "BENCHMARKS.md",
)


class BuildError(Exception):
    """A step failed; the message says what to do."""


def canonical(name: str) -> str:
    """PEP 503 normalised project name."""
    return re.sub(r"[-_.]+", "-", name).lower()


def wheel_key(filename: str) -> tuple[str, str]:
    """(canonical name, version) of a wheel file name."""
    parts = Path(filename).name.split("-")
    if len(parts) < 5 or not filename.endswith(".whl"):
        raise BuildError(f"not a wheel file name: {filename}")
    return canonical(parts[0]), parts[1]


def read_lock() -> dict[tuple[str, str], tuple[str, set[str]]]:
    """Lock entries: (name, version) -> (requirement line with hashes, sha256 set)."""
    text = LOCK.read_text().replace("\\\n", " ")
    entries: dict[tuple[str, str], tuple[str, set[str]]] = {}
    for raw in text.splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        m = re.match(r"([A-Za-z0-9_.\-]+)==(\S+)", line)
        hashes = set(re.findall(r"--hash=sha256:([0-9a-f]{64})", line))
        if not m or not hashes:
            raise BuildError(f"{LOCK.relative_to(ROOT)}: expected 'name==version --hash=sha256:...': {raw}")
        entries[(canonical(m[1]), m[2])] = (line, hashes)
    return entries


def read_constraints() -> dict[str, str]:
    """constraints.txt pins: canonical name -> version."""
    pins = {}
    for raw in CONSTRAINTS.read_text().splitlines():
        m = re.match(r"\s*([A-Za-z0-9_.\-]+)==(\S+)", raw)
        if m:
            pins[canonical(m[1])] = m[2]
    return pins


def read_manifest() -> dict[str, object]:
    """The parsed blender_manifest.toml."""
    with MANIFEST.open("rb") as fh:
        return tomllib.load(fh)


def manifest_wheels(manifest: dict[str, object]) -> list[str]:
    """Wheel file names listed in the manifest (must all be ./wheels/<file>.whl)."""
    names = []
    for entry in manifest.get("wheels", []):  # type: ignore[attr-defined]
        if not entry.startswith("./wheels/") or "/" in entry[len("./wheels/") :]:
            raise BuildError(f"blender_manifest.toml: wheel entry must be ./wheels/<file>.whl: {entry}")
        names.append(entry[len("./wheels/") :])
    return names


def pip(*args: str) -> None:
    """Run pip from this interpreter; raise with pip's output on failure."""
    cmd = [sys.executable, "-m", "pip", "--disable-pip-version-check", *args]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise BuildError(f"pip failed ({proc.returncode}): {' '.join(cmd)}\n{proc.stdout}{proc.stderr}")


def check_lock_against_constraints(lock: dict[tuple[str, str], tuple[str, set[str]]]) -> None:
    """Each locked wheel version must equal the constraints.txt pin (one source of versions)."""
    pins = read_constraints()
    for name, version in lock:
        if pins.get(name) != version:
            raise BuildError(
                f"{LOCK.relative_to(ROOT)} has {name}=={version} but constraints.txt pins "
                f"{name}=={pins.get(name)}; run: .venv/bin/python scripts/build_extension.py --relock"
            )


def ensure_wheels(manifest: dict[str, object]) -> list[str]:
    """Steps 1 and 2: ./wheels/ holds exactly the manifest's wheels, each with a locked hash."""
    lock = read_lock()
    check_lock_against_constraints(lock)
    listed = manifest_wheels(manifest)
    listed_keys = {wheel_key(f): f for f in listed}
    if len(listed_keys) != len(listed) or set(listed_keys) != set(lock):
        raise BuildError(
            "blender_manifest.toml wheels and requirements/extension-wheels.txt differ:\n"
            f"  manifest: {sorted(listed_keys)}\n  lock:     {sorted(lock)}\n"
            "run: .venv/bin/python scripts/build_extension.py --relock"
        )
    WHEELS.mkdir(exist_ok=True)
    have = set()
    for path in sorted(WHEELS.glob("*.whl")):
        key = wheel_key(path.name) if path.name.count("-") >= 4 else ("", "")
        if key in lock and sha256_file(path) in lock[key][1]:
            have.add(key)
        else:
            print(f"build_extension: removing wheels/{path.name} (not in the lock or wrong hash)")
            path.unlink()
    missing = [lock[key][0] for key in sorted(lock) if key not in have]
    if missing:
        print(f"build_extension: downloading {len(missing)} wheel(s) into wheels/")
        with tempfile.NamedTemporaryFile("w", suffix=".txt", delete=False) as req:
            req.write("\n".join(missing) + "\n")
        try:
            pip("download", *PIP_TARGET, "--require-hashes", "-q", "-d", str(WHEELS), "-r", req.name)
        finally:
            Path(req.name).unlink()

    present = sorted(p.name for p in WHEELS.glob("*.whl"))
    if present != sorted(listed):
        raise BuildError(
            "the files in wheels/ differ from blender_manifest.toml's wheels list:\n"
            f"  only in wheels/:  {sorted(set(present) - set(listed))}\n"
            f"  only in manifest: {sorted(set(listed) - set(present))}\n"
            "run: .venv/bin/python scripts/build_extension.py --relock"
        )
    return listed


def relock() -> None:
    """Re-download the constraints.txt versions of the locked names; rewrite lock and manifest."""
    pins = read_constraints()
    names = [name for name, _ in read_lock()]
    with tempfile.TemporaryDirectory() as tmp:
        pip("download", *PIP_TARGET, "-q", "-d", tmp, *(f"{n}=={pins[n]}" for n in names))
        files = {wheel_key(p.name)[0]: p for p in Path(tmp).glob("*.whl")}
        lines = [line for line in LOCK.read_text().splitlines() if line.startswith("#")]
        WHEELS.mkdir(exist_ok=True)
        for old in WHEELS.glob("*.whl"):
            old.unlink()
        for name in names:
            path = files[name]
            lines += [f"{name}=={pins[name]} \\", f"    --hash=sha256:{sha256_file(path)}"]
            path.rename(WHEELS / path.name)
    LOCK.write_text("\n".join(lines) + "\n")
    listing = "".join(f'  "./wheels/{files[n].name}",\n' for n in names)
    text = MANIFEST.read_text()
    new, count = re.subn(r"(?ms)^wheels = \[\n.*?^\]", lambda _m: f"wheels = [\n{listing}]", text)
    if count != 1:
        raise BuildError("blender_manifest.toml: no 'wheels = [' ... ']' block to rewrite")
    MANIFEST.write_text(new)
    print(
        f"build_extension: relocked {len(names)} wheels; review: "
        f"git diff {LOCK.relative_to(ROOT)} {MANIFEST.name}"
    )


def ensure_asset() -> None:
    """Step 3: generate the MakeHuman body data when it is missing."""
    if (ROOT / ASSET).exists():
        return
    print(f"build_extension: generating {ASSET} (python -m solvers.body.assets)")
    cmd = [sys.executable, "-m", "solvers.body.assets", "--out", str(ASSET)]
    proc = subprocess.run(cmd, cwd=ROOT, check=False)
    if proc.returncode != 0 or not (ROOT / ASSET).exists():
        raise BuildError(f"{' '.join(cmd)} failed ({proc.returncode}); try: make assets")


def blender_ext_cli() -> Path:
    """Blender's extension CLI script inside the installed bpy wheel (found without importing bpy)."""
    spec = importlib.util.find_spec("bpy")
    if spec is None or not spec.submodule_search_locations:
        raise BuildError("bpy is not installed in this Python; run: make venv, then use .venv/bin/python")
    for location in spec.submodule_search_locations:
        found = sorted(Path(location).glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
        if found:
            return found[-1]
    raise BuildError("blender_ext.py not found in the bpy wheel (bpy/<ver>/scripts/addons_core/bl_pkg/cli/)")


def run_cli(cli: Path, *args: str) -> str:
    """Run blender_ext.py; raise with its output on failure."""
    proc = subprocess.run(
        [sys.executable, str(cli), *args], cwd=ROOT, capture_output=True, text=True, check=False
    )
    out = proc.stdout + proc.stderr
    if proc.returncode != 0:
        raise BuildError(f"blender_ext.py {args[0]} failed ({proc.returncode}):\n{out}")
    return out


def check_zip(zip_path: Path, wheels: list[str]) -> list[str]:
    """Step 4b: the zip holds the package, the data and the wheels, and no dev files."""
    with zipfile.ZipFile(zip_path) as zf:
        names = zf.namelist()
    required = ["blender_manifest.toml", "__init__.py", ASSET.as_posix(), *MODELS]
    required += [f"wheels/{w}" for w in wheels]
    absent = [n for n in required if n not in names]
    bad = [n for n in names if n.startswith(FORBIDDEN_PREFIXES) or "__pycache__/" in n or n.endswith(".pyc")]
    extra_wheels = [n for n in names if n.startswith("wheels/") and n[len("wheels/") :] not in wheels]
    if absent or bad or extra_wheels:
        hint = "; run: make models" if set(absent) & set(MODELS) else ""
        raise BuildError(
            f"{zip_path.relative_to(ROOT)}: missing {absent}{hint}, dev files {bad[:20]}, "
            f"unlisted wheels {extra_wheels}"
        )
    return names


def build() -> Path:
    """All steps; returns the zip path."""
    t0 = time.monotonic()
    manifest = read_manifest()
    wheels = ensure_wheels(manifest)
    ensure_asset()
    if not (ROOT / "__init__.py").exists():
        raise BuildError(
            "no __init__.py at the repository root: the extension package is the repository root"
        )
    cli = blender_ext_cli()
    run_cli(cli, "validate", ".")
    DIST.mkdir(exist_ok=True)
    run_cli(
        cli, "build", "--source-dir", ".", "--output-dir", str(DIST.relative_to(ROOT)), "--split-platforms"
    )
    zip_path = DIST / f"{manifest['id']}-{manifest['version']}-{PLATFORM.replace('-', '_')}.zip"
    if not zip_path.exists():
        raise BuildError(f"blender_ext.py build did not write {zip_path.relative_to(ROOT)}")
    names = check_zip(zip_path, wheels)
    size = zip_path.stat().st_size
    print(
        f"{zip_path.relative_to(ROOT)}  {size / 1e6:.1f} MB, {len(names)} files, "
        f"{time.monotonic() - t0:.1f} s"
    )
    return zip_path


def main(argv: list[str]) -> int:
    """Command line entry point."""
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--relock", action="store_true", help="refresh wheel hashes and the manifest list")
    args = parser.parse_args(argv)
    try:
        if args.relock:
            relock()
        else:
            build()
    except BuildError as ex:
        print(f"build_extension: error: {ex}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
