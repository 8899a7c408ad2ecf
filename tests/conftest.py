"""Shared test setup.

Imports:
- ``import core`` works: the repository root is put on ``sys.path``. Pure-core
  tests use that and never import bpy.
- The checkout itself is imported as the package ``datapose`` (like the
  installed extension ``bl_ext.<repo>.datapose``), so add-on modules and their
  relative imports work: ``from datapose.blender_addon.armature import ...``.
  ``datapose.blender_addon`` reaches the core as ``datapose.core``, a separate
  module object from ``core``: when a test mixes add-on results with core
  classes (``isinstance``), import those from ``datapose.core``.

Blender: tests that take the ``bpy`` fixture get the real bpy module (imported
lazily, once per process, with ``BLENDER_USER_RESOURCES`` in a temp dir) and a
factory-fresh empty scene; they are marked ``blender`` automatically
(``pytest -m "not blender"`` skips them).

Data: ``SHARED_DATA`` is the CMU motion folder in ``../shared`` beside the
checkout; the ``shared_data`` fixture returns it (failing if it is missing).
"""

from __future__ import annotations

import importlib.util
import os
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
SHARED_DATA = SHARED / "data" / "cmu"

if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))


def _import_repo_as_datapose():
    if "datapose" in sys.modules:
        return sys.modules["datapose"]
    spec = importlib.util.spec_from_file_location(
        "datapose", REPO / "__init__.py", submodule_search_locations=[str(REPO)])
    module = importlib.util.module_from_spec(spec)
    sys.modules["datapose"] = module
    try:
        spec.loader.exec_module(module)  # import-light: never imports bpy
    except BaseException:
        del sys.modules["datapose"]
        raise
    return module


_import_repo_as_datapose()


def script_module(name: str, *, as_name: str | None = None):
    """``scripts/<name>.py`` as a module (scripts/ is no package), imported once, registered in
    ``sys.modules`` (dataclasses look their module up) as ``as_name`` (default ``name``)."""
    key = as_name or name
    if key not in sys.modules:
        spec = importlib.util.spec_from_file_location(key, REPO / "scripts" / f"{name}.py")
        sys.modules[key] = importlib.util.module_from_spec(spec)
        try:
            spec.loader.exec_module(sys.modules[key])
        except BaseException:
            del sys.modules[key]
            raise
    return sys.modules[key]


def pytest_collection_modifyitems(config, items):
    for item in items:
        if "bpy" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.blender)


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The CMU BVH folder (``../shared/data/cmu``)."""
    if not SHARED_DATA.is_dir():
        pytest.fail(f"shared data folder missing: {SHARED_DATA} (expected ../shared beside the checkout)")
    return SHARED_DATA


@pytest.fixture(scope="session")
def _bpy_module(tmp_path_factory):
    if "bpy" not in sys.modules:
        user = tmp_path_factory.mktemp("blender_user")
        os.environ["BLENDER_USER_RESOURCES"] = str(user)
    import bpy  # noqa: F401  (the import replaces sys.modules["bpy"] with Blender's bpy package)

    return sys.modules["bpy"]


@pytest.fixture
def bpy(_bpy_module):
    """Real bpy with a clean, empty factory scene for this test."""
    _bpy_module.ops.wm.read_factory_settings(use_empty=True)
    yield _bpy_module


def _rigify_metarig(bpy, add: str):
    """Rigify's metarig added by operator ``add`` (``bpy.ops.object``), active in a fresh scene."""
    import addon_utils

    addon_utils.enable("rigify", default_set=True)
    try:
        getattr(bpy.ops.object, add)()
        ob = bpy.context.object
        assert ob.type == 'ARMATURE'
        yield ob
    finally:
        addon_utils.disable("rigify", default_set=True)


@pytest.fixture
def metarig(bpy):
    """Rigify's human metarig (a real, standard rig), active in a fresh scene."""
    yield from _rigify_metarig(bpy, "armature_human_metarig_add")


@pytest.fixture
def basic_metarig(bpy):
    """Rigify's basic human metarig (no fingers or face; breast and pelvis bones), active in a fresh scene."""
    yield from _rigify_metarig(bpy, "armature_basic_human_metarig_add")


@pytest.fixture
def addon(bpy):
    """DataPose registered from the checkout (package ``datapose``); yields its operators module."""
    import datapose

    datapose.register()
    try:
        yield sys.modules["datapose.blender_addon.operators"]
    finally:
        datapose.unregister()


# --- helpers for the add-on tests ----------------------------------------------------------------

def run(op, addon, **kw):
    """Call ``op``: (return value or the RuntimeError, reports)."""
    addon.REPORTS.clear()
    try:
        result = op(**kw)
    except RuntimeError as e:
        result = e
    return result, list(addon.REPORTS)


def messages(reports, level):
    return [m for lvl, m in reports if lvl == level]
