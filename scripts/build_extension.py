#!/usr/bin/env python3
"""Build the DataPose extension zips, one per platform, with scipy and threadpoolctl bundled as wheels.

    python scripts/build_extension.py --out dist/                        # all four platforms
    python scripts/build_extension.py --out dist/ --platforms linux-x64  # just one

Blender bundles numpy but not scipy, so each zip carries the scipy wheels of its
platform for CPython 3.11 (Blender 4.2-5.0) and 3.13 (Blender 5.1+); Blender
installs the one matching its Python. Every zip also carries the pure-Python
threadpoolctl wheel (``PURE_WHEELS``: the solver limits BLAS threads with it). Steps:

1. ``pip download scipy==SCIPY_VERSION --only-binary=:all: --no-deps --platform ...``
   for every platform x Python, and each of ``PURE_WHEELS``, into a cache folder
   (default ``build/wheels``; a wheel already there is not downloaded again);
2. a build copy of the extension (``build/extension/datapose``): the checkout's
   files, the wheels under ``./wheels/`` and a manifest with ``wheels = [...]``
   and ``platforms = [...]`` added (the checked-in manifest stays wheel-free, so
   the checkout itself validates and installs as a development extension);
3. Blender's extension CLI (``blender_ext.py`` from the bpy wheel, or
   ``--blender-ext``): ``validate``, ``build --split-platforms``, and ``validate``
   of each zip.

Why scipy 1.15.3: it is the newest scipy whose wheels accept the oldest numpy a
supported Blender bundles (Blender 4.2 LTS ships numpy 1.24.3; scipy 1.15
needs numpy >= 1.23.5, scipy >= 1.16 needs >= 1.25.2) and that has CPython 3.11
and 3.13 wheels for all four platforms. It also runs with numpy 1.26.4
(Blender 5.0, and bpy 5.0.1 from PyPI) and numpy 2.x (Blender 5.1+: numpy 2.3, Python 3.13), since
its wheels are built against numpy 2 (ABI compatible back to 1.23.5).

Exit status 0 on success, 1 when a download or the extension CLI fails (the
tool's output is shown).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SCIPY_VERSION = "1.15.3"
PYTHONS = ("3.11", "3.13")

#: Blender platform -> (pip --platform tags to ask for, glob matching the wheel's platform tag)
PLATFORMS: dict[str, tuple[tuple[str, ...], str]] = {
    "windows-x64": (("win_amd64",), "win_amd64"),
    # scipy's OpenBLAS wheels: arm64 needs macOS 12+, x86_64 macOS 10.13+.
    "macos-arm64": (("macosx_12_0_arm64",), "macosx_*_arm64"),
    "macos-x64": (("macosx_10_13_x86_64",), "macosx_*_x86_64"),
    "linux-x64": (("manylinux_2_17_x86_64", "manylinux2014_x86_64"), "manylinux*_x86_64"),
}

#: pure-Python wheels every zip carries: (distribution, version)
PURE_WHEELS = (("threadpoolctl", "3.8.0"),)

#: top-level entries of the checkout never copied into the build folder (the
#: manifest's paths_exclude_pattern filters the rest)
SKIP_TOP = {".git", ".venv", ".ci", "build", "dist", "out", "results", "tests", "scripts", "wheels",
            ".pytest_cache", ".ruff_cache", "__pycache__"}


class BuildError(RuntimeError):
    pass


def find_blender_ext() -> Path:
    """Blender's extension CLI inside the installed bpy wheel (standard library only)."""
    spec = importlib.util.find_spec("bpy")
    if spec is None or not spec.submodule_search_locations:
        raise BuildError("bpy is not installed in this Python: pass --blender-ext "
                         "<blender>/<version>/scripts/addons_core/bl_pkg/cli/blender_ext.py")
    for location in spec.submodule_search_locations:
        for cli in sorted(Path(location).glob("[0-9]*.[0-9]*/scripts/addons_core/bl_pkg/cli/blender_ext.py")):
            return cli
    raise BuildError(f"blender_ext.py not found under {list(spec.submodule_search_locations)}")


