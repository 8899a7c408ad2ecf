"""core.config: every tuning number in one frozen, documented configuration per stage."""

from __future__ import annotations

import dataclasses
import inspect

import numpy as np
import pytest

from core import config, pipeline, search
from core.config import (
    AddonConfig,
    BalanceConfig,
    HierarchyConfig,
    LimitsConfig,
    PipelineConfig,
    ReferenceConfig,
    RefineConfig,
    RewardConfig,
    Settings,
)

CONFIGS = (HierarchyConfig, Settings, RefineConfig, RewardConfig, ReferenceConfig, BalanceConfig, PipelineConfig,
           LimitsConfig, AddonConfig)
#: where a number comes from: every field's doc says one of these
SOURCES = ("measured", "design choice", "user's choice", "the paper")


@pytest.mark.parametrize("cls", CONFIGS, ids=lambda c: c.__name__)
def test_configs_are_frozen(cls):
    instance = cls()
    for f in dataclasses.fields(cls):
        with pytest.raises(dataclasses.FrozenInstanceError):
            setattr(instance, f.name, getattr(instance, f.name))


@pytest.mark.parametrize("cls", CONFIGS, ids=lambda c: c.__name__)
def test_every_field_is_documented_with_its_unit_and_source(cls):
    for f in dataclasses.fields(cls):
        unit, doc = f.metadata.get("unit"), f.metadata.get("doc")
        assert unit and isinstance(unit, str), f"{cls.__name__}.{f.name} has no unit (or 'unitless')"
        assert doc and len(doc) > 20, f"{cls.__name__}.{f.name} is not documented"
        nested = dataclasses.is_dataclass(getattr(cls(), f.name))
        if not nested:
            assert any(s in doc.lower() for s in SOURCES), f"{cls.__name__}.{f.name}: where from? {doc!r}"
        # the class docstring lists it, with its unit
        assert f"    {f.name} ({unit}): " in cls.__doc__, f"{cls.__name__}.{f.name} missing from the docstring"


def test_numbers_are_plain_immutable_values():
    """Tuples, not arrays, inside the frozen configurations (arrays are built where they are used)."""
    for cls in CONFIGS:
        for f in dataclasses.fields(cls):
            value = getattr(cls(), f.name)
            assert not isinstance(value, (np.ndarray, list, dict)), f"{cls.__name__}.{f.name}"


def test_derived_numbers():
    h = HierarchyConfig()
    np.testing.assert_array_equal(h.upper_range[:3], h.upper_shift_range)
    np.testing.assert_allclose(np.degrees(h.upper_range[3:]), h.upper_angle_range)
    r = ReferenceConfig()
    assert r.outside_cost == pytest.approx(r.outside_factor * r.time_weight * np.log(r.band) ** 2)


def test_stages_take_their_configuration():
    assert search.Settings is Settings  # the search's settings are its configuration
    options = pipeline.Options()
    assert isinstance(options, PipelineConfig)
    for f in dataclasses.fields(PipelineConfig):  # Options' defaults are the pipeline's configuration
        assert getattr(options, f.name) == getattr(PipelineConfig(), f.name)
    assert options.refine == RefineConfig() and options.reward == RewardConfig()
    assert options.reference == ReferenceConfig() and options.settings.hierarchy == HierarchyConfig()
    assert config.HIERARCHY == HierarchyConfig() and config.BALANCE == BalanceConfig()
    with pytest.raises(dataclasses.FrozenInstanceError):
        options.tolerance_m = 1.0


def test_addon_defaults_come_from_the_configuration(bpy):
    from datapose.blender_addon import props
    from datapose.core.pipeline import Options
    from datapose.core.search import Settings as AddonSettings

    def default(name):
        return inspect.get_annotations(props.DATAPOSE_PG_settings, eval_str=True)[name].keywords["default"]

    settings, options = AddonSettings(), Options()
    assert default("candidates") == settings.upper
    assert default("swivels") == settings.swivels
    assert default("k_best") == settings.k_best
    assert default("solver").lower() == settings.solver
    assert default("sigma") == options.sigma_c
    assert default("sigma_mode").lower() == options.sigma
    assert default("use_mu") == (options.mu == "estimated")
