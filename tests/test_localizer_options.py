"""``LocalizerOptions.from_mapping`` (core.localizer_options): values as a configuration file
gives them (YAML lists, integers) become the dataclass's own types."""

from __future__ import annotations

import pytest

from roompose.core.localizer_options import LocalizerOptions
from roompose.errors import ConfigError


def test_joint_twist_sigma_from_a_list_becomes_a_tuple_of_floats() -> None:
    """A YAML list of integers, in the tracking block or by its flat name."""
    for opts in (LocalizerOptions.from_mapping({"tracking": {"joint_twist_sigma": [1, 3]}}),
                 LocalizerOptions.from_mapping(joint_twist_sigma=[1, 3])):
        sigma = opts.tracking.joint_twist_sigma
        assert sigma == (1.0, 3.0)
        assert type(sigma) is tuple and all(type(v) is float for v in sigma)
    assert LocalizerOptions.from_mapping().tracking.joint_twist_sigma == (2.0, 2.0)


def test_refusals_name_the_option_and_a_mount_becomes_floats() -> None:
    """Bugs caught (mutants ``make mutate`` left): a refusal without its text (the unknown
    flat name; the group and the name), a mount of integers kept as given."""
    with pytest.raises(ConfigError) as flat:
        LocalizerOptions.from_mapping(min_mached=0.5)
    assert str(flat.value) == "unknown localizer option 'min_mached'"
    with pytest.raises(ConfigError) as grouped:
        LocalizerOptions.from_mapping({"integrity": {"min_matched": 0.5}})
    assert str(grouped.value) == "unknown localizer option integrity.min_matched"
    mount = LocalizerOptions.from_mapping(mount=[1, 0, 2]).sensor.mount
    assert mount == (1.0, 0.0, 2.0) and type(mount) is tuple and all(type(v) is float for v in mount)


@pytest.mark.parametrize(
    ("options", "why"),
    [
        ({"prediction": {"motion_noise": {"alpha9": 0.1}}}, "alpha9"),
        ({"mount": ["a", 0, 0]}, "could not convert string to float"),
        ({"mount": 5}, "not iterable"),
        ({"tracking": {"joint_twist_sigma": 0.2}}, "not iterable"),
    ],
)
def test_a_bad_value_inside_a_block_is_a_config_error_with_its_reason(
    options: dict[str, object], why: str
) -> None:
    """The conversions of ``from_mapping`` (motion noise, mount, joint twist sigma) ran
    outside its ``try``: a motion-noise block with an unknown key, or a mount that is not
    numbers, stopped the service with a bare TypeError/ValueError instead of the
    ConfigError that names the problem."""
    with pytest.raises(ConfigError, match=f"bad localizer options: .*{why}"):
        LocalizerOptions.from_mapping(options)