def valid_tags_file(cli: Path) -> Path | None:
    """The tags list shipped beside the CLI (``scripts/modules/_bpy_internal/extensions/tags.py``)."""
    tags = cli.parents[3] / "modules" / "_bpy_internal" / "extensions" / "tags.py"
    return tags if tags.is_file() else None


def wheel_pattern(platform: str, python: str, version: str = SCIPY_VERSION) -> str:
    py = "cp" + python.replace(".", "")
    return f"scipy-{version}-{py}-{py}-{PLATFORMS[platform][1]}.whl"


def download_wheel(platform: str, python: str, cache: Path, version: str = SCIPY_VERSION) -> Path:
    """The scipy wheel for one platform and Python, downloaded into ``cache`` unless already there."""
    found = sorted(cache.glob(wheel_pattern(platform, python, version)))
    if found:
        return found[0]
    cache.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=cache, prefix=".download-") as tmp:
        cmd = [sys.executable, "-m", "pip", "download", f"scipy=={version}", "--only-binary=:all:",
               "--no-deps", "--implementation", "cp", "--python-version", python,
               "--disable-pip-version-check", "--quiet", "-d", tmp]
        for tag in PLATFORMS[platform][0]:
            cmd += ["--platform", tag]
        print(f"build_extension: downloading scipy {version} for {platform}, Python {python}", file=sys.stderr)
        proc = subprocess.run(cmd, check=False, capture_output=True, text=True)
        got = sorted(Path(tmp).glob(wheel_pattern(platform, python, version)))
        if proc.returncode != 0 or not got:
            raise BuildError(f"pip download failed for {platform}, Python {python}:\n{proc.stdout}{proc.stderr}")
        dest = cache / got[0].name
        got[0].replace(dest)  # atomic: a partial download never appears in the cache
    return dest


def download_pure_wheel(name: str, version: str, cache: Path) -> Path:
    """A pure-Python (py3-none-any) wheel, downloaded into ``cache`` unless already there."""
    pattern = f"{name}-{version}-py3-none-any.whl"
    found = sorted(cache.glob(pattern))
    if found:
        return found[0]
    cache.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=cache, prefix=".download-") as tmp:
        cmd = [sys.executable, "-m", "pip", "download", f"{name}=={version}", "--only-binary=:all:", "--no-deps",
               "--disable-pip-version-check", "--quiet", "-d", tmp]
        print(f"build_extension: downloading {name} {version}", file=sys.stderr)
        proc = subprocess.run(cmd, check=False, capture_output=True, text=True)
        got = sorted(Path(tmp).glob(pattern))
        if proc.returncode != 0 or not got:
            raise BuildError(f"pip download failed for {name} {version}:\n{proc.stdout}{proc.stderr}")
        dest = cache / got[0].name
        got[0].replace(dest)
    return dest


def manifest_with_wheels(text: str, wheels: list[str], platforms: list[str]) -> str:
    """The manifest text with ``wheels`` and ``platforms`` added before the first [table]."""
    for key in ("wheels", "platforms"):
        if re.search(rf"^\s*{key}\s*=", text, flags=re.MULTILINE):
            raise BuildError(f"blender_manifest.toml already sets {key!r}; the build script adds it")
    lines = "".join(f"  {json.dumps('./wheels/' + w)},\n" for w in wheels)
    block = ("# Added by scripts/build_extension.py\n"
             f"platforms = {json.dumps(platforms)}\n"
             f"wheels = [\n{lines}]\n\n")
    match = re.search(r"^\[", text, flags=re.MULTILINE)
    at = match.start() if match else len(text)
    return text[:at] + block + text[at:]


def stage(source: Path, dest: Path, wheels: list[Path], platforms: list[str]) -> None:
    """Copy the extension into ``dest`` with its wheels and a manifest listing them."""
    if dest.exists():
        shutil.rmtree(dest)
    dest.mkdir(parents=True)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.blend1")
    for entry in sorted(source.iterdir()):
        if entry.name in SKIP_TOP or entry.name.endswith(".zip"):
            continue
        if entry.is_dir():
            shutil.copytree(entry, dest / entry.name, ignore=ignore)
        else:
            shutil.copy2(entry, dest / entry.name)
    (dest / "wheels").mkdir()
    for w in wheels:
        shutil.copy2(w, dest / "wheels" / w.name)
    manifest = dest / "blender_manifest.toml"
    manifest.write_text(manifest_with_wheels(manifest.read_text(), [w.name for w in wheels], platforms))


def run_cli(cli: Path, *args: str) -> str:
    proc = subprocess.run([sys.executable, str(cli), *args], check=False, capture_output=True, text=True)
    if proc.returncode != 0:
        raise BuildError(f"blender_ext.py {args[0]} failed:\n{proc.stdout}{proc.stderr}")
    return proc.stdout


def build(out: Path, platforms: list[str], cache: Path, work: Path, cli: Path | None = None,
          version: str = SCIPY_VERSION) -> list[Path]:
    """Download, stage, validate and build; returns the zips written into ``out``."""
    cli = cli or find_blender_ext()
    tags = valid_tags_file(cli)
    tag_args = ["--valid-tags", str(tags)] if tags else []
    wheels = [download_wheel(p, py, cache, version) for p in platforms for py in PYTHONS]
    wheels += [download_pure_wheel(name, v, cache) for name, v in PURE_WHEELS]
    staged = work / "datapose"
    stage(REPO, staged, wheels, platforms)
    run_cli(cli, "validate", *tag_args, str(staged))
    out.mkdir(parents=True, exist_ok=True)
    before = {p: p.stat().st_mtime_ns for p in out.glob("datapose-*.zip")}
    run_cli(cli, "build", *tag_args, "--source-dir", str(staged), "--output-dir", str(out), "--split-platforms")
    zips = sorted(p for p in out.glob("datapose-*.zip") if before.get(p) != p.stat().st_mtime_ns)
    if len(zips) != len(platforms):
        raise BuildError(f"expected {len(platforms)} zips in {out}, the CLI wrote {[z.name for z in zips]}")
    for z in zips:
        run_cli(cli, "validate", *tag_args, str(z))
    return zips


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", required=True, type=Path, help="folder for the zips")
    parser.add_argument("--platforms", nargs="+", choices=sorted(PLATFORMS), default=list(PLATFORMS),
                        metavar="PLATFORM", help=f"Blender platforms (default: all of {', '.join(PLATFORMS)})")
    parser.add_argument("--cache", type=Path, default=REPO / "build" / "wheels",
                        help="wheel download cache (default: build/wheels)")
    parser.add_argument("--work", type=Path, default=REPO / "build" / "extension",
                        help="folder for the build copy (default: build/extension)")
    parser.add_argument("--blender-ext", type=Path, default=None,
                        help="Blender's blender_ext.py (default: the one in the installed bpy wheel)")
    parser.add_argument("--scipy", default=SCIPY_VERSION, help=f"scipy version to bundle (default {SCIPY_VERSION})")
    args = parser.parse_args(argv)
    platforms = list(dict.fromkeys(args.platforms))
    start = time.perf_counter()
    try:
        zips = build(args.out.resolve(), platforms, args.cache.resolve(), args.work.resolve(),
                     args.blender_ext, args.scipy)
    except BuildError as exc:
        print(f"build_extension: error: {exc}", file=sys.stderr)
        return 1
    for z in zips:
        print(f"{z}  {z.stat().st_size / 1e6:.1f} MB")
    print(f"build_extension: {len(zips)} zip(s) in {time.perf_counter() - start:.1f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
